"""The vectorised collision checker against python-fcl, the reference engine."""

from __future__ import annotations

import numpy as np
import pytest

from learner.collision import FastChecker, FclChecker, make_checker
from learner.task import maze_task, task_from_dict


def tasks():
    yield maze_task()
    yield task_from_dict(
        {
            "name": "shapes",
            "workspace": {"lower": [0, 0], "upper": [1, 1]},
            "obstacles": [
                {"kind": "box", "center": [0.3, 0.6], "size": [0.3, 0.05], "yaw": 0.6},
                {"kind": "ball", "center": [0.7, 0.3], "radius": 0.1},
            ],
            "start": {"kind": "grid", "lower": [0, 0], "upper": [1, 0.1], "rows": 1, "cols": 4},
            "goal": {"kind": "point", "point": [0.9, 0.9]},
            "ee_radius": 0.02,
            "goal_tolerance": 0.02,
        }
    )
    yield task_from_dict(
        {
            "name": "shelf",
            "workspace": {"lower": [0, 0, 0], "upper": [1, 1, 1]},
            "obstacles": [
                {"kind": "box", "center": [0.5, 0.5, 0.5], "size": [0.6, 0.3, 0.04]},
                {"kind": "ball", "center": [0.2, 0.8, 0.7], "radius": 0.1},
            ],
            "start": {"kind": "grid", "lower": [0.1, 0.1, 0.1], "upper": [0.9, 0.2, 0.1], "rows": 1, "cols": 3},
            "goal": {"kind": "point", "point": [0.5, 0.5, 0.9]},
            "ee_radius": 0.03,
            "goal_tolerance": 0.02,
        }
    )


@pytest.mark.parametrize("task", list(tasks()), ids=lambda t: t.name)
def test_fast_checker_agrees_with_fcl(task) -> None:
    rng = np.random.default_rng(0)
    fast, ref = FastChecker(task), FclChecker(task)
    pts = rng.uniform(task.workspace.lower, task.workspace.upper, size=(4000, task.dim))
    # Add samples within 1e-6 m of contact on both sides: project random points onto
    # the contact surface along the signed-distance gradient (numerically).
    near = rng.uniform(task.workspace.lower, task.workspace.upper, size=(3000, task.dim))
    for _ in range(30):
        c = fast.clearance(near)
        grad = np.stack(
            [(fast.clearance(near + 1e-7 * e) - c) / 1e-7 for e in np.eye(task.dim)], axis=-1
        )
        near = near - c[:, None] * grad
    near = near + rng.choice([-1e-6, 1e-6], size=(len(near), 1)) * grad
    assert np.mean(np.abs(fast.clearance(near)) < 2e-6) > 0.9
    for p in (pts, near):
        got, want = fast.collides(p), ref.collides(p)
        assert np.array_equal(got, want), f"{np.sum(got != want)} disagreements"
    assert 0 < np.mean(fast.collides(pts)) < 1


def test_point_path_equals_vectorised() -> None:
    task = list(tasks())[1]
    fast = FastChecker(task)
    pts = np.random.default_rng(1).uniform(0, 1, size=(500, 2))
    assert [fast.point_collides(p) for p in pts] == fast.collides(pts).tolist()


def test_margin_and_engine_choice() -> None:
    task = maze_task()
    p = np.array([[0.15, 0.22]])  # 3.5 cm below wall A's face at y = 0.24
    assert not make_checker(task, "fast").collides(p)[0]
    assert make_checker(task, "fast", margin=0.03).collides(p)[0]
    assert make_checker(task, "fcl", margin=0.03).collides(p)[0]
    with pytest.raises(ValueError, match="engine"):
        make_checker(task, "bullet")  # type: ignore[arg-type]
