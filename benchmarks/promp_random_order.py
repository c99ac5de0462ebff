"""A ProMP's efficacy as demos are added in one random order (no guidance), with the
default ProMP settings: how much the demos' choice matters to this learner family.

    .venv/bin/python benchmarks/promp_random_order.py [--task shelf] [--source expert] [--seed 0] [--order-seed 0]

Prints, per number of demos, the basis count BIC chose and the efficacy over the grid.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from learner.assessment import evaluate_policy, fit_policy, promp_prior_sd  # noqa: E402
from learner.demos import LibrarySettings  # noqa: E402
from learner.settings import LearnerSettings  # noqa: E402
from learner.tasks import builtin_task  # noqa: E402
from lfdlog.demo_cache import DemoCache, default_folder, load_library  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="shelf")
    ap.add_argument("--source", default="expert")
    ap.add_argument("--seed", type=int, default=0, help="the demo library's seed")
    ap.add_argument("--order-seed", type=int, default=0, help="the random order's seed")
    args = ap.parse_args()
    task = builtin_task(args.task)
    learner = LearnerSettings(family="promp")
    lib = load_library(task, LibrarySettings(source=args.source, seed=args.seed), DemoCache(default_folder()))
    starts, goals = task.situations()
    order = np.random.default_rng(args.order_seed).permutation(task.n_points)
    print(f"{args.task}, {args.source} library seed {args.seed}, order seed {args.order_seed}: demos, basis count, efficacy")
    for n in range(1, task.n_points + 1):
        idx = order[:n]
        model, _ = fit_policy([lib.learning_data(int(i)) for i in idx], starts[idx], goals[idx], learner,
                              prior_sd=promp_prior_sd(task, learner))
        print(f"{n:3d} {model.n_basis:3d} {evaluate_policy(model, task, learner).efficacy:.3f}")


if __name__ == "__main__":
    main()
