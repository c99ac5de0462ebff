"""Collision checking of end-effector samples against a task's obstacles.

Two engines answer the same question, "does the end effector (a disc, or a sphere in
3-D, of the task's ``ee_radius``) at this sample touch an obstacle?":

* ``FclChecker``: python-fcl, the reference engine (GJK on the real shapes).
* ``FastChecker``: signed distances in numpy, vectorised over all samples at once,
  ~1000x faster; ``tests/test_collision.py`` shows it agrees with fcl, including
  samples placed within a micrometre of contact.

Touching counts as collision in both (distance <= radius).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, Protocol

import numpy as np

from .task import Ball, Box, TaskSpec

Engine = Literal["fast", "fcl"]


class CollisionChecker(Protocol):
    def collides(self, points: np.ndarray) -> np.ndarray:
        """Whether the end effector at each point (..., D) touches an obstacle: bool (...)."""
        ...


class FastChecker:
    """Vectorised signed-distance checker (boxes, rotated boxes, balls)."""

    def __init__(self, task: TaskSpec, margin: float = 0.0) -> None:
        self.obstacles = task.obstacles
        self.radius = task.ee_radius + margin

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (..., D) to the nearest obstacle surface, minus the radius."""
        p = np.asarray(points, dtype=float)
        if not self.obstacles:
            return np.full(p.shape[:-1], np.inf)
        dist = np.min(np.stack([ob.distance(p) for ob in self.obstacles]), axis=0)
        return dist - self.radius

    def collides(self, points: np.ndarray) -> np.ndarray:
        return self.clearance(points) <= 0.0

    def point_collides(self, point: Sequence[float]) -> bool:
        """``collides`` for one point, in plain Python (about 20x faster for a single point)."""
        return any(ob.distance_to(point) <= self.radius for ob in self.obstacles)


class FclChecker:
    """python-fcl reference checker: one fcl object per obstacle, a sphere for the end effector.

    A 2-D task is embedded in the z = 0 plane: boxes become prisms 1 m tall, discs
    cylinders, and the end effector a sphere, whose cross-section at z = 0 is the disc.
    """

    def __init__(self, task: TaskSpec, margin: float = 0.0) -> None:
        import fcl

        self._fcl = fcl
        self.dim = task.dim
        self.objects = []
        for ob in task.obstacles:
            center = np.zeros(3)
            center[: ob.dim] = ob.center
            if isinstance(ob, Box):
                size = list(ob.size) + ([1.0] if ob.dim == 2 else [])
                geom = fcl.Box(*size)
                c, s = np.cos(ob.yaw), np.sin(ob.yaw)
                rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                tf = fcl.Transform(rot, center)
            elif isinstance(ob, Ball):
                geom = fcl.Cylinder(ob.radius, 1.0) if ob.dim == 2 else fcl.Sphere(ob.radius)
                tf = fcl.Transform(center)
            else:  # pragma: no cover - the task model admits no other shape yet
                raise ValueError(f"fcl checker does not know obstacle kind {ob.kind!r}")
            self.objects.append(fcl.CollisionObject(geom, tf))
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        if self.objects:
            self.manager.registerObjects(self.objects)
            self.manager.setup()
        radius = task.ee_radius + margin
        self.ee = fcl.CollisionObject(fcl.Sphere(radius) if radius > 0 else fcl.Sphere(1e-9), fcl.Transform())

    def collides(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        flat = p.reshape(-1, p.shape[-1])
        out = np.zeros(len(flat), dtype=bool)
        if not self.objects:
            return out.reshape(p.shape[:-1])
        pos = np.zeros(3)
        for i, q in enumerate(flat):
            pos[: self.dim] = q
            self.ee.setTranslation(pos)
            data = self._fcl.CollisionData(request=self._fcl.CollisionRequest())
            self.manager.collide(self.ee, data, self._fcl.defaultCollisionCallback)
            out[i] = data.result.is_collision
        return out.reshape(p.shape[:-1])


def make_checker(task: TaskSpec, engine: Engine = "fast", margin: float = 0.0) -> FastChecker | FclChecker:
    """A collision checker for ``task``: ``"fast"`` (numpy) or ``"fcl"`` (python-fcl)."""
    if engine == "fast":
        return FastChecker(task, margin)
    if engine == "fcl":
        return FclChecker(task, margin)
    raise ValueError(f"collision engine must be 'fast' or 'fcl', got {engine!r}")
