"""JZS Bayes factors for ANOVA designs and t-tests, as R's BayesFactor computes them.

The model (Rouder, Morey, Speckman & Province 2012, "Default Bayes factors for ANOVA
designs"): y = mu 1 + X beta + e, e ~ N(0, sigma^2 I), a flat prior on mu, Jeffreys'
on sigma^2, and beta_k | g_k ~ N(0, g_k sigma^2 I) for the columns of effect k, with
g_k ~ InverseGamma(1/2, r_k^2 / 2) (a Cauchy of scale r_k on the standardised effect).
Default scales: fixed effects r = 1/2 ("medium"), random effects r = 1 ("nuisance").

Coding, as BayesFactor's: a fixed factor of a levels is its indicator matrix times the
a - 1 eigenvectors of the centring matrix I - J / a with eigenvalue 1 (orthonormal
sum-to-zero contrasts: +-1/sqrt(2) for two levels); a random factor is its full
indicator matrix; an interaction is the row-wise product of its factors' matrices. One
g per term. The flat prior on mu makes only the centred columns matter.

Integrating beta and sigma^2 out gives the Bayes factor against the intercept-only
model at given g (with S = y_c'y_c, b = X_c'y_c, D = diag(g) over the columns)

    BF(g) = |I + D^1/2 X'X D^1/2|^(-1/2) (1 - b' D^1/2 (I + D^1/2 X'X D^1/2)^-1 D^1/2 b / S)^(-(N-1)/2)

and BF = E_prior[BF(g)]. One g: adaptive quadrature over log g (scipy ``quad``), its
error bound as the proportional error. Several g: the mode of the log integrand in
log g (the Laplace point), then importance sampling from a Student-t around it
(covariance from the Hessian), seeded, with the proportional Monte Carlo error
sd(w) / (mean(w) sqrt(n)) (BayesFactor's ``propErrorEst``; it uses independent normals).

Numbers are natural logs unless named ``log10``. Pure numpy/scipy.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import integrate, optimize, special, stats

R_FIXED = 0.5  # "medium"
R_RANDOM = 1.0  # "nuisance"
R_TTEST = math.sqrt(2) / 2  # ttestBF's "medium"
TAU_MAX = 25.0  # log g beyond which a sampled integrand counts as 0 (see LinearModel.log_bf_g)


@dataclass(frozen=True)
class Marginal:
    """log BF of a model against the intercept-only model, with its proportional error."""

    log_bf: float
    error: float  # proportional error of BF (about the error of log BF)
    method: str  # "quadrature", "importance" or "exact" (no effect)


def _log_ig(g: np.ndarray, r: np.ndarray) -> np.ndarray:
    """log density of InverseGamma(1/2, r^2/2) at g."""
    b = r * r / 2
    return 0.5 * np.log(b) - special.gammaln(0.5) - 1.5 * np.log(g) - b / g


def factor_matrix(labels: Sequence[object], random: bool) -> np.ndarray:
    """A factor's columns: full indicators (random) or orthonormal sum-to-zero contrasts (fixed)."""
    levels = sorted(set(labels), key=str)
    ind = np.array([[lab == lev for lev in levels] for lab in labels], dtype=float)
    if random:
        return ind
    a = len(levels)
    if a < 2:
        raise ValueError(f"a fixed factor needs at least 2 levels, got {levels}")
    vals, vecs = np.linalg.eigh(np.eye(a) - 1.0 / a)
    return ind @ vecs[:, vals > 0.5]  # the a - 1 eigenvectors of eigenvalue 1


def term_matrix(term: str, factors: Mapping[str, Sequence[object]], random: Sequence[str]) -> np.ndarray:
    """Columns of a term ``"a"`` or ``"a:b"``: row-wise products of its factors' columns."""
    mats = [factor_matrix(factors[f], f in random) for f in term.split(":")]
    out = mats[0]
    for m in mats[1:]:
        out = (out[:, :, None] * m[:, None, :]).reshape(out.shape[0], -1)
    return out


class LinearModel:
    """The g-prior integrand of one model: design columns, one g per term.

    The term with the most columns (the random block, when there is one) is handled
    through the eigenvectors of its X'X, the others through a small Schur complement,
    so a sample costs O(p_big p_small^2) rather than O(p^3).
    """

    def __init__(self, y: np.ndarray, blocks: Sequence[np.ndarray], rscales: Sequence[float]) -> None:
        y = np.asarray(y, dtype=float)
        self.n = y.size
        yc = y - y.mean()
        self.ss = float(yc @ yc)
        if self.ss <= 0:
            raise ValueError("y has no variance: no Bayes factor")
        self.r = np.asarray(rscales, dtype=float)
        self.k = len(blocks)
        cen = [b - b.mean(axis=0) for b in blocks]
        self.big = int(np.argmax([b.shape[1] for b in blocks]))
        small = [i for i in range(self.k) if i != self.big]
        xb = cen[self.big]
        lam, vec = np.linalg.eigh(xb.T @ xb)
        keep = lam > 1e-10 * max(float(lam.max()), 1e-300)  # centring leaves null directions: they add nothing
        u = vec[:, keep]
        self.lam = lam[keep]
        self.c = u.T @ (xb.T @ yc)  # big term's X'y in its eigenbasis
        xs = np.hstack([cen[i] for i in small]) if small else np.zeros((self.n, 0))
        self.smap = np.concatenate([np.full(cen[i].shape[1], i) for i in small]) if small else np.zeros(0, dtype=int)
        self.sts = xs.T @ xs
        self.sty = xs.T @ yc
        self.cross = (xs.T @ xb) @ u  # S'B U, (p_small, p_big)

    def log_bf_g(self, tau: np.ndarray) -> np.ndarray:
        """log BF(g) against the intercept-only model at log g = tau, shape (m, k) -> (m,)."""
        tau = np.atleast_2d(tau)
        out = np.full(tau.shape[0], -np.inf)
        # Beyond g = e^25 for a small term the prior's mass is < 1e-5 of the total and its
        # Schur complement loses its unit diagonal to rounding: those samples count as 0.
        ok = np.all(np.delete(tau, self.big, axis=1) < TAU_MAX, axis=1) if self.k > 1 else np.ones(tau.shape[0], bool)
        t = tau[ok]
        gb = np.exp(t[:, self.big])[:, None]  # (m, 1)
        inv = 1.0 / (1.0 + gb * self.lam[None])  # (m, p_big)
        logdet = -np.log(inv).sum(axis=1)
        quad = (gb * self.c[None] ** 2 * inv).sum(axis=1)
        if self.smap.size:
            d = np.exp(0.5 * t[:, self.smap])  # D_s^1/2, (m, p_small)
            inner = self.sts[None] - (self.cross[None] * (gb * inv)[:, None, :]) @ self.cross.T
            schur = d[:, :, None] * inner * d[:, None, :]
            schur[:, np.arange(schur.shape[1]), np.arange(schur.shape[1])] += 1.0
            w = d * (self.sty[None] - (gb * inv * self.c[None]) @ self.cross.T)
            chol = np.linalg.cholesky(schur)
            logdet = logdet + 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
            v = np.linalg.solve(chol, w[:, :, None])[:, :, 0]
            quad = quad + (v * v).sum(axis=1)
        frac = np.maximum(1.0 - quad / self.ss, 1e-300)
        out[ok] = -0.5 * logdet - (self.n - 1) / 2 * np.log(frac)
        return out

    def log_integrand(self, tau: np.ndarray) -> np.ndarray:
        """log of BF(g) p(g) |dg/dtau| at tau = log g, shape (m, k) -> (m,)."""
        tau = np.atleast_2d(tau)
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            g = np.exp(np.minimum(tau, 700.0))
            prior = (_log_ig(g, self.r[None]) + tau).sum(axis=1)
            return np.where(np.isfinite(prior), self.log_bf_g(tau) + prior, -np.inf)

    def _mode(self) -> tuple[np.ndarray, float]:
        """The maximum of the log integrand over log g: the best of a coarse grid, refined."""
        axis = np.linspace(-12.0, 12.0, 13 if self.k <= 2 else 7)
        grid = np.array(list(itertools.product(axis, repeat=self.k)))
        vals = np.concatenate([self.log_integrand(c) for c in np.array_split(grid, max(1, grid.shape[0] // 500))])
        start = grid[int(np.argmax(vals))]
        f = lambda t: -float(self.log_integrand(t[None])[0])  # noqa: E731
        # The mode only centres the proposal (and scales the quadrature): BFGS's precision is plenty.
        res = optimize.minimize(f, start, method="BFGS", options={"gtol": 1e-6})
        x, top = (res.x, -float(res.fun)) if -res.fun >= vals.max() else (start, float(vals.max()))
        return np.atleast_1d(x), top

    def marginal(self, iterations: int = 20000, seed: int = 0) -> Marginal:
        """log BF against the intercept-only model: quadrature for one g, importance sampling for several."""
        mode, top = self._mode()
        if self.k == 1:
            h = lambda t: math.exp(float(self.log_integrand(np.array([[t]]))[0]) - top)  # noqa: E731
            val, err = _quad_around(h, float(mode[0]))
            return Marginal(top + math.log(val), err / val, "quadrature")
        hess = _hessian(lambda t: float(self.log_integrand(t[None])[0]), mode)
        cov = np.linalg.inv(-hess) if np.all(np.linalg.eigvalsh(-hess) > 0) else np.eye(self.k)
        df = 4.0
        rng = np.random.default_rng(seed)
        prop = stats.multivariate_t(loc=mode, shape=cov * 1.5, df=df, seed=rng)
        tau = prop.rvs(size=iterations).reshape(iterations, self.k)
        logw = np.concatenate([self.log_integrand(c) for c in np.array_split(tau, max(1, iterations // 2000))]) - prop.logpdf(tau)
        logw = logw[np.isfinite(logw)]
        m = logw.max()
        w = np.exp(logw - m)
        mean = w.mean()
        err = float(w.std(ddof=1) / math.sqrt(w.size) / mean)
        return Marginal(float(m + math.log(mean)), err, "importance")


def _quad_around(h, mode: float) -> tuple[float, float]:
    # Over log g, split at the mode: left of it the prior's exp(-r^2 / 2g) vanishes within
    # a few units, right of it the integrand falls at least as e^(-tau/2) (< e^-40 at +80).
    v1, e1 = integrate.quad(h, mode - 40.0, mode, epsabs=0, epsrel=1e-10, limit=500)
    v2, e2 = integrate.quad(h, mode, mode + 80.0, epsabs=0, epsrel=1e-10, limit=500)
    return v1 + v2, e1 + e2


def _hessian(f, x: np.ndarray, h: float = 1e-3) -> np.ndarray:
    k = x.size
    out = np.empty((k, k))
    e = np.eye(k) * h
    for i in range(k):
        for j in range(i, k):
            v = (f(x + e[i] + e[j]) - f(x + e[i] - e[j]) - f(x - e[i] + e[j]) + f(x - e[i] - e[j])) / (4 * h * h)
            out[i, j] = out[j, i] = v
    return out


def model_marginal(y: Sequence[float], factors: Mapping[str, Sequence[object]], terms: Sequence[str],
                   random: Sequence[str] = (), r_fixed: float = R_FIXED, r_random: float = R_RANDOM,
                   iterations: int = 20000, seed: int = 0) -> Marginal:
    """log BF of the model with ``terms`` against the intercept-only model."""
    if not terms:
        return Marginal(0.0, 0.0, "exact")
    blocks = [term_matrix(t, factors, random) for t in terms]
    rs = [r_random if any(f in random for f in t.split(":")) else r_fixed for t in terms]
    return LinearModel(np.asarray(y, dtype=float), blocks, rs).marginal(iterations, seed)


def anova_models(fixed: Sequence[str]) -> list[tuple[str, ...]]:
    """anovaBF's default model set ("withmain"): every set of main effects, and each
    interaction only with all its main effects."""
    out = []
    for size in range(1, len(fixed) + 1):
        for mains in itertools.combinations(fixed, size):
            inter = [":".join(c) for s in range(2, len(mains) + 1) for c in itertools.combinations(mains, s)]
            for s in range(len(inter) + 1):
                for extra in itertools.combinations(inter, s):
                    if all(all(":".join(c) in extra for s2 in range(2, len(i.split(":")))
                               for c in itertools.combinations(i.split(":"), s2)) for i in extra):
                        out.append(tuple(mains) + extra)
    return out


def anova_bf(y: Sequence[float], factors: Mapping[str, Sequence[object]], fixed: Sequence[str],
             random: Sequence[str] = (), r_fixed: float = R_FIXED, r_random: float = R_RANDOM,
             iterations: int = 20000, seed: int = 0) -> dict[str, Marginal]:
    """anovaBF: every model (named like BayesFactor, ``"a + b + a:b + s"``) against the
    model of the random effects alone (the intercept when there are none)."""
    base = model_marginal(y, factors, list(random), random, r_fixed, r_random, iterations, seed)
    out = {}
    for i, terms in enumerate(anova_models(fixed)):
        m = model_marginal(y, factors, list(terms) + list(random), random, r_fixed, r_random, iterations, seed + 1 + i)
        out[" + ".join(list(terms) + list(random))] = Marginal(m.log_bf - base.log_bf, math.hypot(m.error, base.error), m.method)
    return out


def ratio(a: Marginal, b: Marginal) -> Marginal:
    """The Bayes factor of model a over model b (both against the same base)."""
    return Marginal(a.log_bf - b.log_bf, math.hypot(a.error, b.error), a.method)


def ttest_bf(x: Sequence[float], y: Sequence[float] | None = None, paired: bool = False, mu: float = 0.0,
             r: float = R_TTEST) -> Marginal:
    """ttestBF: the JZS Bayes factor of a one-sample (``y`` None), paired or independent
    t-test (Rouder et al. 2009), Cauchy prior of scale ``r`` on the standardised effect."""
    a = np.asarray(x, dtype=float)
    if y is None or paired:
        d = a - (np.asarray(y, dtype=float) if y is not None else 0.0) - mu
        if d.size < 2 or np.std(d) == 0:
            raise ValueError(f"a one-sample/paired t-test needs >= 2 values with variance, got {d.size}")
        t = float(stats.ttest_1samp(d, 0.0).statistic)
        neff, nu = float(d.size), float(d.size - 1)
    else:
        b = np.asarray(y, dtype=float)
        if a.size < 2 or b.size < 2:
            raise ValueError(f"an independent t-test needs >= 2 values per sample, got {a.size} and {b.size}")
        t = float(stats.ttest_ind(a, b).statistic)
        neff, nu = a.size * b.size / (a.size + b.size), float(a.size + b.size - 2)
    return ttest_tstat(t, neff, nu, r)


def ttest_tstat(t: float, neff: float, nu: float, r: float = R_TTEST) -> Marginal:
    """The JZS BF10 of a t statistic with effective n ``neff`` and ``nu`` degrees of freedom."""
    def logf(tau: float) -> float:
        g = math.exp(tau)
        core = -0.5 * math.log1p(neff * g) - (nu + 1) / 2 * (math.log1p(t * t / ((1 + neff * g) * nu)) - math.log1p(t * t / nu))
        return core + float(_log_ig(np.array(g), np.array(r))) + tau

    res = optimize.minimize_scalar(lambda s: -logf(s), bounds=(-30, 30), method="bounded")
    top = -float(res.fun)
    val, err = _quad_around(lambda s: math.exp(logf(s) - top), float(res.x))
    return Marginal(top + math.log(val), err / val, "quadrature")
