"""Situation weights of TP-GMM components: how well a component's frames agree in a
query situation.

A TP-GMM scores a sample ``xi = [t, x]`` of a situation (frames ``A_j, b_j``) for
component k by ``pi_k prod_j N(A_j^-1 (xi - b_j) | mu_k^(j), Sigma_k^(j))`` (the E-step's
responsibilities). Seen in the global frame, factor j is ``|A_j| N(xi | m_kj, S_kj)``
with ``m_kj = A_j mu_k^(j) + b_j`` and ``S_kj = A_j Sigma_k^(j) A_j^T`` (time column
untransformed). Read as a density over ``xi`` for the situation, the model is

    p(xi | s) = sum_k pi_k Z_k(s) N(xi | mhat_k, Shat_k) / sum_l pi_l Z_l(s),
    Z_k(s)    = integral of prod_j N(xi | m_kj, S_kj) d xi,

where ``N(mhat_k, Shat_k)`` is the product Gaussian of the reproduction and ``Z_k(s)`` its
normalising constant. For two frames ``Z_k(s) = N(m_k1 - m_k2 | 0, S_k1 + S_k2)``: the
likelihood that component k's two views of the world agree in situation s. With a start
and a goal frame that is how far the query's start is from the starts the component was
fitted on, measured by the component's own covariances (no bandwidth to choose).

Calinon's tutorial (and pbdlib) renormalise the product and keep the priors ``pi_k``:
GMR then mixes at time t every component active at t, from whichever situation its data
came. Two readings that let the situation weigh the components
(``TPGMM.reproduce_batch(..., reproduction=...)``):

* ``"density"``: priors ``pi_k Z_k(s)`` (``log_agreement``), the model's density read
  literally. A component fitted on one demo is as narrow as that demo's path (a few mm
  across it), so ``Z_k`` falls by e^100 to e^250 one grid spacing (3.2 cm) from its
  start (a 4-demo maze fit): the nearest demo's components win at every time step,
  also at times they do not cover.
* ``"situation"``: priors ``pi_k w_k(s)`` with ``w_k`` a Gaussian kernel of bandwidth h
  on the same disagreement of the frames' views of component k's mean (``log_kernel``):
  with translation frames at the start and goal, ``|s - s_k|^2 / (2 h^2)`` where
  ``s_k`` is the responsibility-weighted mean start of component k's data (the frames'
  means differ by exactly that). One scale for all components, so the time term still
  decides between components of one demo; h -> inf gives the paper's GMR.
"""

from __future__ import annotations

import math

import numpy as np

from .gaussians import LOG_2PI


def log_agreement(mu: np.ndarray, prec: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``log Z``: the log of the integral of a product of P Gaussians.

    Parameters
    ----------
    mu : (..., P, d) the factors' means (global frame).
    prec : (..., P, d, d) the factors' precisions.
    mean, cov : (..., d), (..., d, d) their product (``product_from_precisions``).

    Returns
    -------
    (...) ``log Z = -1/2 sum_j (mu_j - mean)^T prec_j (mu_j - mean)
    + 1/2 sum_j log|prec_j| + 1/2 log|cov| - (P - 1) d/2 log 2 pi``
    (written around the product's mean, which keeps the quadratic forms free of
    cancellation). One factor gives 0.
    """
    P, d = mu.shape[-2], mu.shape[-1]
    diff = mu - mean[..., None, :]
    maha = np.einsum("...pi,...pij,...pj->...", diff, prec, diff)
    _, logdet_p = np.linalg.slogdet(prec)
    _, logdet_c = np.linalg.slogdet(cov)
    return -0.5 * maha + 0.5 * logdet_p.sum(axis=-1) + 0.5 * logdet_c - 0.5 * (P - 1) * d * LOG_2PI


def log_kernel(mu: np.ndarray, bandwidth: float) -> np.ndarray:
    """``log w = -sum_j |mu_j - mean_j mu_j|^2 / h^2``: a Gaussian kernel of bandwidth h
    on how far a component's P views (its spatial means seen from each frame) disagree.

    mu : (..., P, D) spatial means in the global frame; bandwidth : h > 0, inf gives 0.
    Returns (...). For two frames this is ``-|mu_1 - mu_2|^2 / (2 h^2)``.
    """
    if math.isinf(bandwidth):
        return np.zeros(mu.shape[:-2])
    spread = (mu - mu.mean(axis=-2, keepdims=True)) / bandwidth
    return -np.einsum("...pi,...pi->...", spread, spread)


def situation_priors(priors: np.ndarray, log_w: np.ndarray) -> np.ndarray:
    """Priors of each situation: ``pi_k w_k`` normalised over k, in the log domain (a
    situation far from every component still gets weights that sum to 1).

    priors : (K,); log_w : (R, K) the log situation weights. Returns (R, K).
    """
    with np.errstate(divide="ignore"):
        log_w = np.log(priors)[None] + log_w
    log_w = log_w - np.max(log_w, axis=-1, keepdims=True)
    # A weight below e^-700 is 0 here (exp would make slow subnormals).
    w = np.where(log_w > -700.0, np.exp(np.maximum(log_w, -700.0)), 0.0)
    return w / w.sum(axis=-1, keepdims=True)
