"""Task-related information entropy over the test grid (paper eq. 1 and 2).

Eq. 2 gives each grid point i a failure score from the features of its reproduction,
each normalised by its maximum over the grid:

    p_i = (alpha * d_i / max d + beta * c_i / max c + gamma * o_i / max o) / (alpha + beta + gamma)

with d = ``d_goal``, c = ``n_collision``, o = ``n_outside`` (a feature whose maximum is
0 contributes 0). Dividing by the weight sum keeps p_i in [0, 1] so it can be read as a
probability; the relative weights are what the paper's alpha, beta, gamma set.

The paper then takes "the entropy of each region" with eq. 1, H = -sum p log p, without
saying what the events of a region are. The formulas offered (natural log, nats):

``paper`` (default, the faithful reading: one region per grid point, its event the
    failure with probability p_i):  H_i = -p_i ln p_i.
    Zero for a perfect reproduction, largest (1/e) at p_i = 1/e.
``binary``: the same p_i as a Bernoulli failure probability, both outcomes counted:
    H_i = -p_i ln p_i - (1 - p_i) ln(1 - p_i).  Largest (ln 2) at p_i = 1/2.
``grid``: the events are "the failure is at point i", a distribution over the grid,
    q_i = p_i / sum_j p_j, and each point holds its term of the grid's entropy:
    H_i = -q_i ln q_i.  The terms sum to the Shannon entropy of the failure distribution.
``neighbourhood``: a region is a point with its grid neighbours (3 x 3, clipped at the
    edges), and its entropy the binary entropy of the region's mean failure score:
    H_i = h(mean_{j in N(i)} p_j), h(x) = -x ln x - (1 - x) ln(1 - x).
    Largest on the border between successful and failing areas.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .scoring import Evaluation

Formula = Literal["paper", "binary", "grid", "neighbourhood"]
FORMULAS: tuple[str, ...] = ("paper", "binary", "grid", "neighbourhood")


@dataclass(frozen=True)
class EntropyWeights:
    """The weights alpha (goal distance), beta (collisions), gamma (outside samples) of eq. 2."""

    alpha: float = 1.0
    beta: float = 1.0
    gamma: float = 1.0

    def __post_init__(self) -> None:
        values = (self.alpha, self.beta, self.gamma)
        if not all(np.isfinite(v) for v in values):
            raise ValueError(f"entropy weights must be finite, got alpha={self.alpha}, beta={self.beta}, gamma={self.gamma}")
        if any(v < 0 for v in values):
            raise ValueError(f"entropy weights must be non-negative, got alpha={self.alpha}, beta={self.beta}, gamma={self.gamma}")
        if sum(values) == 0:
            raise ValueError("entropy weights must not all be zero")

    @classmethod
    def parse(cls, text: str) -> EntropyWeights:
        """From ``"a,b,g"`` (e.g. ``"1,1,1"``)."""
        parts = text.split(",")
        if len(parts) != 3:
            raise ValueError(f"weights must be three numbers 'alpha,beta,gamma', got {text!r}")
        try:
            a, b, g = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"weights must be three numbers 'alpha,beta,gamma', got {text!r}") from None
        return cls(a, b, g)

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.alpha, self.beta, self.gamma)


def _normalised(x: np.ndarray) -> np.ndarray:
    top = float(np.max(x)) if x.size else 0.0
    return np.asarray(x, float) / top if top > 0 else np.zeros(x.shape)


def failure_probability(evaluation: Evaluation, weights: EntropyWeights) -> np.ndarray:
    """p_i of eq. 2 (G,), in [0, 1]; see the module docstring."""
    w = weights.as_tuple()
    p = (
        w[0] * _normalised(evaluation.d_goal)
        + w[1] * _normalised(evaluation.n_collision)
        + w[2] * _normalised(evaluation.n_outside)
    ) / sum(w)
    return np.clip(p, 0.0, 1.0)


def _xlogx(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(x > 0, x * np.log(np.where(x > 0, x, 1.0)), 0.0)


def binary_entropy(x: np.ndarray) -> np.ndarray:
    """h(x) = -x ln x - (1 - x) ln(1 - x), with 0 ln 0 = 0."""
    x = np.clip(np.asarray(x, float), 0.0, 1.0)
    return -_xlogx(x) - _xlogx(1.0 - x)


def neighbourhood_mean(values: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """Mean of ``values`` (G,) over each point's 3 x 3 grid neighbourhood, clipped at the edges."""
    rows, cols = grid_shape
    v = np.asarray(values, float).reshape(rows, cols)
    padded = np.pad(v, 1, constant_values=np.nan)
    stack = np.stack([padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
    return np.nanmean(stack, axis=0).ravel()


def entropy_map(
    evaluation: Evaluation,
    weights: EntropyWeights = EntropyWeights(),
    formula: Formula = "paper",
    grid_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """Entropy of each grid point's region (G,), in nats; see the module docstring.

    ``grid_shape`` (rows, cols) is needed by the ``neighbourhood`` formula.
    """
    p = failure_probability(evaluation, weights)
    if formula == "paper":
        return -_xlogx(p)
    if formula == "binary":
        return binary_entropy(p)
    if formula == "grid":
        total = p.sum()
        return -_xlogx(p / total) if total > 0 else np.zeros_like(p)
    if formula == "neighbourhood":
        if grid_shape is None or grid_shape[0] * grid_shape[1] != p.size:
            raise ValueError(f"the neighbourhood formula needs the grid shape (rows, cols) of the {p.size} points")
        return binary_entropy(neighbourhood_mean(p, grid_shape))
    raise ValueError(f"entropy formula must be one of {FORMULAS}, got {formula!r}")
