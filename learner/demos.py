"""Demonstration sources: RRT-Connect planner demos and human-like expert demos.

A demonstration is an array (N, 1 + D) of samples ``[t, x...]``, t in seconds from the
start of the demo, recorded at ``rate`` Hz like a joystick-driven robot. For learning,
``to_time_base`` resamples every demo onto the common phase base ``[0, 1]`` of the task.

* Planner demos (paper IV-C: "we employed the motion planner RRT-Connect"): OMPL's
  RRT-Connect path, simplified and B-spline smoothed (``planner.plan_path``), timed as a
  robot executes it (``time_path``). The default timing is ``trapezoid``: the nominal
  speed along the arc length with short acceleration and deceleration ramps, which is
  how a joystick-driven robot (a held stick, a speed limit) and a velocity-limited
  trajectory controller move. OMPL's geometric planners carry no time
  parameterisation of their own, so the profile is ours. ``min_jerk`` (the bell-shaped
  speed of a human reaching movement) and ``uniform`` (no ramps) are named options.
  Why it matters: the learner resamples every demo onto a common phase base by time, so
  a profile that lingers at both ends (min-jerk spends about a third of its time in the
  first and last 10 % of the path) leaves few samples for the passage through the maze,
  where the policy must be precise, and misaligns demos of different lengths in phase.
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
from collections.abc import Callable
from typing import Literal

import numpy as np

from .collision import FastChecker
from .planner import PlannerSettings, plan_paths_seeded
from .task import TaskSpec

Source = Literal["planner", "expert"]
SOURCES: tuple[str, ...] = ("planner", "expert")
MAX_DEMO_SAMPLES = 60_000  # 10 minutes at 100 Hz: far beyond any demonstration of a task like the maze
MAX_SEED = 2**31 - 2  # OMPL's seeds are positive 32-bit numbers; ours map to seed + 1
LIBRARY_VERSION = 2  # 2: planner timing is a setting (default trapezoid), OMPL seeds offset by one


def to_time_base(demo: np.ndarray, n_samples: int) -> np.ndarray:
    """Resample a demo (N, 1 + D) onto the phase base: (n_samples, 1 + D), t in [0, 1].

    Raises ``ValueError`` for fewer than 2 or more than ``MAX_DEMO_SAMPLES`` samples,
    non-increasing time or NaN/inf.
    """
    d = np.asarray(demo, dtype=float)
    if d.ndim != 2 or d.shape[0] < 2 or d.shape[1] < 2:
        raise ValueError(f"a demo needs shape (N >= 2, 1 + D), got {d.shape}")
    if d.shape[0] > MAX_DEMO_SAMPLES:
        raise ValueError(f"a demo has at most {MAX_DEMO_SAMPLES} samples (10 minutes at 100 Hz), got {d.shape[0]}")
    if not np.all(np.isfinite(d)):
        raise ValueError("demo contains NaN or inf")
    t = d[:, 0]
    if np.any(np.diff(t) <= 0):
        raise ValueError("demo time stamps must be strictly increasing")
    phase = (t - t[0]) / (t[-1] - t[0])
    base = np.linspace(0.0, 1.0, n_samples)
    cols = [np.interp(base, phase, d[:, j]) for j in range(1, d.shape[1])]
    return np.column_stack([base] + cols)


Timing = Literal["trapezoid", "uniform", "min_jerk"]
TIMINGS: tuple[str, ...] = ("trapezoid", "uniform", "min_jerk")


def _arc_profile(length: float, speed: float, timing: str, ramp_s: float) -> tuple[float, Callable[[np.ndarray], np.ndarray]]:
    """Duration (s) and the arc length s(t) (m) covered at time t of a timing profile."""
    if timing == "min_jerk":
        # Same duration as the other profiles: the mean speed is ``speed``.
        duration = length / speed

        def s_min_jerk(t: np.ndarray) -> np.ndarray:
            tau = np.clip(t / duration, 0.0, 1.0)
            return length * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)

        return duration, s_min_jerk
    if timing == "uniform":
        duration = length / speed
        return duration, lambda t: np.clip(t * speed, 0.0, length)
    if timing != "trapezoid":
        raise ValueError(f"timing must be one of {TIMINGS}, got {timing!r}")
    accel = speed / ramp_s
    top = speed if length >= speed * ramp_s else float(np.sqrt(accel * length))  # triangular if too short
    ramp = top / accel
    duration = length / top + ramp

    def s_trapezoid(t: np.ndarray) -> np.ndarray:
        t = np.clip(t, 0.0, duration)
        up = 0.5 * accel * t**2
        cruise = 0.5 * top * ramp + top * (t - ramp)
        down = length - 0.5 * accel * (duration - t) ** 2
        return np.where(t < ramp, up, np.where(t > duration - ramp, down, cruise))

    return duration, s_trapezoid


def time_path(path: np.ndarray, speed: float, rate: float, timing: str = "trapezoid", ramp_s: float = 0.25) -> np.ndarray:
    """Time a polyline (M, D) along its arc length, as a robot would execute it.

    timing : ``trapezoid`` (``speed`` m/s with acceleration and deceleration ramps of
        ``ramp_s`` s; a triangle for a path too short to reach ``speed``), ``uniform``
        (``speed`` throughout) or ``min_jerk`` (a minimum-jerk profile of mean speed
        ``speed``).
    Returns samples (N, 1 + D) at ``rate`` Hz, from the first to the last vertex.
    """
    path = np.asarray(path, dtype=float)
    if not (np.isfinite(speed) and speed > 0 and np.isfinite(rate) and rate > 0 and ramp_s > 0):
        raise ValueError(f"speed, rate and ramp_s must be positive, got {speed}, {rate}, {ramp_s}")
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(arc[-1])
    if length <= 0:
        raise ValueError("a path to time needs a positive length")
    duration, s_of_t = _arc_profile(length, speed, timing, ramp_s)
    duration = max(duration, 2.0 / rate)
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    t[-1] = duration
    s = s_of_t(t)
    pts = np.column_stack([np.interp(s, arc, path[:, j]) for j in range(path.shape[1])])
    return np.column_stack([t, pts])


@dataclass(frozen=True)
class ExpertStyle:
    """How the simulated expert teacher moves (SI units).

    Besides speed, lag (corner overshoot) and hand jitter, a person at a joystick
    hesitates: ``reaction`` is the time the robot stands at the start after recording
    began, before the stick moves (drawn per demo), and at each corner of the route the
    teacher lets go of the stick to turn it with probability ``pause_prob`` for a time
    drawn from ``pause`` (the lag brings the robot to a stop). Nor does a person drive
    the same line twice: each inner corner of the route is moved by a normal offset of
    ``route_spread`` (m) per axis for each demo (a try that then touches an obstacle is
    redone). ``EXPERT_STYLES`` names the default (``human``) and ``steady`` (none of
    these three: the 0.1 expert).
    """

    speed: tuple[float, float] = (0.06, 0.09)  # per-demo nominal speed range (m/s)
    reaction: tuple[float, float] = (0.2, 0.8)  # still at the start before moving (s)
    pause_prob: float = 0.5  # chance of stopping to turn the stick at a route corner
    pause: tuple[float, float] = (0.1, 0.5)  # length of such a stop (s)
    route_spread: float = 0.015  # per-demo offset of the route's inner corners (m, std per axis)
    speed_wobble: float = 0.2  # relative slow speed variation
    lag: float = 0.25  # first-order velocity lag (s): corner overshoot
    jitter: float = 0.01  # hand jitter on the velocity (m/s)
    switch_radius: float = 0.02  # moves on to the next corner within this distance (m)
    stop_radius: float = 0.004  # stops this close to the goal (m)
    rate: float = 100.0  # sample rate (Hz)
    max_tries: int = 30


EXPERT_STYLES: dict[str, ExpertStyle] = {
    "human": ExpertStyle(),
    "steady": ExpertStyle(reaction=(0.0, 0.0), pause_prob=0.0, route_spread=0.0),
}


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
    base = route
    for _ in range(style.max_tries):
        route = base.copy()
        if style.route_spread > 0 and len(route) > 2:
            route[1:-1] += rng.normal(0.0, style.route_spread, size=route[1:-1].shape)
        v0 = rng.uniform(*style.speed)
        max_steps = int(6 * length / v0 / dt) + 100
        pos = route[0].copy()
        vel = np.zeros_like(pos)
        jitter = np.zeros_like(pos)
        wobble = 0.0
        target = 1
        hold = rng.uniform(*style.reaction)  # seconds the stick stays at rest
        samples = [np.concatenate([[0.0], pos])]
        for step in range(1, max_steps):
            to_go = route[target] - pos
            dist = float(np.linalg.norm(to_go))
            last = target == len(route) - 1
            if last and dist < style.stop_radius:
                break
            if not last and dist < style.switch_radius:
                target += 1
                if rng.uniform() < style.pause_prob:
                    hold = rng.uniform(*style.pause)
                continue
            if hold > 0:
                hold -= dt
                desired = np.zeros_like(pos)
                jitter[:] = 0.0  # a released stick sits in its dead band
            else:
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
    timing: Timing = "trapezoid"  # planner demos' timing profile (see ``time_path``)
    ramp_s: float = 0.25  # the trapezoid's acceleration / deceleration time (s)
    planner: PlannerSettings = PlannerSettings()
    route: PlannerSettings = PlannerSettings(margin=0.03, smooth_steps=0)
    expert: ExpertStyle = ExpertStyle()

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"demo source must be one of {SOURCES}, got {self.source!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed <= MAX_SEED):
            raise ValueError(f"seed must be a whole number 0..{MAX_SEED}, got {self.seed!r}")
        if self.timing not in TIMINGS:
            raise ValueError(f"timing must be one of {TIMINGS}, got {self.timing!r}")


class DemoLibrary:
    """One demonstration per test-grid point, from one source.

    ``demos[i]`` is the raw demo (N_i, 1 + D) from grid point i (in a transfer task:
    to goal grid point i). ``DemoLibrary.build`` makes one (``lfdlog.demo_cache`` keeps them on disk).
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
            return [time_path(p, settings.speed, settings.rate, settings.timing, settings.ramp_s) for p in paths]
        routes = plan_paths_seeded(task, requests, settings.seed, settings.route)
        style = ExpertStyle(**{**asdict(settings.expert), "rate": settings.rate})
        out = []
        for i, route in enumerate(routes):
            rng = np.random.default_rng([settings.seed, i])
            out.append(expert_demo(task, route, rng, style))
        return out
