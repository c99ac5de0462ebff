"""Gaussian mixture regression (GMR): the conditional of a Gaussian mixture.

Given a mixture over ``[x_in, x_out]`` with priors ``pi_k``, means ``mu_k`` and covariances
``Sigma_k``, GMR returns for each input ``x`` the moment-matched Gaussian of
``p(x_out | x_in = x)``:

    h_k(x)     = pi_k N(x | mu_k^I, Sigma_k^II) / sum_l pi_l N(x | mu_l^I, Sigma_l^II)
    m_k(x)     = mu_k^O + Sigma_k^OI (Sigma_k^II)^-1 (x - mu_k^I)
    S_k        = Sigma_k^OO - Sigma_k^OI (Sigma_k^II)^-1 Sigma_k^IO
    mean(x)    = sum_k h_k m_k
    cov(x)     = sum_k h_k (S_k + m_k m_k^T) - mean mean^T + reg I

The covariance keeps the between-component spread term, as pbdlib's ``GMR.m`` does.
The weights h_k are normalised in the log domain, so inputs far from every component
give well-defined weights instead of 0/0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .gaussians import LOG_2PI, inv_small, logsumexp


def gmr(
    priors: np.ndarray,
    means: np.ndarray,
    covariances: np.ndarray,
    x_in: np.ndarray,
    in_idx: Sequence[int] = (0,),
    out_idx: Sequence[int] | None = None,
    reg: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Condition a Gaussian mixture on inputs, batched over leading axes.

    Parameters
    ----------
    priors : (..., K) mixture weights.
    means : (..., K, d) component means.
    covariances : (..., K, d, d) component covariances.
    x_in : (T, n_in) or (T,) input points (a 1-D array is read as T scalar inputs).
    in_idx : indices of the input dimensions (default: dimension 0, time).
    out_idx : indices of the output dimensions (default: all others, in order).
    reg : added to the diagonal of every output covariance.

    Returns
    -------
    mean : (..., T, n_out)
    cov : (..., T, n_out, n_out)
    """
    means = np.asarray(means, dtype=float)
    covariances = np.asarray(covariances, dtype=float)
    priors = np.asarray(priors, dtype=float)
    d = means.shape[-1]
    i_idx = np.asarray(list(in_idx), dtype=int)
    if out_idx is None:
        out_idx = [j for j in range(d) if j not in set(i_idx.tolist())]
    o_idx = np.asarray(list(out_idx), dtype=int)
    x = np.asarray(x_in, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[-1] != i_idx.size:
        raise ValueError(f"x_in must have {i_idx.size} input columns, got shape {x.shape}")

    mu_i = means[..., i_idx]  # (..., K, i)
    mu_o = means[..., o_idx]  # (..., K, o)
    s_ii = covariances[..., i_idx[:, None], i_idx]  # (..., K, i, i)
    s_oi = covariances[..., o_idx[:, None], i_idx]  # (..., K, o, i)
    s_oo = covariances[..., o_idx[:, None], o_idx]  # (..., K, o, o)

    prec_ii = inv_small(s_ii)
    _, logdet_ii = np.linalg.slogdet(s_ii)
    diff = x - mu_i[..., None, :]  # (..., K, T, i)
    maha = np.einsum("...ti,...ij,...tj->...t", diff, prec_ii, diff)
    with np.errstate(divide="ignore"):  # a prior of 0 is a weight of 0 (log -inf)
        log_prior = np.log(priors)
    log_h = (
        log_prior[..., None]
        - 0.5 * (maha + logdet_ii[..., None] + i_idx.size * LOG_2PI)
    )  # (..., K, T)
    log_h = log_h - logsumexp(log_h, axis=-2)[..., None, :]
    # Floor at -700 so exp() never makes slow subnormals; a weight of 1e-304 is 0 here.
    h = np.exp(np.maximum(log_h, -700.0))

    gain = s_oi @ prec_ii  # (..., K, o, i)
    m_k = mu_o[..., None, :] + diff @ np.swapaxes(gain, -1, -2)  # (..., K, T, o)
    s_k = s_oo - gain @ np.swapaxes(s_oi, -1, -2)  # (..., K, o, o)

    n_out = o_idx.size
    h_t = np.swapaxes(h, -1, -2)  # (..., T, K)
    hm = h[..., None] * m_k  # (..., K, T, o)
    mean = hm.sum(axis=-3)  # (..., T, o)
    # sum_k h_k m_k m_k^T as (T, o, K) @ (T, K, o); sum_k h_k S_k as (T, K) @ (K, o*o).
    second = np.moveaxis(hm, -3, -1) @ np.moveaxis(m_k, -3, -2)
    second += (h_t @ s_k.reshape(s_k.shape[:-2] + (n_out * n_out,))).reshape(second.shape)
    cov = second - mean[..., :, None] * mean[..., None, :]
    if reg:
        cov += reg * np.eye(n_out)
    return mean, cov
