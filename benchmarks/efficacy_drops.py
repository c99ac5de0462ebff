"""Why does efficacy drop when a demo is added? For every drop of more than 5 points in
an experiment run with warm-started fits (``lfdlog experiment --json``), re-fit the
trial's demos in order and report: how far the components the previous fit had moved
(a warm start keeps them in the first K slots), how the points that turned from success
to failure fail, how far they are from the new demo's point, and how much every
reproduction moved.

Run: ``.venv/bin/python benchmarks/efficacy_drops.py RUN.json [--max 60]``
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learner.demos import LibrarySettings  # noqa: E402
from learner.loop import LearnerSettings, evaluate_policy, fit_policy  # noqa: E402
from learner.task import maze_task  # noqa: E402
from learner.tpgmm import TPGMM  # noqa: E402
from lfdlog.demo_cache import DemoCache, default_folder  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run")
    p.add_argument("--max", type=int, default=100)
    args = p.parse_args()
    report = json.loads(Path(args.run).read_text())
    settings = LearnerSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in report["settings"]["learner"].items()})
    if settings.search != "warm":
        print("the run's fits were not warm-started: old components have no fixed slots to follow")
        return 1
    task = maze_task()
    starts, goals = task.situations()
    trials = report["tasks"]["maze"]["trials"]
    drops = [(t, k) for t in trials for k in range(1, len(t["efficacy_curve"])) if t["efficacy_curve"][k] < t["efficacy_curve"][k - 1] - 0.05]
    print(f"{len(drops)} drops of > 5 points in {len(trials)} trials ({len({id(t) for t, _ in drops})} trials); looking at {min(args.max, len(drops))}")
    cache, libs = DemoCache(default_folder()), {}
    kinds: collections.Counter = collections.Counter()
    moved, distance, change, frozen = [], [], [], []
    scratch_fits = 0
    grid = task.grid_points()
    for t, k in drops[: args.max]:
        key = (t["source"], t["seed"])
        if key not in libs:
            libs[key] = cache.library(task, LibrarySettings(source=t["source"], seed=t["seed"]))  # type: ignore[arg-type]
        points = t["points"][: k + 1]
        demos = [libs[key].learning_data(i) for i in points]
        model = None
        fits = []
        for n in range(1, k + 2):
            model, bic = fit_policy(demos[:n], starts[points[:n]], goals[points[:n]], settings, model)
            fits.append(model)
        before, after = fits[-2], fits[-1]
        if min(bic) < before.n_components:  # this fit started from scratch (warm_at_cap): no slots to follow
            scratch_fits += 1
            continue
        eb, ea = evaluate_policy(before, task, settings), evaluate_policy(after, task, settings)
        if abs(ea.efficacy - t["efficacy_curve"][k]) > 1e-12:
            print(f"re-fit does not reproduce the run (trial {t['rule']} {t['source']} {t['initial_point']}): stop")
            return 1
        flipped = np.flatnonzero(eb.success & ~ea.success)
        for i in flipped:
            kinds["collision" if ea.n_collision[i] > 0 else ("outside" if ea.n_outside[i] > 0 else "goal")] += 1
        # Spatial coordinates only (column 0 is time), in the frames' metres.
        shift = np.abs(after.means_[: before.n_components, :, 1:] - before.means_[:, :, 1:]).max(axis=(1, 2))
        moved.append(shift.max())
        distance += [float(np.linalg.norm(grid[i] - grid[points[-1]])) for i in flipped]
        # The same new components beside the old ones exactly as they were (no EM on them):
        # does efficacy still drop? Then the mixing in the reproduction, not the fit's
        # moving of old components, is what costs.
        K = before.n_components
        if after.n_components > K:
            w_old = after.priors_[:K].sum()
            priors = np.concatenate([before.priors_ * w_old, after.priors_[K:]])
            mix = TPGMM.from_parameters(
                priors / priors.sum(), np.concatenate([before.means_, after.means_[K:]]),
                np.concatenate([before.covariances_, after.covariances_[K:]]), reg=after.reg,
            )
            frozen.append((eb.efficacy, ea.efficacy, evaluate_policy(mix, task, settings).efficacy))
        path = np.linalg.norm(ea.trajectories - eb.trajectories, axis=-1).mean(axis=-1)
        change.append((path[flipped].mean() if flipped.size else np.nan, np.median(path)))
    print(f"{scratch_fits} of those drops came with a fit from scratch (at the K cap): left out")
    c = np.array(change)
    print(
        f"largest shift of an old component's mean (any frame, x or y), median over drops: {np.median(moved) * 1e3:.2f} mm "
        f"(90th percentile {np.percentile(moved, 90) * 1e3:.1f}, max {np.max(moved) * 1e3:.1f})"
    )
    print(f"how the points that turned to failure fail: {dict(kinds)}")
    print(f"their distance to the new demo's grid point: median {np.median(distance):.3f} m (grid {np.ptp(grid[:, 0]):.2f} x {np.ptp(grid[:, 1]):.2f} m)")
    print(f"mean path change per drop: at those points {np.nanmedian(c[:, 0]) * 1e3:.1f} mm, at all points {np.median(c[:, 1]) * 1e3:.1f} mm (medians)")
    f = np.array(frozen)
    if f.size:
        print(
            f"old components frozen, new ones added ({len(f)} drops that added components): efficacy before {f[:, 0].mean():.3f}, "
            f"after the fit {f[:, 1].mean():.3f}, frozen {f[:, 2].mean():.3f}; the frozen mixture drops > 5 points in "
            f"{np.mean(f[:, 2] < f[:, 0] - 0.05) * 100:.0f} % of them"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
