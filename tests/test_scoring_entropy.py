"""Scoring features and the entropy formulas against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from learner.collision import make_checker
from learner.entropy import EntropyWeights, binary_entropy, entropy_map, failure_probability, neighbourhood_mean
from learner.scoring import Evaluation, grid_indices, neighbours, score_trajectories
from learner.task import maze_task


def straight(a, b, n=50):
    return np.linspace(a, b, n)


def polyline(points, n=50):
    pts = np.asarray(points, float)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s = np.linspace(0, arc[-1], n)
    return np.column_stack([np.interp(s, arc, pts[:, j]) for j in range(2)])


def test_features_of_known_trajectories() -> None:
    task = maze_task()
    starts, goals = task.situations()
    goal = goals[0]
    traj = np.empty((56, 50, 2))
    for i in range(56):
        # Through the S-shaped passage: right gap of wall A, left gap of wall B.
        traj[i] = polyline([starts[i], [0.38, 0.18], [0.38, 0.34], [0.07, 0.35], [0.07, 0.52], goal])
    traj[0] = straight(starts[0], goal)  # straight up through wall A
    traj[1] = traj[2].copy()
    traj[1, 10:15, 0] = 0.5  # 5 samples outside the workspace, x > 0.45
    traj[3] = traj[2].copy()
    traj[3, -1] = goal + [0.0, 0.03]  # ends 3 cm from the goal
    ev = score_trajectories(task, traj, make_checker(task))
    fcl = score_trajectories(task, traj, make_checker(task, "fcl"))
    np.testing.assert_array_equal(ev.n_collision, fcl.n_collision)
    assert ev.n_collision[0] > 0 and ev.n_collision[2] == 0
    assert ev.n_outside[1] == 5 and ev.n_outside[2] == 0
    assert ev.d_goal[3] == pytest.approx(0.03) and ev.d_goal[2] == pytest.approx(0.0)
    assert not ev.success[0] and not ev.success[1] and not ev.success[3]
    ok = ev.success.sum()
    assert ev.efficacy == pytest.approx(ok / 56)
    assert ev.efficiency(4) == pytest.approx(ok / 56 / 4)
    assert ev.reached == (ok >= 0.9 * 56)
    with pytest.raises(ValueError, match="at least one"):
        ev.efficiency(0)
    with pytest.raises(ValueError, match="shape"):
        score_trajectories(task, traj[:10], make_checker(task))


def test_grid_helpers() -> None:
    task = maze_task()
    pts = task.grid_points()
    np.testing.assert_array_equal(grid_indices(task, pts[[5, 17]] + 0.003), [5, 17])
    with pytest.raises(ValueError, match="not on the test grid"):
        grid_indices(task, [[0.2, 0.4]])
    near = neighbours(task, 0.04)
    # 3.2 cm along x and 3.75 cm along y are within 4 cm, the diagonal (4.9 cm) is not.
    assert sorted(near[15].tolist()) == [1, 14, 16, 29]
    assert sorted(near[0].tolist()) == [1, 14]


def evaluation(d, c, o, success=None):
    d, c, o = (np.asarray(x, float) for x in (d, c, o))
    s = (d == 0) & (c == 0) & (o == 0) if success is None else np.asarray(success)
    return Evaluation(d, c.astype(int), o.astype(int), s, np.zeros((len(d), 2, 2)))


def test_failure_probability_is_eq2_normalised() -> None:
    ev = evaluation([0.0, 0.1, 0.2, 0.4], [0, 10, 0, 5], [0, 0, 0, 0])
    p = failure_probability(ev, EntropyWeights(1.0, 1.0, 1.0))
    # d/max d = [0, .25, .5, 1], c/max c = [0, 1, 0, .5], outside all 0 -> 0.
    np.testing.assert_allclose(p, np.array([0, 1.25, 0.5, 1.5]) / 3)
    p2 = failure_probability(ev, EntropyWeights(2.0, 0.0, 0.0))
    np.testing.assert_allclose(p2, [0, 0.25, 0.5, 1.0])


def test_formulas() -> None:
    ev = evaluation([0.0, 0.1, 0.2, 0.4], [0, 0, 0, 0], [0, 0, 0, 0])
    w = EntropyWeights(1, 0, 0)
    p = np.array([0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(entropy_map(ev, w, "paper"), [0, -0.25 * math.log(0.25), -0.5 * math.log(0.5), 0])
    np.testing.assert_allclose(entropy_map(ev, w, "binary"), [0, binary_entropy(0.25), math.log(2), 0])
    q = p / p.sum()
    grid = entropy_map(ev, w, "grid")
    np.testing.assert_allclose(grid, [0] + [-x * math.log(x) for x in q[1:]])
    assert grid.sum() == pytest.approx(-sum(x * math.log(x) for x in q[1:]))  # the grid's Shannon entropy
    nb = entropy_map(ev, w, "neighbourhood", grid_shape=(2, 2))
    np.testing.assert_allclose(nb, np.full(4, binary_entropy(p.mean())))  # every 3x3 covers the 2x2 grid
    with pytest.raises(ValueError, match="grid shape"):
        entropy_map(ev, w, "neighbourhood")
    with pytest.raises(ValueError, match="formula"):
        entropy_map(ev, w, "renyi")  # type: ignore[arg-type]
    # The paper formula peaks at p = 1/e.
    x = np.linspace(0, 1, 10001)
    ev2 = evaluation(x, np.zeros_like(x), np.zeros_like(x))
    assert x[np.argmax(entropy_map(ev2, w, "paper"))] == pytest.approx(1 / math.e, abs=1e-4)


def test_neighbourhood_mean_clips_at_edges() -> None:
    v = np.arange(6, dtype=float)  # 2 x 3 grid: [[0 1 2] [3 4 5]]
    np.testing.assert_allclose(neighbourhood_mean(v, (2, 3)), [2, 2.5, 3, 2, 2.5, 3])


@pytest.mark.parametrize("bad", [(-1, 1, 1), (0, 0, 0), (math.nan, 1, 1)])
def test_weights_are_checked(bad) -> None:
    with pytest.raises(ValueError, match="weights"):
        EntropyWeights(*bad)


def test_weights_parse() -> None:
    assert EntropyWeights.parse("1,0.5,2").as_tuple() == (1.0, 0.5, 2.0)
    for text in ("1,2", "a,b,c", "1,1,-1"):
        with pytest.raises(ValueError):
            EntropyWeights.parse(text)


def test_default_entropy_is_monotone_and_highest_at_the_worst_failure() -> None:
    from learner.entropy import FORMULA_MAX, entropy_of

    p = np.linspace(0.0, 1.0, 101)
    h = entropy_of(p)  # the default formula
    assert np.all(np.diff(h) > 0)  # strictly rising in the failure score
    assert h[0] == 0.0 and h[-1] == pytest.approx(FORMULA_MAX["monotone"]) == pytest.approx(1 / math.e)
    # The paper's literal term is not: the worst failure gets the entropy of a perfect point.
    assert entropy_of(np.array([1.0]), "paper")[0] == 0.0
    # On an evaluation: the point that misses the goal farthest and collides most is the top.
    ev = evaluation([0.0, 0.01, 0.3, 0.2], [0, 0, 40, 5], [0, 0, 0, 0])
    ent = entropy_map(ev)
    assert int(np.argmax(ent)) == 2 and ent[0] == 0.0
    for formula in ("monotone", "paper", "binary", "grid", "neighbourhood"):
        values = entropy_of(np.random.default_rng(1).uniform(size=56), formula, (4, 14))  # type: ignore[arg-type]
        assert values.max() <= FORMULA_MAX[formula] + 1e-12


def test_task_normalisation_is_absolute() -> None:
    from learner.task import maze_task

    task = maze_task()
    scale = task.entropy_scale()
    assert scale.samples == task.n_samples and scale.distance == pytest.approx(math.hypot(0.45, 0.72))
    # Every point succeeds, one ends 1.9 cm from the goal (inside the 2 cm tolerance).
    ok = evaluation([0.001, 0.019, 0.005], [0, 0, 0], [0, 0, 0], success=[True, True, True])
    by_max = failure_probability(ok, EntropyWeights(), "grid_max")
    by_task = failure_probability(ok, EntropyWeights(), "task", scale)
    assert by_max.max() == pytest.approx(1 / 3)  # relative: the best map still shows a "failure"
    assert by_task.max() == pytest.approx(0.019 / scale.distance / 3) and by_task.max() < 0.01
    bad = evaluation([0.3], [50], [100])
    np.testing.assert_allclose(failure_probability(bad, EntropyWeights(), "task", scale), (0.3 / scale.distance + 0.5 + 1.0) / 3)
    by_tol = failure_probability(bad, EntropyWeights(), "tolerance", scale)
    np.testing.assert_allclose(by_tol, (1.0 + 0.5 + 1.0) / 3)  # a 30 cm miss is past one tolerance: 1
    np.testing.assert_allclose(failure_probability(ok, EntropyWeights(), "tolerance", scale), np.array([0.05, 0.95, 0.25]) / 3)
    with pytest.raises(ValueError, match="needs the task"):
        failure_probability(ok, EntropyWeights(), "task")
    with pytest.raises(ValueError, match="normalisation"):
        failure_probability(ok, EntropyWeights(), "softmax")  # type: ignore[arg-type]
