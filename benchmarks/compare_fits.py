"""Paired comparison of two ``lfdlog experiment --json`` runs that differ only in the
learner's settings (e.g. ``--search warm`` vs ``--search scratch``): the same tasks,
rules, sources, seeds and initial points, so each trial has its twin.

Run: ``.venv/bin/python benchmarks/compare_fits.py NEW.json OLD.json [--common]``
(``--common``: compare the trials both runs have, e.g. a run of more rules against one
of fewer).

Prints per rule x source: mean demos (new, old), the paired mean difference with its
95 % t interval, how many twins needed the same number of demos, cap hits, and the
efficacy-drop rate: trials whose efficacy curve falls at some step (by any amount, and
by more than 5 points).
"""

from __future__ import annotations

import json
import sys

import numpy as np
from scipy import stats


def trials(path: str) -> dict[tuple, dict]:
    data = json.loads(open(path).read())
    out = {}
    for task, block in data["tasks"].items():
        for t in block["trials"]:
            out[(task, t["rule"], t["source"], t["seed"], t["initial_point"])] = t
    return out


def drops(t: dict, by: float) -> bool:
    c = t["efficacy_curve"]
    return any(b < a - by for a, b in zip(c, c[1:]))


def main() -> int:
    new, old = trials(sys.argv[1]), trials(sys.argv[2])
    if "--common" in sys.argv[3:]:
        both = set(new) & set(old)
        new, old = {k: new[k] for k in both}, {k: old[k] for k in both}
    if set(new) != set(old):
        print(f"the runs differ in their trials: {len(set(new) ^ set(old))} without a twin")
        return 1
    cells = sorted({k[:3] for k in new})
    print(f"{'task':<6} {'rule':<10} {'source':<8} {'n':>4} {'new':>6} {'old':>6} {'diff [95% CI]':<22} {'same':>5} "
          f"{'cap new/old':>11} {'drop new/old':>13} {'>5pt new/old':>13}")
    for cell in cells + [("all", "", "")]:
        keys = [k for k in new if k[:3] == cell or cell[0] == "all"]
        a = np.array([new[k]["n_demos"] for k in keys], float)
        b = np.array([old[k]["n_demos"] for k in keys], float)
        d = a - b
        half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan
        cap = (np.mean([not new[k]["reached"] for k in keys]), np.mean([not old[k]["reached"] for k in keys]))
        dr = (np.mean([drops(new[k], 0) for k in keys]), np.mean([drops(old[k], 0) for k in keys]))
        dr5 = (np.mean([drops(new[k], 0.05) for k in keys]), np.mean([drops(old[k], 0.05) for k in keys]))
        print(f"{cell[0]:<6} {cell[1]:<10} {cell[2]:<8} {len(d):>4} {a.mean():6.2f} {b.mean():6.2f} "
              f"{d.mean():+6.2f} [{d.mean() - half:+.2f}, {d.mean() + half:+.2f}]   {np.mean(d == 0) * 100:4.0f}% "
              f"{cap[0] * 100:5.1f}/{cap[1] * 100:<5.1f} {dr[0] * 100:6.1f}/{dr[1] * 100:<6.1f} {dr5[0] * 100:6.1f}/{dr5[1] * 100:<6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
