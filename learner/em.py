"""EM for task-parameterized mixtures, several models at once.

``fit_em`` runs EM for M models over the same data in lock-step, each with its own
number of components (padded to the largest K with empty slots), so that choosing K by
BIC costs one EM loop of slightly larger arrays instead of M loops: the cost of EM on
data of this size is per-call overhead, not arithmetic. A model leaves the batch at
the step where it converges, so each model's iterations are exactly those of a fit on
its own. The models share one data set (``SufficientStats``), or each has its own data
set of the same size (``StackedStats``: the lookahead rule's predicted demos, one fit per
candidate point, in one loop).

The E-step works in the log domain. For stacked local vectors x (n, P d), the rows of
``z`` are the per-frame outer products x x^T, x itself and 1; a Gaussian per frame has
a log density linear in z (-0.5 x'Lx + m'Lx + const), and the M-step moments are
weighted sums of the same rows, so each half-step is one matrix product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gaussians import LOG_2PI, inv_logdet_spd

# Floor for a component's total responsibility, so an empty component cannot divide by 0.
TINY = 1e-300
# Relative log-weights below this are raised to it: exp() of -708..-745 gives subnormal
# numbers, which cost ~50x more; exp(-700) ~ 1e-304 is still a normal number.
LOG_FLOOR = -700.0


class SufficientStats:
    """The per-sample rows ``z`` of centred local data x (n, P, d)."""

    def __init__(self, x: np.ndarray) -> None:
        n, P, d = x.shape
        self.n, self.P, self.d = n, P, d
        flat = x.reshape(n, P * d)
        outer = (x[..., :, None] * x[..., None, :]).reshape(n, P * d * d)
        self.zt = np.concatenate([outer, flat, np.ones((n, 1))], axis=1)  # (n, q + l + 1)
        self.z = np.ascontiguousarray(self.zt[:, :-1].T)  # (q + l, n)
        self.q = P * d * d
        self.l = P * d

    def responsibilities(
        self, priors: np.ndarray, means: np.ndarray, covs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Responsibilities (M, K, n) and the mean log-likelihood per sample (M,).

        priors (M, K) (0 for an empty slot), means (M, K, P, d), covs (M, K, P, d, d).
        """
        M, K = priors.shape
        P, d, q, l = self.P, self.d, self.q, self.l
        prec, logdet = inv_logdet_spd(covs)
        prec_mu = (prec @ means[..., None]).reshape(M * K, l)
        coef = np.empty((M * K, q + l))
        np.multiply(prec.reshape(M * K, q), -0.5, out=coef[:, :q])
        coef[:, q:] = prec_mu
        quad = np.einsum("ki,ki->k", prec_mu, means.reshape(M * K, l)).reshape(M, K) + logdet.sum(axis=-1)
        with np.errstate(divide="ignore"):
            const = np.log(priors) - 0.5 * (quad + P * d * LOG_2PI)  # -inf for empty slots
        log_joint = self._project(coef, M, K)
        log_joint += const[..., None]
        top = log_joint.max(axis=1)  # (M, n)
        log_joint -= top[:, None, :]
        # Empty slots (log prior -inf) end at the floor too: a weight of ~1e-304 against at
        # least one weight of 1 changes no sum, and their parameters are never used.
        np.maximum(log_joint, LOG_FLOOR, out=log_joint)
        resp = np.exp(log_joint, out=log_joint)
        total = resp.sum(axis=1)
        resp /= total[:, None, :]
        return resp, (np.log(total).sum(axis=1) + top.sum(axis=1)) / self.n

    def moments(self, resp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Responsibility totals (M, K), weighted means (M, K, P, d), second moments (M, K, P, d, d)."""
        M, K, _ = resp.shape
        P, d = self.P, self.d
        mom = self._weigh(resp)
        nk = mom[:, -1].copy()
        mom /= np.maximum(nk, TINY)[:, None]
        return (
            nk.reshape(M, K),
            mom[:, self.q : self.q + self.l].reshape(M, K, P, d),
            mom[:, : self.q].reshape(M, K, P, d, d),
        )

    def take(self, rows: np.ndarray) -> SufficientStats:
        """The statistics of models ``rows`` of a batch: all share these data."""
        return self

    def _project(self, coef: np.ndarray, M: int, K: int) -> np.ndarray:
        return (coef @ self.z).reshape(M, K, self.n)

    def _weigh(self, resp: np.ndarray) -> np.ndarray:
        M, K, n = resp.shape
        return resp.reshape(M * K, n) @ self.zt


class StackedStats(SufficientStats):
    """The rows ``z`` of M data sets of the same size, x (M, n, P, d): model m of a batch
    sees data set m (``fit_em`` over M fits on different data in one loop)."""

    def __init__(self, x: np.ndarray) -> None:
        M, n, P, d = x.shape
        self.n, self.P, self.d, self.M = n, P, d, M
        flat = x.reshape(M, n, P * d)
        outer = (x[..., :, None] * x[..., None, :]).reshape(M, n, P * d * d)
        self.zt = np.concatenate([outer, flat, np.ones((M, n, 1))], axis=2)  # (M, n, q + l + 1)
        self.z = np.ascontiguousarray(np.swapaxes(self.zt[..., :-1], 1, 2))  # (M, q + l, n)
        self.q = P * d * d
        self.l = P * d

    def take(self, rows: np.ndarray) -> StackedStats:
        if len(rows) == self.M and np.array_equal(rows, np.arange(self.M)):
            return self  # all of them (the last step of a batch that stops together): no copy
        out = object.__new__(StackedStats)
        out.__dict__.update(self.__dict__)
        out.zt, out.z = self.zt[rows], self.z[rows]
        out.M = len(out.zt)
        return out

    def _check(self, M: int) -> None:
        if M != self.M:
            raise ValueError(f"StackedStats holds {self.M} data sets, got parameters of {M} models")

    def _project(self, coef: np.ndarray, M: int, K: int) -> np.ndarray:
        self._check(M)
        return np.matmul(coef.reshape(M, K, -1), self.z)

    def _weigh(self, resp: np.ndarray) -> np.ndarray:
        M, K, _ = resp.shape
        self._check(M)
        return np.matmul(resp, self.zt).reshape(M * K, -1)


@dataclass
class EMResult:
    priors: np.ndarray  # (K,)
    means: np.ndarray  # (K, P, d), centred coordinates
    covariances: np.ndarray  # (K, P, d, d)
    n_iter: int
    converged: bool
    log_likelihood: float  # total over the samples, at the final parameters


def fit_em(
    stats: SufficientStats,
    inits: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    reg: float,
    min_iter: int,
    max_iter: int,
    tol: float,
) -> list[EMResult]:
    """Run EM from each initial (priors (K_m,), means, covariances); one result per init.

    ``stats`` is the data of every model (``SufficientStats``) or one data set per model
    (``StackedStats`` with M = ``len(inits)``).

    After EM step s (1-based) a model stops when ``s > min_iter`` and its mean
    log-likelihood (of the parameters the step started from) rose by less than ``tol``,
    or after ``max_iter`` steps. The M-step covariance is the weighted (biased)
    covariance + ``reg`` I in every frame; a component nobody is responsible for keeps
    its parameters.
    """
    M = len(inits)
    P, d, n = stats.P, stats.d, stats.n
    ks = [len(p) for p, _, _ in inits]
    K = max(ks)
    priors = np.zeros((M, K))
    means = np.zeros((M, K, P, d))
    covs = np.broadcast_to(np.eye(d), (M, K, P, d, d)).copy()
    for m, (p, mu, s) in enumerate(inits):
        priors[m, : ks[m]] = p
        means[m, : ks[m]] = mu
        covs[m, : ks[m]] = s
    eye = reg * np.eye(d)
    padded = min(ks) < K
    results: list[EMResult | None] = [None] * M
    active = np.arange(M)
    prev_ll = np.full(M, -np.inf)
    step = 0
    for step in range(1, max_iter + 1):
        resp, ll = stats.responsibilities(priors, means, covs)
        nk, new_means, second = stats.moments(resp)
        new_covs = second - new_means[..., :, None] * new_means[..., None, :]
        new_covs += eye
        if nk.min() < 1e-12 * n:
            # A component nobody is responsible for keeps its parameters (empty padding
            # slots included: their parameters are never used).
            empty = nk < 1e-12 * n
            new_means[empty] = means[empty]
            new_covs[empty] = covs[empty]
        if padded:
            priors = np.where(priors > 0, nk / n, 0.0)
        else:
            priors = nk / n
        means, covs = new_means, new_covs
        done = (ll - prev_ll < tol) if step > min_iter else np.zeros(len(active), bool)
        if step == max_iter:
            done = done | True
        if np.any(done):
            _, ll_final = stats.take(np.flatnonzero(done)).responsibilities(priors[done], means[done], covs[done])
            for j, m in enumerate(active[done]):
                k = ks[m]
                row = np.flatnonzero(done)[j]
                results[m] = EMResult(
                    priors[row, :k].copy(),
                    means[row, :k].copy(),
                    covs[row, :k].copy(),
                    step,
                    bool(ll[row] - prev_ll[row] < tol) and step > min_iter,
                    float(ll_final[j] * n),
                )
            keep = ~done
            active, priors, means, covs, ll = active[keep], priors[keep], means[keep], covs[keep], ll[keep]
            if active.size == 0:
                break
            stats = stats.take(np.flatnonzero(keep))
            # Shrink the padding to the largest K still running.
            k_left = max(ks[m] for m in active)
            priors, means, covs = priors[:, :k_left], means[:, :k_left], covs[:, :k_left]
            padded = min(ks[m] for m in active) < k_left
        prev_ll = ll
    return results  # type: ignore[return-value]
