"""The pure pieces of the simulation experiment (paper section IV-C): a trial's record,
the initial points, and the statistics over trials.

The trials themselves are teaching sessions, run by ``lfdlog.experiment``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import stats

from .task import TaskSpec


@dataclass
class Trial:
    """One trial: its rule, demo source and first grid point; the demos it took, its final
    efficacy and efficiency, whether it met the stop rule, the points in order and the
    efficacy after each demo."""

    rule: str
    source: str
    initial_point: int
    n_demos: int
    efficacy: float
    efficiency: float
    reached: bool
    points: list[int] = field(default_factory=list)
    efficacy_curve: list[float] = field(default_factory=list)
    seed: int = 0
    oracle: bool = False  # the rule's predictions came from the library it was scored on
    k_curve: list[int] = field(default_factory=list)  # K chosen by BIC after each demo


def initial_points(task: TaskSpec, n: int | None) -> list[int]:
    """``n`` initial grid points spread evenly over the grid (all points when ``n`` is None)."""
    G = task.n_points
    if n is None or n >= G:
        return list(range(G))
    if n < 1:
        raise ValueError(f"--points must be at least 1, got {n}")
    return sorted({int(round(x)) for x in np.linspace(0, G - 1, n)})


# ---------------------------------------------------------------------- summary


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean and the two ends of its Student-t confidence interval."""
    x = np.asarray(values, dtype=float)
    m = float(x.mean())
    if x.size < 2 or np.all(x == x[0]):
        return m, m, m
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - half, m + half


def summarise(trials: Sequence[Trial]) -> dict:
    """Per rule x source: mean efficiency (95 % CI), mean demos, efficacy, share reached;
    and the entropy/heuristic efficiency ratio per source."""
    groups: dict[tuple[str, str], list[Trial]] = {}
    for t in trials:
        groups.setdefault((t.rule, t.source), []).append(t)
    rows = []
    for (rule, source), ts in groups.items():
        m, lo, hi = mean_ci([t.efficiency for t in ts])
        rows.append(
            {
                "rule": rule,
                "source": source,
                "trials": len(ts),
                "efficiency_mean": m,
                "efficiency_ci95": [lo, hi],
                "n_demos_mean": float(np.mean([t.n_demos for t in ts])),
                "efficacy_mean": float(np.mean([t.efficacy for t in ts])),
                "reached_share": float(np.mean([t.reached for t in ts])),
            }
        )
    eff = {(r["rule"], r["source"]): r["efficiency_mean"] for r in rows}
    ratios = {}
    for source in sorted({s for _, s in eff}):
        if ("entropy", source) in eff and ("heuristic", source) in eff and eff[("heuristic", source)] > 0:
            ratios[source] = eff[("entropy", source)] / eff[("heuristic", source)]
    drops = {}
    for rule in sorted({r for r, _ in eff}):
        if (rule, "planner") in eff and (rule, "expert") in eff and eff[(rule, "expert")] > 0:
            # The paper's "decrease by X %" from planner to expert: (planner - expert) / expert.
            drops[rule] = (eff[(rule, "planner")] - eff[(rule, "expert")]) / eff[(rule, "expert")] * 100.0
    return {"groups": rows, "entropy_over_heuristic": ratios, "planner_to_expert_drop_percent": drops}


def trials_as_dicts(trials: Sequence[Trial]) -> list[dict]:
    return [asdict(t) for t in trials]
