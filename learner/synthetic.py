"""Synthetic reaching demonstrations from a known TP-GMM, for known-answer checks.

``reaching_model()`` is a ground-truth 2-D TP-GMM with a start frame and a target frame:
early components are tight in the start frame (leave the start along its x axis), late
ones tight in the target frame (arrive along the target's x axis). ``sample_demos``
reproduces it for given frames and adds smooth noise, so a refit can be compared with
the truth on held-out frames.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .tpgmm import TPGMM, Frame


def _component(t_mean: float, t_std: float, pos: Sequence[float], vel: Sequence[float], pos_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of [t, x, y] whose conditional mean moves with velocity ``vel``."""
    v = np.asarray(vel, dtype=float)
    mean = np.concatenate([[t_mean], pos])
    cov = np.empty((3, 3))
    var_t = t_std**2
    cov[0, 0] = var_t
    cov[0, 1:] = cov[1:, 0] = v * var_t
    cov[1:, 1:] = np.outer(v, v) * var_t + pos_std**2 * np.eye(2)
    return mean, cov


def reaching_model(reg: float = 1e-6) -> TPGMM:
    """The ground-truth 4-component reaching TP-GMM (frames: start, target), units metres.

    Over t in [0, 1] the path leaves the start along the start frame's +x axis and
    arrives at the target along the target frame's +x axis, 0.4 m apart in a typical
    situation.
    """
    tight, loose = 0.004, 0.3
    specs = [
        # (t mean, start-frame pos/vel/std, target-frame pos/vel/std)
        (0.125, ((0.03, 0.0), (0.4, 0.0), tight), ((-0.3, 0.0), (0.4, 0.0), loose)),
        (0.375, ((0.12, 0.03), (0.3, 0.2), tight), ((-0.2, 0.05), (0.4, 0.0), loose)),
        (0.625, ((0.2, 0.08), (0.4, 0.0), loose), ((-0.12, -0.03), (0.3, 0.2), tight)),
        (0.875, ((0.3, 0.0), (0.4, 0.0), loose), ((-0.03, 0.0), (0.4, 0.0), tight)),
    ]
    K = len(specs)
    means = np.empty((K, 2, 3))
    covs = np.empty((K, 2, 3, 3))
    for k, (tm, *frames) in enumerate(specs):
        for j, (pos, vel, std) in enumerate(frames):
            means[k, j], covs[k, j] = _component(tm, 0.5 / K, pos, vel, std)
    return TPGMM.from_parameters(np.full(K, 1.0 / K), means, covs, reg=reg)


def random_situations(n: int, rng: np.random.Generator) -> list[list[Frame]]:
    """``n`` random (start, target) frame pairs: start near the origin heading +x, target
    about 0.4 m away, rotated up to +-45 degrees."""
    out = []
    for _ in range(n):
        start = rng.uniform(-0.05, 0.05, size=2)
        target = start + np.array([0.4, 0.0]) + rng.uniform(-0.1, 0.1, size=2)
        ang = rng.uniform(-np.pi / 4, np.pi / 4)
        rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        out.append([Frame(np.eye(2), start), Frame(rot, target)])
    return out


def sample_demos(
    model: TPGMM,
    situations: Sequence[Sequence[Frame]],
    t: np.ndarray,
    noise: float,
    rng: np.random.Generator,
) -> list[np.ndarray]:
    """One demo (T, 1 + D) per situation: the model's reproduction plus smooth noise.

    The noise is white Gaussian noise of standard deviation ``noise`` (metres) smoothed
    by a moving average over T/10 samples, so demos wobble like a hand, not jitter.
    """
    mean, _ = model.reproduce_batch(t, situations)
    width = max(1, len(t) // 10)
    kernel = np.ones(width) / np.sqrt(width)
    demos = []
    for path in mean:
        wobble = np.stack(
            [np.convolve(rng.normal(0.0, noise, len(t) + width - 1), kernel, mode="valid") for _ in range(path.shape[1])],
            axis=1,
        )
        demos.append(np.column_stack([t, path + wobble]))
    return demos
