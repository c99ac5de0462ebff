"""Probabilistic movement primitives (ProMP): the second learner family (issue 24).

Paraschos, Daniel, Peters, Neumann, "Probabilistic Movement Primitives", NIPS 2013. A
demonstration is a path y(t), t the phase in [0, 1] (the task's time base), written as
``y_d(t) = phi(t) . w_d + eps`` per dimension d: ``phi(t)`` are n normalised Gaussian
basis functions (centres evenly spaced over [0, 1], variance ``h = 1 / (8 n^2 ln(1/0.7))``:
the width convention of the ``movement_primitives`` package, which the tests use as an
oracle; the paper gives none), the same for every dimension; ``w`` (D n weights, dimension
major) is Gaussian, ``w ~ N(mu_w, Sigma_w)``, and ``eps ~ N(0, sigma^2)``.

Fit (closed form; it depends only on the set of demos, never on their order but for the
rounding of sums):

* each demo's weights by ridge regression, ``w_i = (Phi^T Phi + lambda I)^-1 Phi^T y_i``
  (``lambda = RIDGE`` times the trace's mean: only against a singular ``Phi^T Phi``);
* ``sigma^2``: the demos' mean squared residual, plus ``reg`` (m^2);
* ``mu_w``: the mean of the ``w_i``; ``Sigma_w = (S + kappa s^2 I) / (N + kappa) + reg I``,
  S the scatter of the ``w_i`` about ``mu_w``: the sample covariance shrunk towards an
  isotropic prior of standard deviation s (m) worth ``kappa`` demonstrations (the
  posterior mean of an inverse-Wishart prior, read as a shrinkage estimator), so one or
  two demos give a proper distribution;
* n, the number of basis functions, by BIC over a range of the demos' regression fit:
  ``BIC(n) = N T D ln(RSS_n / (N T D)) + N D n ln(N T D)`` (a weight per basis,
  dimension and demo); ties go to the smaller n.

Reproduction in a situation (start s, goal g: the frames' origins, as the TP-GMM's): the
weight distribution conditioned on ``y(0) = s`` and ``y(1) = g``, both observed with
noise ``sigma^2`` (paper eq. 5-6): ``mu' = mu + K (o - H mu)``, ``K = Sigma H^T (H Sigma
H^T + sigma^2 I)^-1``, H the bases at t = 0 and 1. The gain is the same in every situation,
so a grid of G situations is one matrix product. The mean path is ``phi(t) . mu'_d``;
the covariance of a step ``Psi_t Sigma' Psi_t^T + sigma^2 I``.

A single Gaussian over paths: where the demos pass an obstacle on both sides, the mean
passes through it. That is the family's nature, not a defect of this code (docs/learner.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .checks import as_finite_array, check_shape

OVERLAP = 0.7  # neighbouring basis functions' overlap (movement_primitives' convention for the width)
RIDGE = 1e-10  # ridge of the per-demo regression, relative to the mean of diag(Phi^T Phi)
MAX_BASIS = 200  # basis functions per dimension: beyond any path the time base can hold


def basis_width(n: int) -> float:
    """The variance h (in phase^2) of each of ``n`` basis functions."""
    return 1.0 / (8.0 * n * n * math.log(1.0 / OVERLAP))


def basis(t: np.ndarray, n: int) -> np.ndarray:
    """The n normalised Gaussian basis functions at phases ``t`` (T,): (T, n), rows sum to 1."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_BASIS:
        raise ValueError(f"a ProMP needs 1..{MAX_BASIS} basis functions, got {n!r}")
    centres = np.linspace(0.0, 1.0, int(n))
    act = np.exp(-((np.asarray(t, dtype=float)[:, None] - centres[None, :]) ** 2) / (2.0 * basis_width(int(n))))
    return act / act.sum(axis=1, keepdims=True)


def _weights(phi: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ridge-regression weights (n, D) of a path ``y`` (T, D) on ``phi`` (T, n)."""
    gram = phi.T @ phi
    lam = RIDGE * float(np.trace(gram)) / gram.shape[0]
    return np.linalg.solve(gram + lam * np.eye(gram.shape[0]), phi.T @ y)


@dataclass(frozen=True, eq=False)
class ProMP:
    """A fitted ProMP over D dimensions with ``n_basis`` basis functions per dimension.

    weight_mean : (D n,), dimension major (the n weights of dimension 0 first).
    weight_cov : (D n, D n), symmetric positive definite.
    noise_var : sigma^2 (m^2), the observation noise of conditioning and of each step.
    """

    n_basis: int
    weight_mean: np.ndarray
    weight_cov: np.ndarray
    noise_var: float

    def __post_init__(self) -> None:
        basis(np.zeros(1), self.n_basis)  # checks n_basis
        mean = as_finite_array(self.weight_mean, "weight_mean", ndim=1)
        cov = as_finite_array(self.weight_cov, "weight_cov", ndim=2)
        if mean.shape[0] % self.n_basis or mean.shape[0] == 0:
            raise ValueError(f"weight_mean has {mean.shape[0]} weights: not a whole number of dimensions of {self.n_basis} basis functions")
        check_shape(cov, (mean.shape[0], mean.shape[0]), "weight_cov")
        if not np.allclose(cov, cov.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(cov).max()))):
            raise ValueError("weight_cov must be symmetric")
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ValueError("weight_cov must be positive definite") from None
        if not (math.isfinite(self.noise_var) and self.noise_var > 0):
            raise ValueError(f"noise_var must be a positive number of m^2, got {self.noise_var!r}")
        for arr in (mean, cov):
            arr.setflags(write=False)
        object.__setattr__(self, "weight_mean", mean)
        object.__setattr__(self, "weight_cov", cov)
        object.__setattr__(self, "noise_var", float(self.noise_var))

    @property
    def n_dims(self) -> int:
        return self.weight_mean.shape[0] // self.n_basis

    def _observation(self) -> np.ndarray:
        """H (2 D, D n): the bases at t = 0 (rows 0..D-1) and t = 1 (rows D..2D-1)."""
        ends = basis(np.array([0.0, 1.0]), self.n_basis)  # (2, n)
        D, n = self.n_dims, self.n_basis
        H = np.zeros((2 * D, D * n))
        for d in range(D):
            H[d, d * n:(d + 1) * n] = ends[0]
            H[D + d, d * n:(d + 1) * n] = ends[1]
        return H

    def condition(self, starts: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The weight distribution in each of R situations: means (R, D n) and the one
        covariance (D n, D n) they share (it does not depend on the observed values)."""
        starts = as_finite_array(starts, "starts", ndim=2)
        goals = as_finite_array(goals, "goals", ndim=2)
        D = self.n_dims
        if starts.shape[1] != D or goals.shape != starts.shape:
            raise ValueError(f"starts and goals must both be (R, {D}), got {starts.shape} and {goals.shape}")
        H = self._observation()
        S = self.weight_cov
        innovation = H @ S @ H.T + self.noise_var * np.eye(2 * D)
        gain = np.linalg.solve(innovation, H @ S).T  # S H^T innovation^-1 (innovation and S symmetric)
        observed = np.concatenate([starts, goals], axis=1)  # (R, 2 D)
        means = self.weight_mean + (observed - H @ self.weight_mean) @ gain.T
        cov = S - gain @ H @ S
        return means, 0.5 * (cov + cov.T)

    def reproduce_batch(self, t: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reproduce R situations: mean paths (R, T, D) and step covariances (R, T, D, D)."""
        t = as_finite_array(t, "t", ndim=1)
        means, cov = self.condition(starts, goals)
        phi = basis(t, self.n_basis)  # (T, n)
        D, n = self.n_dims, self.n_basis
        paths = np.einsum("tn,rdn->rtd", phi, means.reshape(len(means), D, n))
        blocks = cov.reshape(D, n, D, n)
        step = np.einsum("tn,dnem,tm->tde", phi, blocks, phi) + self.noise_var * np.eye(D)
        return paths, np.broadcast_to(step, (len(means),) + step.shape)


def _demo_arrays(demos: Sequence[np.ndarray]) -> list[np.ndarray]:
    if not demos:
        raise ValueError("a ProMP needs at least one demonstration")
    out = []
    for i, d in enumerate(demos):
        a = as_finite_array(d, f"demo {i}", ndim=2)
        if a.shape[1] < 2 or a.shape[0] < 2:
            raise ValueError(f"demo {i} must be (T >= 2, 1 + D) with the phase first, got {a.shape}")
        if out and a.shape[1] != out[0].shape[1]:
            raise ValueError(f"demo {i} has {a.shape[1] - 1} dimensions, demo 0 {out[0].shape[1] - 1}")
        out.append(a)
    return out


def bic_scores(demos: Sequence[np.ndarray], candidates: Sequence[int]) -> dict[int, float]:
    """BIC of the demos' regression fit for each basis count (module docstring)."""
    arrays = _demo_arrays(demos)
    N, D = len(arrays), arrays[0].shape[1] - 1
    m = sum(a.shape[0] for a in arrays) * D  # N T D observations
    scores: dict[int, float] = {}
    for n in candidates:
        rss = 0.0
        for a in arrays:
            phi = basis(a[:, 0], n)
            rss += float(np.sum((a[:, 1:] - phi @ _weights(phi, a[:, 1:])) ** 2))
        # A path the bases fit exactly (rss 0) would score -inf at every n: floor at the
        # float rounding of the paths' own size.
        floor = m * (np.finfo(float).eps * max(1.0, max(float(np.abs(a[:, 1:]).max()) for a in arrays))) ** 2
        scores[int(n)] = m * math.log(max(rss, floor) / m) + N * D * n * math.log(m)
    return scores


def fit_promp(
    demos: Sequence[np.ndarray],
    basis_range: tuple[int, int],
    prior_sd: float,
    prior_weight: float = 1.0,
    reg: float = 1e-6,
) -> tuple[ProMP, dict[int, float]]:
    """Fit a ProMP to demos (T_i, 1 + D) (phase first), n by BIC over ``basis_range``
    (first, last inclusive, at most the shortest demo's length); returns (model, {n: BIC})."""
    arrays = _demo_arrays(demos)
    lo, hi = basis_range
    if not 1 <= lo <= hi <= MAX_BASIS:
        raise ValueError(f"basis_range must be (first, last) with 1 <= first <= last <= {MAX_BASIS}, got {basis_range}")
    hi = min(hi, min(a.shape[0] for a in arrays))
    if hi < lo:
        raise ValueError(f"the shortest demo has {hi} samples: fewer than the {lo} basis functions asked for")
    if not (math.isfinite(prior_sd) and prior_sd > 0) or not (math.isfinite(prior_weight) and prior_weight > 0):
        raise ValueError(f"prior_sd and prior_weight must be positive numbers, got {prior_sd!r}, {prior_weight!r}")
    if not (math.isfinite(reg) and reg > 0):
        raise ValueError(f"reg must be a positive number of m^2, got {reg!r}")
    scores = bic_scores(arrays, range(lo, hi + 1))
    n = min(scores, key=lambda k: (scores[k], k))
    N, D = len(arrays), arrays[0].shape[1] - 1
    W, rss, count = [], 0.0, 0
    for a in arrays:
        phi = basis(a[:, 0], n)
        w = _weights(phi, a[:, 1:])  # (n, D)
        rss += float(np.sum((a[:, 1:] - phi @ w) ** 2))
        count += a.shape[0] * D
        W.append(w.T.reshape(-1))  # dimension major
    W = np.array(W)
    mean = W.mean(axis=0)
    scatter = (W - mean).T @ (W - mean)
    cov = (scatter + prior_weight * prior_sd**2 * np.eye(D * n)) / (N + prior_weight) + reg * np.eye(D * n)
    return ProMP(n, mean, 0.5 * (cov + cov.T), rss / count + reg), scores
