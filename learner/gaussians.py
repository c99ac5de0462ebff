"""Multivariate Gaussian helpers: log densities, log-sum-exp and products of Gaussians.

All functions broadcast over leading batch axes. Shapes: ``d`` is the dimension of one
Gaussian, ``...`` any batch shape.
"""

from __future__ import annotations

import numpy as np

LOG_2PI = float(np.log(2.0 * np.pi))


def log_pdf(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Log density of N(mean, cov) at points ``x``.

    Parameters
    ----------
    x : (..., n, d) points.
    mean : (..., d) means.
    cov : (..., d, d) symmetric positive definite covariances.

    Returns
    -------
    (..., n) log densities.
    """
    chol = np.linalg.cholesky(cov)
    diff = np.asarray(x) - np.asarray(mean)[..., None, :]
    # Solve L z = diff^T for all points at once: z has shape (..., d, n).
    z = np.linalg.solve(chol, np.swapaxes(diff, -1, -2))
    maha = np.sum(z * z, axis=-2)
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    d = diff.shape[-1]
    return -0.5 * (maha + logdet[..., None] + d * LOG_2PI)


def logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """``log(sum(exp(a), axis))`` without overflow or 0/0; all -inf gives -inf."""
    amax = np.max(a, axis=axis, keepdims=True)
    amax = np.where(np.isfinite(amax), amax, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - amax), axis=axis, keepdims=True)) + amax
    return np.squeeze(out, axis=axis)


def inv_small(m: np.ndarray) -> np.ndarray:
    """Inverse of a stack of square matrices (..., d, d).

    For d <= 3 this uses the closed-form adjugate, about 15x faster than
    ``np.linalg.inv`` on thousands of tiny matrices (LAPACK's per-matrix overhead
    dominates there); larger d falls back to ``np.linalg.inv``. A singular matrix gives
    inf/NaN entries rather than an exception, so callers check their inputs.
    """
    m = np.asarray(m, dtype=float)
    d = m.shape[-1]
    if m.ndim < 2 or m.shape[-2] != d:
        raise ValueError(f"inv_small needs square matrices (..., d, d), got shape {m.shape}")
    if d == 1:
        return 1.0 / m
    if d == 2:
        a, b, c, e = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
        out = np.empty_like(m)
        out[..., 0, 0] = e
        out[..., 0, 1] = -b
        out[..., 1, 0] = -c
        out[..., 1, 1] = a
        out /= (a * e - b * c)[..., None, None]
        return out
    if d == 3:
        cof = _cofactors3(m)
        det = np.einsum("...j,...j->...", m[..., 0, :], cof[..., 0, :])
        return np.swapaxes(cof, -1, -2) / det[..., None, None]
    return np.linalg.inv(m)


# Cofactor C_ij of a 3 x 3 matrix is m[i1, j1] m[i2, j2] - m[i1, j2] m[i2, j1] with
# i1, i2 = (i + 1) % 3, (i + 2) % 3 (the cyclic order absorbs the sign).
_I1 = np.array([[1, 1, 1], [2, 2, 2], [0, 0, 0]])
_I2 = np.array([[2, 2, 2], [0, 0, 0], [1, 1, 1]])
_J1 = np.array([[1, 2, 0], [1, 2, 0], [1, 2, 0]])
_J2 = np.array([[2, 0, 1], [2, 0, 1], [2, 0, 1]])


def _cofactors3(m: np.ndarray) -> np.ndarray:
    return m[..., _I1, _J1] * m[..., _I2, _J2] - m[..., _I1, _J2] * m[..., _I2, _J1]


def inv_logdet_spd(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and log-determinant of a stack of symmetric positive definite matrices.

    Uses the closed form for d <= 3 when the stack holds many matrices (where LAPACK's
    per-matrix overhead dominates), ``np.linalg`` otherwise.
    """
    m = np.asarray(m, dtype=float)
    d = m.shape[-1]
    if d <= 3 and m.size // (d * d) >= 24:
        if d == 3:
            cof = _cofactors3(m)
            det = np.einsum("...j,...j->...", m[..., 0, :], cof[..., 0, :])
            return np.swapaxes(cof, -1, -2) / det[..., None, None], np.log(det)
        inv = inv_small(m)
        det = m[..., 0, 0] if d == 1 else m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
        return inv, np.log(det)
    return np.linalg.inv(m), np.linalg.slogdet(m)[1]


def product_from_precisions(
    means: np.ndarray, precisions: np.ndarray, axis: int = -3
) -> tuple[np.ndarray, np.ndarray]:
    """Product of Gaussians given as means and precision (inverse covariance) matrices.

    The product of N(m_j, S_j), j = 1..P, is proportional to N(m, S) with
    ``S = (sum_j S_j^-1)^-1`` and ``m = S sum_j S_j^-1 m_j``.

    Parameters
    ----------
    means : (..., P, ..., d) with the factor axis at ``axis + 1`` counted from the end
        of ``precisions`` (i.e. the same leading layout without the last axis).
    precisions : (..., P, ..., d, d); ``axis`` is the factor axis (negative, counted
        from the end of this array).

    Returns
    -------
    mean (..., d), covariance (..., d, d) with the factor axis removed.
    """
    if axis >= 0:
        raise ValueError("axis must be negative (counted from the end of precisions)")
    lam = np.sum(precisions, axis=axis)
    eta = np.sum(np.einsum("...ij,...j->...i", precisions, means), axis=axis + 1)
    cov = inv_small(lam)
    mean = np.einsum("...ij,...j->...i", cov, eta)
    return mean, cov


def product_of_gaussians(means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Product of the P Gaussians N(means[..., j, :], covs[..., j, :, :]).

    Parameters
    ----------
    means : (..., P, d)
    covs : (..., P, d, d)

    Returns
    -------
    mean (..., d), covariance (..., d, d) of the (renormalised) product.
    """
    return product_from_precisions(np.asarray(means), inv_small(covs), axis=-3)
