"""Merging TP-GMM components: a moment-matched merge of the closest pairs.

A TP-GMM component is a product over the P frames of Gaussians; two components i, j
(weights w_i, w_j) merge into the product of the moment-matched Gaussians of each frame:

    w = w_i + w_j,  mu = (w_i mu_i + w_j mu_j) / w,
    S = (w_i S_i + w_j S_j) / w + (w_i w_j / w^2) (mu_i - mu_j)(mu_i - mu_j)^T,

which is the Gaussian product closest to the pair's mixture (it minimises KL(pair ||
product) over products of per-frame Gaussians). Which pair: the smallest of Runnalls'
bound on the KL divergence the merge adds to the mixture (A. R. Runnalls, "Kullback-
Leibler approach to Gaussian mixture reduction", IEEE TAES 43(3), 2007),

    B(i, j) = 0.5 sum_f [w log det S^f - w_i log det S_i^f - w_j log det S_j^f],

which, for the moment-matched merge, equals w_i KL(f_i || g) + w_j KL(f_j || g) (the mean
and trace terms cancel frame by frame) and bounds KL(w_i f_i + w_j f_j || w g) from
above. ``reduce_components`` merges greedily, one pair at a time, until ``n_keep``
components are left.
"""

from __future__ import annotations

import numpy as np


def merged_pair(
    w: np.ndarray, mu: np.ndarray, cov: np.ndarray, i: np.ndarray, j: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The moment-matched merges of the pairs (i[m], j[m]).

    w (K,), mu (K, P, d), cov (K, P, d, d); i, j (M,) component indices.
    Returns weights (M,), means (M, P, d), covariances (M, P, d, d).
    """
    wi, wj = w[i], w[j]
    tot = wi + wj
    a, b = (wi / tot)[:, None, None], (wj / tot)[:, None, None]
    diff = mu[i] - mu[j]
    mean = a * mu[i] + b * mu[j]
    cov_m = a[..., None] * cov[i] + b[..., None] * cov[j] + (a * b)[..., None] * diff[..., :, None] * diff[..., None, :]
    return tot, mean, cov_m


def merge_costs(w: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runnalls' bound B for every pair i < j: (i (M,), j (M,), B (M,)), M = K (K - 1) / 2."""
    K = len(w)
    i, j = np.triu_indices(K, k=1)
    tot, _, cov_m = merged_pair(w, mu, cov, i, j)
    logdet = np.linalg.slogdet(cov)[1].sum(axis=-1)  # (K,), over the frames
    logdet_m = np.linalg.slogdet(cov_m)[1].sum(axis=-1)  # (M,)
    return i, j, 0.5 * (tot * logdet_m - w[i] * logdet[i] - w[j] * logdet[j])


def reduce_components(
    priors: np.ndarray, means: np.ndarray, covs: np.ndarray, n_keep: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge the pair of smallest ``merge_costs`` until ``n_keep`` components are left.

    priors (K,) (any positive scale: the result keeps their sum), means (K, P, d),
    covs (K, P, d, d). The merge of i < j takes i's place and j is removed, so the
    components keep their order; ties go to the first pair in (i, j) order.

    Returns priors (n_keep,), means (n_keep, P, d), covariances (n_keep, P, d, d)
    (copies; a mixture with at most ``n_keep`` components comes back unchanged).
    """
    w = np.array(priors, dtype=float)
    mu = np.array(means, dtype=float)
    cov = np.array(covs, dtype=float)
    K = len(w)
    if w.ndim != 1 or mu.shape[:1] != (K,) or mu.ndim != 3 or cov.shape != mu.shape + mu.shape[-1:]:
        raise ValueError(
            f"reduce_components needs priors (K,), means (K, P, d), covariances (K, P, d, d); "
            f"got {w.shape}, {mu.shape}, {cov.shape}"
        )
    if isinstance(n_keep, bool) or not isinstance(n_keep, (int, np.integer)) or n_keep < 1:
        raise ValueError(f"n_keep must be a whole number >= 1, got {n_keep!r}")
    if not (np.all(np.isfinite(w)) and np.all(w > 0) and np.all(np.isfinite(mu)) and np.all(np.isfinite(cov))):
        raise ValueError("reduce_components needs finite parameters and positive priors")
    while len(w) > n_keep:
        i, j, cost = merge_costs(w, mu, cov)
        m = int(np.argmin(cost))
        a, b = i[m : m + 1], j[m : m + 1]
        tot, mean, cov_m = merged_pair(w, mu, cov, a, b)
        w[a], mu[a], cov[a] = tot, mean, cov_m
        keep = np.arange(len(w)) != b[0]
        w, mu, cov = w[keep], mu[keep], cov[keep]
    return w, mu, cov
