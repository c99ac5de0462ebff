"""Gaussian helpers against closed forms and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from learner.gaussians import inv_small, log_pdf, logsumexp, product_of_gaussians


def random_spd(rng: np.random.Generator, d: int, batch: tuple[int, ...] = ()) -> np.ndarray:
    a = rng.normal(size=batch + (d, d))
    return a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(d)


@pytest.mark.parametrize("d", [1, 2, 3, 4, 6])
def test_inv_small_matches_numpy(d: int) -> None:
    rng = np.random.default_rng(d)
    m = rng.normal(size=(7, 5, d, d)) + 2 * np.eye(d)
    np.testing.assert_allclose(inv_small(m), np.linalg.inv(m), rtol=1e-9, atol=1e-12)


def test_inv_small_refuses_non_square() -> None:
    with pytest.raises(ValueError, match="square"):
        inv_small(np.ones((3, 2)))


def test_log_pdf_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    for d in (1, 2, 3):
        mean = rng.normal(size=d)
        cov = random_spd(rng, d)
        x = rng.normal(size=(20, d))
        np.testing.assert_allclose(log_pdf(x, mean, cov), multivariate_normal(mean, cov).logpdf(x).reshape(20))


def test_logsumexp_is_stable() -> None:
    a = np.array([[-1000.0, -1001.0], [1000.0, 1000.0], [-np.inf, -np.inf]])
    out = logsumexp(a, axis=1)
    np.testing.assert_allclose(out[:2], [-1000 + np.log1p(np.exp(-1.0)), 1000 + np.log(2.0)])
    assert out[2] == -np.inf


def test_product_1d_closed_form() -> None:
    m, s = product_of_gaussians(np.array([[1.0], [4.0]]), np.array([[[2.0]], [[1.0]]]))
    # N(1, 2) N(4, 1): variance 2*1/(2+1), mean (1*1 + 4*2)/(2+1).
    np.testing.assert_allclose(s, [[2.0 / 3.0]])
    np.testing.assert_allclose(m, [3.0])


def test_product_density_is_proportional() -> None:
    # log N1(x) + log N2(x) + log N3(x) - log N(x | product) is the same for every x.
    rng = np.random.default_rng(1)
    d, P = 3, 3
    means = rng.normal(size=(P, d))
    covs = random_spd(rng, d, (P,))
    m, s = product_of_gaussians(means, covs)
    x = rng.normal(size=(50, d))
    total = sum(multivariate_normal(means[j], covs[j]).logpdf(x) for j in range(P))
    gap = total - multivariate_normal(m, s).logpdf(x)
    assert np.ptp(gap) < 1e-9


def test_product_batched_equals_loop() -> None:
    rng = np.random.default_rng(2)
    means = rng.normal(size=(4, 6, 2, 2))
    covs = random_spd(rng, 2, (4, 6, 2))
    m, s = product_of_gaussians(means, covs)
    for i in range(4):
        for j in range(6):
            mi, si = product_of_gaussians(means[i, j], covs[i, j])
            np.testing.assert_allclose(m[i, j], mi)
            np.testing.assert_allclose(s[i, j], si)


@pytest.mark.parametrize("d", [1, 2, 3, 4])
@pytest.mark.parametrize("count", [2, 64])
def test_inv_logdet_spd_matches_numpy(d: int, count: int) -> None:
    from learner.gaussians import inv_logdet_spd

    rng = np.random.default_rng(d * count)
    m = random_spd(rng, d, (count,))
    inv, logdet = inv_logdet_spd(m)
    np.testing.assert_allclose(inv, np.linalg.inv(m), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(m)[1], rtol=1e-10, atol=1e-12)
