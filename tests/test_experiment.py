"""The simulation experiment: trial bookkeeping, determinism, the summary."""

from __future__ import annotations

import numpy as np
import pytest

from learner.experiment import initial_points, mean_ci, summarise
from learner.loop import GuidanceSettings, LearnerSettings, assess, evaluate_policy, update
from lfdlog.experiment import run_experiment


@pytest.fixture(scope="module")
def small_run(maze_libraries):
    task, _, libs = maze_libraries
    points = [0, 27]
    trials = run_experiment(task, libs, ["entropy", "heuristic", "corners"], ["planner", "expert"], points, max_demos=5)
    return task, libs, points, trials


def test_trials_are_consistent(small_run) -> None:
    task, libs, points, trials = small_run
    assert len(trials) == 3 * 2 * 2
    for t in trials:
        assert t.points[0] == t.initial_point and len(set(t.points)) == len(t.points) == t.n_demos
        assert 1 <= t.n_demos <= 5 and len(t.efficacy_curve) == t.n_demos
        assert t.efficacy == t.efficacy_curve[-1]
        assert t.efficiency == pytest.approx(t.efficacy / t.n_demos)
        assert t.reached == (t.efficacy >= 0.9)
        assert t.reached or t.n_demos == 5  # stops at the criterion or the cap
    # A trial's efficacy is what a fresh fit on its demo set gives.
    t = trials[0]
    lib = libs[t.source]
    idx = sorted(t.points)
    starts, goals = task.situations()
    fresh = assess(task, [lib.learning_data(i) for i in idx], starts[idx], goals[idx])
    assert fresh.evaluation.efficacy == t.efficacy
    assert evaluate_policy(fresh.model, task, LearnerSettings()).efficacy == t.efficacy


def test_parallel_run_gives_the_same_trials(small_run) -> None:
    task, libs, points, trials = small_run
    again = run_experiment(task, libs, ["entropy", "heuristic", "corners"], ["planner", "expert"], points, max_demos=5, jobs=2)
    assert [vars(a) for a in again] == [vars(b) for b in trials]


def test_summary(small_run) -> None:
    *_, trials = small_run
    s = summarise(trials)
    assert len(s["groups"]) == 6
    for g in s["groups"]:
        lo, hi = g["efficiency_ci95"]
        assert lo <= g["efficiency_mean"] <= hi
    eff = {(g["rule"], g["source"]): g["efficiency_mean"] for g in s["groups"]}
    for source, ratio in s["entropy_over_heuristic"].items():
        assert ratio == pytest.approx(eff[("entropy", source)] / eff[("heuristic", source)])


def test_mean_ci_known_answer() -> None:
    m, lo, hi = mean_ci([1.0, 2.0, 3.0, 4.0])
    # t(0.975, 3) = 3.1824; sd = 1.2910; half width = 3.1824 * 1.2910 / 2.
    assert m == 2.5 and hi - m == pytest.approx(3.18245 * 1.29099 / 2, rel=1e-4)
    assert mean_ci([0.3, 0.3]) == (0.3, 0.3, 0.3)


def test_initial_points_and_bad_settings(maze_libraries) -> None:
    task, _, libs = maze_libraries
    assert initial_points(task, None) == list(range(56))
    assert initial_points(task, 2) == [0, 55]
    assert len(initial_points(task, 14)) == 14
    with pytest.raises(ValueError, match="unknown guidance rule"):
        run_experiment(task, libs, ["oracle"], ["planner"], [0])
    with pytest.raises(ValueError, match="no demo library"):
        run_experiment(task, libs, ["entropy"], ["teleop"], [0])
    with pytest.raises(ValueError, match="k_range"):
        LearnerSettings(k_range=(3, 2))
    with pytest.raises(ValueError, match="formula"):
        GuidanceSettings(formula="renyi")  # type: ignore[arg-type]
    assert np.isfinite(LearnerSettings().reg)


def test_live_update_with_the_committee(maze_libraries) -> None:
    from learner.loop import disagreement

    task, _, libs = maze_libraries
    lib = libs["expert"]
    idx = [0, 13]
    starts, goals = task.situations()
    u = update(task, [lib.learning_data(i) for i in idx], starts[idx], goals[idx], idx, guidance=GuidanceSettings(rule="disagreement"))
    assert u.suggestion not in idx and not u.evaluation.success[u.suggestion]
    a = np.zeros((3, 5, 2))
    b = a.copy()
    b[1] += [0.3, 0.4]
    np.testing.assert_allclose(disagreement(a, [b, a]), [0, 0.25, 0])
