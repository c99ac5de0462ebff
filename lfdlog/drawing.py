"""The viewer's geometry and colours: what ``lfdlog.viewer`` draws, as numpy arrays (no
rerun here, so it is tested and reused without a viewer): the heat colour scale, outlines
and rings in the plane z = 0 lifted to a layer's height, the "next: N" label's place, and
the GMM components as 2-sigma ellipses in one test situation's global frame."""

from __future__ import annotations

import numpy as np

from learner.entropy import FORMULA_MAX
from learner.gaussians import product_of_gaussians
from learner.scoring import situation_frames
from learner.task import Ball, Box, TaskSpec

from .errors import CorruptEventError
from .events import ModelFitted, PrimitiveFitted
from .mapping import promp, tpgmm

BLUE, RED = (40, 110, 230), (220, 50, 40)
WALL = (150, 150, 162)  # mid grey: shows on Rerun's dark and light backgrounds
OUTLINE = (150, 150, 162)
SOURCE_COLOURS = {"planner": (60, 170, 90), "expert": (240, 160, 30), "human": (170, 80, 200), "simulated": (0, 190, 200)}
# Heights (m) of the layers above the plane z = 0, so later layers draw over earlier ones.
Z = {"plane": 0.0, "heat": 0.0005, "outcome": 0.001, "reproductions": 0.0015, "demos": 0.002, "model": 0.0025, "suggestion": 0.003}
WALL_HEIGHT = 0.02  # m: walls drawn as low blocks
N_STD = 2.0  # ellipses at 2 standard deviations


def heat_colours(values: np.ndarray) -> np.ndarray:
    """A perceptual dark-blue -> yellow scale (viridis-like) for values in [0, 1]."""
    stops = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)
    v = np.clip(np.nan_to_num(np.asarray(values, float)), 0.0, 1.0) * (len(stops) - 1)
    i = np.minimum(v.astype(int), len(stops) - 2)
    f = (v - i)[:, None]
    return ((1 - f) * stops[i] + f * stops[i + 1]).astype(np.uint8)


def entropy_top(formula: str) -> float:
    """The heatmap's absolute top (nats) for ``formula``; 1 for a formula not known here."""
    return FORMULA_MAX.get(formula, 1.0)


# ---------------------------------------------------------------------- geometry


def lift(xy: np.ndarray, z: float) -> np.ndarray:
    """Points (N, 2) on the plane -> (N, 3) at height ``z`` (m)."""
    xy = np.asarray(xy, float)[..., :2]
    return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)


def rect(lower, upper) -> np.ndarray:
    (x0, y0), (x1, y1) = lower[:2], upper[:2]
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])


def label_place(point: np.ndarray, grid, ring_r: float) -> np.ndarray:
    """Where the suggestion's label goes: two grid spacings above the grid's zone at the
    point's x (clear of the demos' labels, which sit on the grid points where the demos
    start, and of the top row's label boxes), or above the ring when there is no grid."""
    if grid is None:
        return point + (0.0, 2.5 * ring_r)
    return np.array([point[0], grid.upper[1] + 2.0 * max(grid.spacing)])


def circle(centre, radius: float, n: int = 41) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n)
    return np.column_stack([np.cos(a), np.sin(a)]) * radius + np.asarray(centre[:2])


def outline(ob) -> np.ndarray:
    if isinstance(ob, Box):
        hx, hy = 0.5 * np.asarray(ob.size[:2])
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
        c, s = np.cos(ob.yaw), np.sin(ob.yaw)
        return corners @ np.array([[c, s], [-s, c]]) + np.asarray(ob.center[:2])
    if isinstance(ob, Ball):
        return circle(ob.center, ob.radius)
    raise ValueError(f"cannot draw obstacle kind {ob.kind!r}")  # pragma: no cover


def ellipse_axes(cov: np.ndarray, n_std: float = N_STD) -> tuple[np.ndarray, float]:
    """Half-axes (major, minor) in metres and the major axis' angle (rad, from x) of the
    ``n_std`` ellipse of a 2-D covariance (2, 2) in m^2."""
    cov = np.asarray(cov, float)
    if cov.shape != (2, 2):
        raise ValueError(f"a 2-D covariance must have shape (2, 2), got {cov.shape}")
    w, v = np.linalg.eigh(cov)  # ascending: w[1] is the major variance, v[:, 1] its direction
    half = n_std * np.sqrt(np.maximum(w[::-1], 0.0))
    return half, float(np.arctan2(v[1, 1], v[0, 1]))


def ellipse_outline(centre: np.ndarray, cov: np.ndarray, n_std: float = N_STD, n: int = 49) -> np.ndarray:
    """The ``n_std`` ellipse of a 2-D Gaussian as a closed curve (n, 2), metres."""
    (major, minor), angle = ellipse_axes(cov, n_std)
    t = np.linspace(0, 2 * np.pi, n)
    local = np.column_stack([major * np.cos(t), minor * np.sin(t)])  # local x along the major axis
    c, s = np.cos(angle), np.sin(angle)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(centre, float)[:2]


def component_gaussians(event: ModelFitted | PrimitiveFitted, task: TaskSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """``_component_gaussians``, with a stored fit that is not one of this task (a forged
    file) said as ``CorruptEventError`` naming the event."""
    try:
        return _component_gaussians(event, task)
    except (ValueError, IndexError) as exc:
        if isinstance(exc, CorruptEventError):
            raise
        raise CorruptEventError(f"the fit at seq {event.seq} does not fit the session's task: {exc}") from None


def _component_gaussians(event: ModelFitted | PrimitiveFitted, task: TaskSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each component's spatial Gaussian (mean (D,), covariance (D, D)) in the global
    frame of the middle test situation: the product of its frames' Gaussians. For a
    ProMP, the distribution of its path in that situation at each basis centre (the
    mean and the step covariance there)."""
    A, b = situation_frames(task)
    pts = task.grid_points()
    mid = int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))
    if isinstance(event, PrimitiveFitted):
        primitive = promp(event)
        paths, covs = primitive.reproduce_batch(np.linspace(0.0, 1.0, primitive.n_basis), b[mid:mid + 1, 0], b[mid:mid + 1, 1])
        return [(paths[0, i], covs[0, i]) for i in range(primitive.n_basis)]
    model = tpgmm(event)
    out = []
    for k in range(model.n_components):
        mus = [A[mid, j] @ model.means_[k, j, 1:] + b[mid, j] for j in range(A.shape[1])]
        covs = [A[mid, j] @ model.covariances_[k, j, 1:, 1:] @ A[mid, j].T for j in range(A.shape[1])]
        out.append(product_of_gaussians(np.array(mus), np.array(covs)))
    return out
