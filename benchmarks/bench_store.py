"""Event-log speed: append throughput (events, device samples), replay of a one-hour
session (50 demos + 360 000 device samples at 100 Hz), and re-scoring cost per demo.

Run: ``.venv/bin/python benchmarks/bench_store.py [--samples 360000]``

Anchors on this machine kind: the mcap package writes ~150 k small JSON messages/s and
reads ~100 k/s. Targets: replay of the one-hour session under 5 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sessions import make_hour_session  # noqa: E402

from learner.demos import LibrarySettings  # noqa: E402
from learner.task import maze_task  # noqa: E402
from lfdlog.events import PhaseChanged  # noqa: E402
from lfdlog.replay import fold  # noqa: E402
from lfdlog.rescore import rescore  # noqa: E402
from lfdlog.session import TeachingSession  # noqa: E402
from lfdlog.store import SessionReader, SessionWriter  # noqa: E402
from lfdlog.demo_cache import DemoCache, default_folder  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=360_000)
    parser.add_argument("--demos", type=int, default=50)
    parser.add_argument("--cache", default=None)
    args = parser.parse_args()
    task = maze_task()
    lib = DemoCache(args.cache or default_folder()).library(task, LibrarySettings(source="expert"))
    tmp = Path(tempfile.mkdtemp())

    # Durable appends: every event flushed to the OS before append returns.
    path = tmp / "events.mcap"
    with SessionWriter(path, "bench-events") as w:
        TeachingSession.start(w, task)
        n = 2000
        t0 = time.perf_counter()
        for i in range(n):
            w.append(PhaseChanged(phase="training", reason=f"r{i}"))
        dt = time.perf_counter() - t0
    print(f"append (durable, flushed each): {n / dt:,.0f} events/s ({dt / n * 1e6:.0f} us each)")

    # One hour of teaching: device samples at 100 Hz interleaved with demos and refits.
    path = tmp / "hour.mcap"
    made = make_hour_session(path, task, lib, args.samples, args.demos)
    size = path.stat().st_size
    print(f"append device samples (batched, written every 100 ms): {made['samples'] / made['samples_s']:,.0f} samples/s")
    print(f"one-hour session: {made['samples']:,} samples + {args.demos} demos ({made['per_demo_s'] * 1e3:.0f} ms per demo with its refit), {size / 1e6:.1f} MB")

    t0 = time.perf_counter()
    state = fold(SessionReader(path).events())
    dt = time.perf_counter() - t0
    print(f"replay (read + decode + fold, all {state.last_seq + 1:,} events): {dt:.2f} s (target < 5 s)")

    t0 = time.perf_counter()
    summary = rescore(path, tmp / "rescored.mcap", weights=(1.0, 0.5, 0.5))
    dt = time.perf_counter() - t0
    print(f"rescore: {dt:.1f} s for {summary.n_demos} demos, {dt / summary.n_demos * 1e3:.0f} ms per demo (samples copied)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
