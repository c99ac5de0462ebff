"""Demonstration sources: RRT-Connect planner demos and human-like expert demos.

A demonstration is an array (N, 1 + D) of samples ``[t, x...]``, t in seconds from the
start of the demo, recorded at ``rate`` Hz like a joystick-driven robot. For learning,
``to_time_base`` resamples every demo onto the common phase base ``[0, 1]`` of the task.

* Planner demos (paper IV-C: "we employed the motion planner RRT-Connect"): OMPL's
  RRT-Connect path, simplified and B-spline smoothed (``planner.plan_path``), timed with
  a minimum-jerk profile along its arc length at a nominal speed.
* Expert demos ("expert demonstrations, performed by one of the paper's authors"): a
  simulated joystick teacher that steers a point with first-order lag toward the
  corners of a simplified route (a planner path with a wider clearance, not smoothed),
  with a per-demo speed, slowly varying speed, hand jitter, and the corner overshoot
  the lag produces; slightly lower quality than planner demos, as in the paper. A try
  that touches an obstacle or leaves the workspace is redone with new noise, as a
  teacher redoes a botched demo.

``DemoLibrary`` holds one demo per test-grid point for a source, made once (seeded), as
in the paper ("generated from all points ... and saved"; the saving is
``lfdlog.demo_cache``'s: this module does no file I/O).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from .collision import FastChecker
from .planner import PlannerSettings, plan_paths_seeded
from .task import TaskSpec

Source = Literal["planner", "expert"]
SOURCES: tuple[str, ...] = ("planner", "expert")
LIBRARY_VERSION = 1


def to_time_base(demo: np.ndarray, n_samples: int) -> np.ndarray:
    """Resample a demo (N, 1 + D) onto the phase base: (n_samples, 1 + D), t in [0, 1].

    Raises ``ValueError`` for fewer than 2 samples, non-increasing time or NaN/inf.
    """
    d = np.asarray(demo, dtype=float)
    if d.ndim != 2 or d.shape[0] < 2 or d.shape[1] < 2:
        raise ValueError(f"a demo needs shape (N >= 2, 1 + D), got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("demo contains NaN or inf")
    t = d[:, 0]
    if np.any(np.diff(t) <= 0):
        raise ValueError("demo time stamps must be strictly increasing")
    phase = (t - t[0]) / (t[-1] - t[0])
    base = np.linspace(0.0, 1.0, n_samples)
    cols = [np.interp(base, phase, d[:, j]) for j in range(1, d.shape[1])]
    return np.column_stack([base] + cols)


def time_path(path: np.ndarray, speed: float, rate: float) -> np.ndarray:
    """Time a polyline (M, D) with a minimum-jerk profile along its arc length.

    Returns samples (N, 1 + D) at ``rate`` Hz; the duration is length / ``speed``.
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(arc[-1])
    duration = max(length / speed, 2.0 / rate)
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    t[-1] = duration
    tau = t / duration
    s = length * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    pts = np.column_stack([np.interp(s, arc, path[:, j]) for j in range(path.shape[1])])
    return np.column_stack([t, pts])


@dataclass(frozen=True)
class ExpertStyle:
    """How the simulated expert teacher moves (SI units)."""

    speed: tuple[float, float] = (0.06, 0.09)  # per-demo nominal speed range (m/s)
    speed_wobble: float = 0.2  # relative slow speed variation
    lag: float = 0.25  # first-order velocity lag (s): corner overshoot
    jitter: float = 0.01  # hand jitter on the velocity (m/s)
    switch_radius: float = 0.02  # moves on to the next corner within this distance (m)
    stop_radius: float = 0.004  # stops this close to the goal (m)
    rate: float = 100.0  # sample rate (Hz)
    max_tries: int = 30


def expert_demo(
    task: TaskSpec,
    route: np.ndarray,
    rng: np.random.Generator,
    style: ExpertStyle = ExpertStyle(),
) -> np.ndarray:
    """A human-like joystick demo (N, 1 + D) along ``route`` (M, D): start .. goal corners.

    Raises ``RuntimeError`` if no collision-free try was found in ``style.max_tries``.
    """
    checker = FastChecker(task)
    dt = 1.0 / style.rate
    route = np.asarray(route, dtype=float)
    length = float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1)))
    for _ in range(style.max_tries):
        v0 = rng.uniform(*style.speed)
        max_steps = int(6 * length / v0 / dt) + 100
        pos = route[0].copy()
        vel = np.zeros_like(pos)
        jitter = np.zeros_like(pos)
        wobble = 0.0
        target = 1
        samples = [np.concatenate([[0.0], pos])]
        for step in range(1, max_steps):
            to_go = route[target] - pos
            dist = float(np.linalg.norm(to_go))
            last = target == len(route) - 1
            if last and dist < style.stop_radius:
                break
            if not last and dist < style.switch_radius:
                target += 1
                continue
            wobble += (rng.normal(0.0, style.speed_wobble) - wobble) * dt / 1.5
            speed = v0 * (1.0 + wobble)
            if last:
                speed = min(speed, 1.5 * dist + 0.005)  # ease into the goal
            desired = to_go / max(dist, 1e-9) * speed
            jitter += (rng.normal(0.0, style.jitter, size=pos.shape) - jitter) * dt / 0.1
            vel += (desired - vel) * dt / style.lag
            pos = pos + (vel + jitter) * dt
            samples.append(np.concatenate([[step * dt], pos]))
        demo = np.array(samples)
        xs = demo[:, 1:]
        if not np.any(checker.collides(xs)) and np.all(task.workspace.contains(xs)):
            return demo
    raise RuntimeError(f"no collision-free expert demo along the route in {style.max_tries} tries")


@dataclass(frozen=True)
class LibrarySettings:
    """Everything that determines a demo library (and its cache key)."""

    source: Source
    seed: int = 0
    speed: float = 0.08  # planner demos' nominal speed (m/s)
    rate: float = 100.0
    planner: PlannerSettings = PlannerSettings()
    route: PlannerSettings = PlannerSettings(margin=0.03, smooth_steps=0)
    expert: ExpertStyle = ExpertStyle()


class DemoLibrary:
    """One demonstration per test-grid point, from one source.

    ``demos[i]`` is the raw demo (N_i, 1 + D) from grid point i (in a transfer task:
    to goal grid point i). Use ``DemoLibrary.build`` (cached) to make one.
    """

    def __init__(self, task: TaskSpec, settings: LibrarySettings, demos: list[np.ndarray]) -> None:
        if len(demos) != task.n_points:
            raise ValueError(f"a library needs one demo per grid point ({task.n_points}), got {len(demos)}")
        self.task = task
        self.settings = settings
        self.demos = demos

    @property
    def source(self) -> str:
        return self.settings.source

    def demo(self, index: int) -> np.ndarray:
        return self.demos[index]

    def learning_data(self, index: int) -> np.ndarray:
        """Demo ``index`` on the task's common time base (n_samples, 1 + D)."""
        return to_time_base(self.demos[index], self.task.n_samples)

    @classmethod
    def build(cls, task: TaskSpec, settings: LibrarySettings) -> DemoLibrary:
        """Make the library (seeded: the same task and settings give the same demos).
        A disk cache of libraries is the caller's (``lfdlog.demo_cache``)."""
        if settings.source not in SOURCES:
            raise ValueError(f"demo source must be one of {SOURCES}, got {settings.source!r}")
        return cls(task, settings, cls._make(task, settings))

    @staticmethod
    def _make(task: TaskSpec, settings: LibrarySettings) -> list[np.ndarray]:
        starts, goals = task.situations()
        requests = list(zip(starts, goals))
        if settings.source == "planner":
            paths = plan_paths_seeded(task, requests, settings.seed, settings.planner)
            return [time_path(p, settings.speed, settings.rate) for p in paths]
        routes = plan_paths_seeded(task, requests, settings.seed, settings.route)
        style = ExpertStyle(**{**asdict(settings.expert), "rate": settings.rate})
        out = []
        for i, route in enumerate(routes):
            rng = np.random.default_rng([settings.seed, i])
            out.append(expert_demo(task, route, rng, style))
        return out
