"""Codec speed: sealing and encoding one event (hash + stored bytes) under each
canonical rule, best of 5 runs.

Run: ``.venv/bin/python benchmarks/bench_codec.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lfdlog.codec import GENESIS_HASH, seal_encoded  # noqa: E402
from lfdlog.events import JoystickSampled, PhaseChanged  # noqa: E402

T = 1_765_700_000_123_456_789  # ns since the epoch: beyond 2**53


def best_us(fn, n: int = 3000) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def main() -> int:
    events = {
        "PhaseChanged": PhaseChanged(phase="training", reason="r1"),
        "JoystickSampled, 20 samples": JoystickSampled(
            t_ns=tuple(T + i for i in range(20)), axes=tuple((0.1, -0.2) for _ in range(20)), buttons=tuple((0,) for _ in range(20))
        ),
    }
    for name, event in events.items():
        cost = {rule: best_us(lambda: seal_encoded(event, 1, "bench", T, GENESIS_HASH, rule)) for rule in (2, 1)}
        print(f"seal + encode {name}: rule 2 (RFC 8785) {cost[2]:.1f} us, rule 1 {cost[1]:.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
