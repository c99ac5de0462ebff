"""Task specifications: workspace, obstacles, start and goal regions, success tolerances.

A task is data, not code: a frozen pydantic model, validated from plain data by
``task_from_dict`` (the files are ``lfdlog.task_files``'). Units are metres. Coordinates are D-dimensional (D = 2 for the maze; the shapes
admit D = 3 for a shelf task).

Exactly one of ``start`` and ``goal`` is a grid: the *test grid*, whose points are the
situations the learned policy is scored in and where demonstrations are given. In the
paper's maze the start zone is a 4 x 14 grid and the goal a point; in its transfer
variant the start is a point and the goal zone a 4 x 8 grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

Vector = tuple[float, ...]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Rect(_Frozen):
    """An axis-aligned box ``lower <= x <= upper`` (a rectangle for D = 2)."""

    lower: Vector
    upper: Vector

    @model_validator(mode="after")
    def _check(self) -> Rect:
        if len(self.lower) != len(self.upper) or len(self.lower) not in (2, 3):
            raise ValueError(f"lower and upper must both have 2 or 3 coordinates, got {self.lower} and {self.upper}")
        if any(hi <= lo for lo, hi in zip(self.lower, self.upper)):
            raise ValueError(f"upper must exceed lower in every coordinate (sizes must be positive), got {self.lower} .. {self.upper}")
        return self

    @property
    def dim(self) -> int:
        return len(self.lower)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points (..., D) lie inside, shrunk by ``margin`` on every side."""
        p = np.asarray(points, dtype=float)
        return np.all((p >= np.add(self.lower, margin)) & (p <= np.subtract(self.upper, margin)), axis=-1)


class Box(_Frozen):
    """A box obstacle: centre, full side lengths, and (D = 2 only) a rotation ``yaw`` in radians."""

    kind: Literal["box"] = "box"
    center: Vector
    size: Vector
    yaw: float = 0.0

    @model_validator(mode="after")
    def _check(self) -> Box:
        if len(self.center) != len(self.size) or len(self.center) not in (2, 3):
            raise ValueError(f"box center and size must both have 2 or 3 coordinates, got {self.center}, {self.size}")
        if any(s <= 0 for s in self.size):
            raise ValueError(f"box sizes must be positive, got {self.size}")
        if self.yaw and len(self.center) != 2:
            raise ValueError("box yaw is only defined for 2-D tasks")
        return self

    @property
    def dim(self) -> int:
        return len(self.center)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (..., ) from points (..., D) to the box surface (negative inside)."""
        p = np.asarray(points, dtype=float) - np.asarray(self.center)
        if self.yaw:
            c, s = np.cos(self.yaw), np.sin(self.yaw)
            p = p @ np.array([[c, -s], [s, c]])  # into the box frame: R^T p
        q = np.abs(p) - 0.5 * np.asarray(self.size)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside

    def distance_to(self, point: Sequence[float]) -> float:
        """``distance`` for one point in plain Python floats (the planner's hot path)."""
        p = [a - c for a, c in zip(point, self.center)]
        if self.yaw:
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            p = [c * p[0] + s * p[1], -s * p[0] + c * p[1]]
        q = [abs(a) - 0.5 * h for a, h in zip(p, self.size)]
        outside = math.sqrt(sum(max(a, 0.0) ** 2 for a in q))
        return outside + min(max(q), 0.0)


class Ball(_Frozen):
    """A round obstacle: a disc (D = 2) or a sphere (D = 3)."""

    kind: Literal["ball"] = "ball"
    center: Vector
    radius: float

    @model_validator(mode="after")
    def _check(self) -> Ball:
        if len(self.center) not in (2, 3):
            raise ValueError(f"ball center must have 2 or 3 coordinates, got {self.center}")
        if self.radius <= 0:
            raise ValueError(f"ball radius must be positive, got {self.radius}")
        return self

    @property
    def dim(self) -> int:
        return len(self.center)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance from points (..., D) to the ball surface."""
        return np.linalg.norm(np.asarray(points, dtype=float) - np.asarray(self.center), axis=-1) - self.radius

    def distance_to(self, point: Sequence[float]) -> float:
        """``distance`` for one point in plain Python floats."""
        return math.dist(point, self.center) - self.radius


Obstacle = Annotated[Union[Box, Ball], Field(discriminator="kind")]


class PointRegion(_Frozen):
    """A single point (a fixed start or goal)."""

    kind: Literal["point"] = "point"
    point: Vector

    def points(self) -> np.ndarray:
        return np.asarray([self.point], dtype=float)

    @property
    def dim(self) -> int:
        return len(self.point)


class GridRegion(_Frozen):
    """A rectangular zone with a ``rows x cols`` grid of test points at the cell centres.

    Columns run along the first axis (x), rows along the second (y); points are ordered
    row by row: index = row * cols + col. For D = 3 the zone is flat in z (lower[2] ==
    upper[2] is allowed) and the grid lies in its x-y extent.
    """

    kind: Literal["grid"] = "grid"
    lower: Vector
    upper: Vector
    rows: int = Field(gt=0)
    cols: int = Field(gt=0)

    @model_validator(mode="after")
    def _check(self) -> GridRegion:
        if len(self.lower) != len(self.upper) or len(self.lower) not in (2, 3):
            raise ValueError(f"grid lower and upper must both have 2 or 3 coordinates, got {self.lower}, {self.upper}")
        if self.upper[0] <= self.lower[0] or self.upper[1] <= self.lower[1]:
            raise ValueError(f"grid zone sizes must be positive, got {self.lower} .. {self.upper}")
        if len(self.lower) == 3 and self.upper[2] < self.lower[2]:
            raise ValueError(f"grid zone z range is reversed: {self.lower[2]} .. {self.upper[2]}")
        return self

    @property
    def dim(self) -> int:
        return len(self.lower)

    @property
    def spacing(self) -> tuple[float, float]:
        """Distance between neighbouring points along x and y (metres)."""
        return ((self.upper[0] - self.lower[0]) / self.cols, (self.upper[1] - self.lower[1]) / self.rows)

    def points(self) -> np.ndarray:
        """Grid points (rows * cols, D), row by row."""
        dx, dy = self.spacing
        xs = self.lower[0] + (np.arange(self.cols) + 0.5) * dx
        ys = self.lower[1] + (np.arange(self.rows) + 0.5) * dy
        gx, gy = np.meshgrid(xs, ys)
        cols = [gx.ravel(), gy.ravel()]
        if self.dim == 3:
            cols.append(np.full(gx.size, 0.5 * (self.lower[2] + self.upper[2])))
        return np.column_stack(cols)


Region = Annotated[Union[PointRegion, GridRegion], Field(discriminator="kind")]


class TaskSpec(_Frozen):
    """A reaching task in a bounded workspace with obstacles (units: metres).

    Success of a trajectory (paper section III): its end point lies within
    ``goal_tolerance`` of the goal, no sample has the end effector (a disc/sphere of
    ``ee_radius``) touching an obstacle, and every sample lies inside the workspace.
    """

    name: str
    description: str = ""
    workspace: Rect
    obstacles: tuple[Obstacle, ...] = ()
    start: Region
    goal: Region
    ee_radius: float = Field(ge=0.0)
    goal_tolerance: float = Field(gt=0.0)
    n_samples: int = Field(default=100, ge=2, description="samples of the common time base")
    duration: float = Field(default=10.0, gt=0.0, description="nominal demonstration duration (s)")

    @model_validator(mode="after")
    def _check(self) -> TaskSpec:
        D = self.workspace.dim
        for what, item in [("start", self.start), ("goal", self.goal)] + [
            (f"obstacle {i}", ob) for i, ob in enumerate(self.obstacles)
        ]:
            if item.dim != D:
                raise ValueError(f"{what} has {item.dim} coordinates but the workspace has {D}")
        grids = [r for r in (self.start, self.goal) if isinstance(r, GridRegion)]
        if len(grids) != 1:
            raise ValueError("exactly one of start and goal must be a grid (the test grid), the other a point")
        for what, region in (("start", self.start), ("goal", self.goal)):
            pts = region.points()
            outside = ~self.workspace.contains(pts)
            if np.any(outside):
                i = int(np.flatnonzero(outside)[0])
                raise ValueError(f"{what} point {i} {pts[i].round(4).tolist()} lies outside the workspace")
            for j, ob in enumerate(self.obstacles):
                hit = ob.distance(pts) <= self.ee_radius
                if np.any(hit):
                    i = int(np.flatnonzero(hit)[0])
                    raise ValueError(
                        f"{what} point {i} {pts[i].round(4).tolist()} is inside obstacle {j} "
                        f"(or within the end-effector radius {self.ee_radius} m of it)"
                    )
        return self

    # ------------------------------------------------------------------ derived

    @property
    def dim(self) -> int:
        return self.workspace.dim

    @property
    def grid(self) -> GridRegion:
        """The test grid (the start zone, or the goal zone in a transfer task)."""
        return self.start if isinstance(self.start, GridRegion) else self.goal  # type: ignore[return-value]

    @property
    def grid_varies(self) -> Literal["start", "goal"]:
        return "start" if isinstance(self.start, GridRegion) else "goal"

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (self.grid.rows, self.grid.cols)

    @property
    def n_points(self) -> int:
        return self.grid.rows * self.grid.cols

    def grid_points(self) -> np.ndarray:
        """The test grid points (G, D), row by row."""
        return self.grid.points()

    def situations(self) -> tuple[np.ndarray, np.ndarray]:
        """Start and goal of each test situation: two arrays (G, D), in grid order."""
        G = self.n_points
        starts = np.broadcast_to(self.start.points(), (G, self.dim)) if self.grid_varies == "goal" else self.grid_points()
        goals = np.broadcast_to(self.goal.points(), (G, self.dim)) if self.grid_varies == "start" else self.grid_points()
        return np.array(starts), np.array(goals)

    def time_base(self) -> np.ndarray:
        """The common time base of demos and reproductions: phase in [0, 1], ``n_samples`` points."""
        return np.linspace(0.0, 1.0, self.n_samples)

    def transfer(self, goal_cols: int = 8) -> TaskSpec:
        """The paper's transfer variant: start and goal swapped, the old start zone becomes
        a goal zone shortened to ``goal_cols`` columns (centred), the old goal the single start."""
        if self.grid_varies != "start":
            raise ValueError("transfer() needs a task whose start is the grid")
        g = self.grid
        dx = g.spacing[0]
        width = dx * goal_cols
        mid = 0.5 * (g.lower[0] + g.upper[0])
        lower = (mid - 0.5 * width,) + tuple(g.lower[1:])
        upper = (mid + 0.5 * width,) + tuple(g.upper[1:])
        return self.model_copy(
            update={
                "name": f"{self.name}-transfer",
                "description": f"transfer variant of {self.name}: start and goal swapped, {g.rows} x {goal_cols} goal grid",
                "start": PointRegion(point=self.goal.points()[0].tolist()),  # type: ignore[arg-type]
                "goal": GridRegion(lower=lower, upper=upper, rows=g.rows, cols=goal_cols),
            }
        ).revalidated()

    def revalidated(self) -> TaskSpec:
        """A copy checked again (``model_copy`` does not validate)."""
        return TaskSpec.model_validate(self.model_dump())


# ---------------------------------------------------------------------- loading


def task_from_dict(data: dict) -> TaskSpec:
    """Validate a task from plain data; a bad spec raises ``ValueError`` saying what is wrong."""
    try:
        return TaskSpec.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or 'task'}: {err['msg'].removeprefix('Value error, ')}"
            for err in exc.errors()
        )
        raise ValueError(f"invalid task spec: {problems}") from None


# ---------------------------------------------------------------------- the paper's maze


def maze_task() -> TaskSpec:
    """The default maze (paper section IV-A), with obstacles of our design.

    Workspace 0.45 m x 0.72 m (x right, y away from the teacher); start zone the near
    0.15 m strip with a 4 x 14 test grid (3.2 cm x 3.75 cm spacing); goal at
    (0.30, 0.64). Two walls make an S-shaped passage: wall A (y 0.24..0.27) runs from the
    left edge to x = 0.30, leaving a 15 cm gap at the right; wall B (y 0.42..0.45) runs
    from x = 0.15 to the right edge, leaving a 15 cm gap at the left. A path must go
    right, then left, then right again, so a demonstration from one side of the start zone
    shifted to the other side runs into wall A: one demonstration cannot cover the grid.
    The end effector is a 1 cm radius disc; success needs the end point within 2 cm of
    the goal.
    """
    return TaskSpec(
        name="maze",
        description=maze_task.__doc__.split("\n\n")[1].replace("\n    ", " ").strip(),  # type: ignore[union-attr]
        workspace=Rect(lower=(0.0, 0.0), upper=(0.45, 0.72)),
        obstacles=(
            Box(center=(0.15, 0.255), size=(0.30, 0.03)),
            Box(center=(0.30, 0.435), size=(0.30, 0.03)),
        ),
        start=GridRegion(lower=(0.0, 0.0), upper=(0.45, 0.15), rows=4, cols=14),
        goal=PointRegion(point=(0.30, 0.64)),
        ee_radius=0.01,
        goal_tolerance=0.02,
    )


TASKS = {"maze": maze_task, "maze-transfer": lambda: maze_task().transfer()}


def builtin_task(name: str) -> TaskSpec:
    """A task shipped with lfdlog by name: ``maze`` or ``maze-transfer``."""
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"unknown task {name!r}: choose one of {sorted(TASKS)} or give a .json/.toml file") from None
