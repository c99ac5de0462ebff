"""GMR against the brute-force conditional of one Gaussian and against sampling."""

from __future__ import annotations

import numpy as np

from learner.gmr import gmr

from .test_gaussians import random_spd


def brute_conditional(mean: np.ndarray, cov: np.ndarray, i: list[int], o: list[int], x: np.ndarray):
    # Conditional of a joint Gaussian by inverting the full precision matrix.
    lam = np.linalg.inv(cov)
    lam_oo = lam[np.ix_(o, o)]
    lam_oi = lam[np.ix_(o, i)]
    s = np.linalg.inv(lam_oo)
    m = mean[o] - (s @ lam_oi @ (x - mean[i]).T).T
    return m, s


def test_single_component_is_the_exact_conditional() -> None:
    rng = np.random.default_rng(0)
    d = 5
    mean = rng.normal(size=d)
    cov = random_spd(rng, d)
    i, o = [0, 3], [1, 2, 4]
    x = rng.normal(size=(12, 2))
    m, s = gmr(np.ones(1), mean[None], cov[None], x, in_idx=i, out_idx=o)
    m_ref, s_ref = brute_conditional(mean, cov, i, o, x)
    np.testing.assert_allclose(m, m_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(s, np.broadcast_to(s_ref, s.shape), rtol=1e-10, atol=1e-12)


def test_mixture_moments_match_sampling() -> None:
    # Sample the mixture's conditional at a fixed input by importance weighting and compare moments.
    rng = np.random.default_rng(1)
    K, d = 3, 3
    priors = np.array([0.2, 0.5, 0.3])
    means = rng.normal(size=(K, d))
    covs = random_spd(rng, d, (K,))
    x = np.array([[0.3]])
    m, s = gmr(priors, means, covs, x)
    # Exact conditional components, then sample the resulting mixture.
    weights, cmeans, ccovs = [], [], []
    for k in range(K):
        mk, sk = brute_conditional(means[k], covs[k], [0], [1, 2], x)
        w = priors[k] * np.exp(-0.5 * (x[0, 0] - means[k, 0]) ** 2 / covs[k, 0, 0]) / np.sqrt(covs[k, 0, 0])
        weights.append(w)
        cmeans.append(mk[0])
        ccovs.append(sk)
    weights = np.array(weights) / np.sum(weights)
    n = 400_000
    comp = rng.choice(K, size=n, p=weights)
    samples = np.empty((n, 2))
    for k in range(K):
        idx = comp == k
        samples[idx] = rng.multivariate_normal(cmeans[k], ccovs[k], size=idx.sum())
    np.testing.assert_allclose(m[0], samples.mean(axis=0), atol=0.01)
    np.testing.assert_allclose(s[0], np.cov(samples, rowvar=False), atol=0.02)


def test_far_input_gives_finite_weights() -> None:
    # Far from every component the linear-domain weights underflow to 0/0; ours must not.
    means = np.array([[0.0, 0.0], [1.0, 5.0]])
    covs = np.array([np.eye(2) * 1e-4, np.eye(2) * 1e-4])
    m, s = gmr(np.array([0.5, 0.5]), means, covs, np.array([50.0]))
    assert np.all(np.isfinite(m)) and np.all(np.isfinite(s))
    np.testing.assert_allclose(m[0], [5.0 + 0.0])  # the nearer component (mean t = 1) wins


def test_batched_equals_loop_and_reg() -> None:
    rng = np.random.default_rng(2)
    B, K, d = 4, 3, 3
    priors = rng.dirichlet(np.ones(K), size=B)
    means = rng.normal(size=(B, K, d))
    covs = random_spd(rng, d, (B, K))
    t = np.linspace(-1, 1, 7)
    m, s = gmr(priors, means, covs, t, reg=1e-3)
    for b in range(B):
        mb, sb = gmr(priors[b], means[b], covs[b], t)
        np.testing.assert_allclose(m[b], mb)
        np.testing.assert_allclose(s[b], sb + 1e-3 * np.eye(2))
