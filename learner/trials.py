"""The pure pieces of the simulation experiment (paper section IV-C): a trial's record,
the initial points, and the trials as rows for ``learner.analysis``.

The trials themselves are teaching sessions, run by ``lfdlog.experiment``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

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
    k_curve: list[int] = field(default_factory=list)  # what BIC chose after each demo: K (TP-GMM) or the basis count (ProMP)


def initial_points(task: TaskSpec, n: int | None) -> list[int]:
    """``n`` initial grid points spread evenly over the grid (all points when ``n`` is None)."""
    G = task.n_points
    if n is None or n >= G:
        return list(range(G))
    if n < 1:
        raise ValueError(f"--points must be at least 1, got {n}")
    return sorted({int(round(x)) for x in np.linspace(0, G - 1, n)})


def trials_as_dicts(trials: Sequence[Trial]) -> list[dict]:
    """The trials as plain rows (the input of ``learner.analysis``)."""
    return [asdict(t) for t in trials]
