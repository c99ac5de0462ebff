"""Outcomes of experiment runs side by side (e.g. the same experiment with different
``LearnerSettings.reproduction``): per run, task and demo source, the mean and median
demos to 90 % (the cap counts as reached at the cap), cap hits, the share of trials whose
efficacy falls by more than 5 points at some step, and the entropy / heuristic
efficiency ratio with its paired BCa 95 % CI (``learner.analysis.ratio_ci``, pairs: the
same seed and initial point). For paired differences between two runs use
``compare_fits.py``.

Run: ``.venv/bin/python benchmarks/reproduction_outcomes.py LABEL=RUN.json ...``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learner.analysis import ratio_ci  # noqa: E402


def drops(curve: list[float], by: float = 0.05) -> bool:
    return any(b < a - by for a, b in zip(curve, curve[1:]))


def main() -> int:
    runs = [a.split("=", 1) for a in sys.argv[1:]]
    if not runs or any(len(r) != 2 for r in runs):
        print("usage: reproduction_outcomes.py LABEL=RUN.json ...")
        return 2
    print(f"{'run':<14} {'task':<12} {'source':<8} {'rule':<10} {'n':>4} {'mean':>6} {'median':>6} {'cap':>6} {'drop>5':>7}   entropy/heuristic [95% CI]")
    for label, path in runs:
        data = json.loads(Path(path).read_text())
        for task, block in data["tasks"].items():
            trials = block["trials"]
            for source in ("planner", "expert"):
                eff = {}
                for rule in ("entropy", "heuristic"):
                    ts = [t for t in trials if t["source"] == source and t["rule"] == rule]
                    if not ts:
                        continue
                    n = np.array([t["n_demos"] for t in ts], float)
                    cap = np.mean([not t["reached"] for t in ts])
                    dr = np.mean([drops(t["efficacy_curve"]) for t in ts])
                    eff[rule] = {(t["seed"], t["initial_point"]): t["efficiency"] for t in ts}
                    print(f"{label:<14} {task:<12} {source:<8} {rule:<10} {len(ts):>4} {n.mean():6.2f} {np.median(n):6.1f} "
                          f"{cap * 100:5.1f}% {dr * 100:6.1f}%")
                if len(eff) == 2:
                    keys = sorted(set(eff["entropy"]) & set(eff["heuristic"]))
                    x = np.array([eff["entropy"][k] for k in keys])
                    y = np.array([eff["heuristic"][k] for k in keys])
                    r, lo, hi = ratio_ci(x, y)
                    print(f"{label:<14} {task:<12} {source:<8} {'ratio':<10} {len(keys):>4} {'':>6} {'':>6} {'':>6} {'':>7}   {r:.2f} [{lo:.2f}, {hi:.2f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
