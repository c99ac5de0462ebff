"""Guidance-loop speed: one update (BIC fit + 56 reproductions + scoring + entropy + next
point) at 1, 5 and 10 demos, and the full simulation experiment.

Run: ``.venv/bin/python benchmarks/bench_guidance.py [--repeats 15] [--skip-experiment]``

The demo libraries are built (or loaded from the cache) before anything is timed.
Medians of ``--repeats`` runs in one process; the machine is shared, so compare
figures within one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learner.demos import LibrarySettings  # noqa: E402
from learner.experiment import initial_points  # noqa: E402
from learner.loop import LearnerSettings, update  # noqa: E402
from learner.task import maze_task  # noqa: E402
from lfdlog.demo_cache import DemoCache, default_folder  # noqa: E402
from lfdlog.experiment import run_experiment  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--cache", default=None)
    parser.add_argument("--skip-experiment", action="store_true")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    task = maze_task()
    libs = {s: DemoCache(args.cache or default_folder()).library(task, LibrarySettings(source=s)) for s in ("planner", "expert")}
    starts, goals = task.situations()
    print("one guidance update (BIC fit, 56 reproductions, scoring, entropy, next point), ms;")
    print("K range 1..8 fixed (0.1) and growing by 4 while BIC picks its top (the default)")
    print(f"{'source':<8} {'demos':>5} {'K range':<8} {'median':>7} {'fit':>6} {'eval':>6} {'rule':>6} {'K':>3} {'tried':>5}")
    for source, lib in libs.items():
        for n in (1, 5, 10):
            idx = [int(i) for i in np.round(np.linspace(0, task.n_points - 1, n))]
            demos = [lib.learning_data(i) for i in idx]
            for label, learner in (("fixed", LearnerSettings(k_grow=0)), ("growing", LearnerSettings())):
                update(task, demos, starts[idx], goals[idx], idx, learner)  # warm-up
                times, parts = [], []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    u = update(task, demos, starts[idx], goals[idx], idx, learner)
                    times.append(time.perf_counter() - t0)
                    parts.append(u.timings)
                med = {k: statistics.median(p[k] for p in parts) * 1e3 for k in parts[0]}
                print(
                    f"{source:<8} {n:>5} {label:<8} {statistics.median(times) * 1e3:7.1f} {med['fit_s']:6.1f} "
                    f"{med['evaluate_s']:6.1f} {med['guidance_s']:6.1f} {u.model.n_components:>3} {max(u.bic):>5}"
                )
    print("target: < 20 ms median at 5 demos")
    if args.skip_experiment:
        return 0
    t0 = time.perf_counter()
    trials = run_experiment(task, libs, ["entropy", "heuristic"], ["planner", "expert"], initial_points(task, None), jobs=args.jobs)
    elapsed = time.perf_counter() - t0
    n_updates = sum(t.n_demos for t in trials)
    print(
        f"full experiment, 56 points x 2 rules x 2 sources, libraries cached, {args.jobs} jobs: {elapsed:.1f} s "
        f"({len(trials)} trials, {n_updates} trial steps; target < 30 s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
