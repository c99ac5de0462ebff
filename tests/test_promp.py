"""The ProMP learner (learner/promp.py) against DFKI's ``movement_primitives`` (an
implementation we did not write: its basis, ridge regression and conditioning), and
its own properties: BIC's choice, the conditioning, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from learner.promp import RIDGE, ProMP, basis, bic_scores, fit_promp

mp_promp = pytest.importorskip("movement_primitives.promp")

T = np.linspace(0.0, 1.0, 100)
TOL = 1e-9  # relative: the same algebra in another order (pinv vs solve)


def wavy_path(rng: np.random.Generator, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """A smooth path from start to goal with a random bend (T, 2)."""
    s = T[:, None]
    bend = rng.normal(0, 0.03, size=2) * np.sin(np.pi * s) + rng.normal(0, 0.01, size=2) * np.sin(3 * np.pi * s)
    return start + (goal - start) * s + bend


def as_demo(path: np.ndarray) -> np.ndarray:
    return np.column_stack([T, path])


def test_basis_and_ridge_weights_agree_with_movement_primitives() -> None:
    rng = np.random.default_rng(4)
    path = wavy_path(rng, np.array([0.1, 0.2]), np.array([0.5, 0.6]))
    for n in (5, 12, 25):
        oracle = mp_promp.ProMP(n_dims=2, n_weights_per_dim=n)
        phi = basis(T, n)
        np.testing.assert_allclose(phi.T, oracle._rbfs_1d_sequence(T.copy()), rtol=TOL, atol=1e-15)
        gram = phi.T @ phi
        lam = RIDGE * np.trace(gram) / n
        theirs = oracle.weights(T.copy(), path, lmbda=lam)
        model, _ = fit_promp([as_demo(path)], (n, n), prior_sd=0.04)
        np.testing.assert_allclose(model.weight_mean, theirs, rtol=1e-6, atol=1e-9)


def test_conditioning_on_start_and_goal_agrees_with_movement_primitives() -> None:
    rng = np.random.default_rng(7)
    demos = [as_demo(wavy_path(rng, np.array([0.1, 0.1]) + rng.normal(0, 0.02, 2), np.array([0.6, 0.5]))) for _ in range(6)]
    model, _ = fit_promp(demos, (9, 9), prior_sd=0.04)
    oracle = mp_promp.ProMP(n_dims=2, n_weights_per_dim=9).from_weight_distribution(model.weight_mean.copy(), model.weight_cov.copy())
    start, goal = np.array([0.13, 0.07]), np.array([0.61, 0.52])
    noise = model.noise_var * np.eye(2)
    cond = oracle.condition_position(start, noise, t=0.0).condition_position(goal, noise, t=1.0)
    paths, steps = model.reproduce_batch(T, start[None], goal[None])
    np.testing.assert_allclose(paths[0], cond.mean_trajectory(T.copy()), rtol=1e-7, atol=1e-10)
    # The step covariances: the diagonal blocks of theirs (cov_trajectory is dimension major).
    full = cond.cov_trajectory(T.copy()).reshape(2, len(T), 2, len(T))
    ours = steps[0] - model.noise_var * np.eye(2)
    theirs = np.stack([full[:, i, :, i] for i in range(len(T))])
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-12)


def test_a_conditioned_path_meets_its_start_and_goal_and_one_demo_is_reproduced() -> None:
    rng = np.random.default_rng(1)
    path = wavy_path(rng, np.array([0.0, 0.0]), np.array([0.4, 0.3]))
    model, _ = fit_promp([as_demo(path)], (20, 20), prior_sd=0.04)
    starts = np.array([[0.0, 0.0], [0.05, -0.02], [-0.03, 0.04]])
    goals = np.array([[0.4, 0.3]] * 3)
    paths, _ = model.reproduce_batch(T, starts, goals)
    sd = np.sqrt(model.noise_var)
    np.testing.assert_allclose(paths[:, 0], starts, atol=3 * sd)
    np.testing.assert_allclose(paths[:, -1], goals, atol=3 * sd)
    assert np.max(np.abs(paths[0] - path)) < 0.002  # from its own start: the demo, to the fit's accuracy
    # From another start the change is local in time (one demo: no correlation learnt):
    # past the first fifth of the path it is the demo again.
    assert np.max(np.abs(paths[1, 40:] - path[40:])) < 0.002


def test_bic_picks_the_basis_count_a_path_was_made_with() -> None:
    rng = np.random.default_rng(3)
    n_true = 8
    demos = []
    for _ in range(4):
        w = rng.normal(0, 0.1, size=(n_true, 2))
        demos.append(as_demo(basis(T, n_true) @ w + rng.normal(0, 1e-4, size=(len(T), 2))))
    scores = bic_scores(demos, range(4, 16))
    assert min(scores, key=scores.get) == n_true
    model, bic = fit_promp(demos, (4, 15), prior_sd=0.1)
    assert model.n_basis == n_true and set(bic) == set(range(4, 16))


def test_the_weight_covariance_is_the_scatter_shrunk_towards_the_prior() -> None:
    rng = np.random.default_rng(5)
    demos = [as_demo(wavy_path(rng, np.zeros(2), np.ones(2))) for _ in range(3)]
    n, sd, kappa, reg = 6, 0.05, 2.0, 1e-6
    model, _ = fit_promp(demos, (n, n), prior_sd=sd, prior_weight=kappa, reg=reg)
    W = np.array([np.linalg.lstsq(basis(T, n), d[:, 1:], rcond=None)[0].T.reshape(-1) for d in demos])
    scatter = (W - W.mean(0)).T @ (W - W.mean(0))
    expected = (scatter + kappa * sd**2 * np.eye(2 * n)) / (3 + kappa) + reg * np.eye(2 * n)
    np.testing.assert_allclose(model.weight_cov, expected, rtol=1e-5, atol=1e-10)
    # One demo: a proper (isotropic) distribution all the same.
    one, _ = fit_promp(demos[:1], (n, n), prior_sd=sd)
    np.testing.assert_allclose(one.weight_cov, (0.5 * sd**2 + 1e-6) * np.eye(2 * n), rtol=1e-12)


def test_bad_input_is_refused_with_a_sentence() -> None:
    good, _ = fit_promp([as_demo(np.column_stack([T, T]))], (5, 5), prior_sd=0.04)
    with pytest.raises(ValueError, match="positive definite"):
        ProMP(5, good.weight_mean, -np.eye(10), good.noise_var)
    with pytest.raises(ValueError, match="not a whole number of dimensions"):
        ProMP(5, np.zeros(7), np.eye(7), 1e-6)
    with pytest.raises(ValueError, match="symmetric"):
        ProMP(5, good.weight_mean, np.eye(10) + np.triu(np.ones((10, 10)), 1), 1e-6)
    with pytest.raises(ValueError, match="noise_var"):
        ProMP(5, good.weight_mean, np.eye(10), float("nan"))
    with pytest.raises(ValueError, match="1..200 basis functions"):
        basis(T, 0)
    with pytest.raises(ValueError, match="at least one demonstration"):
        fit_promp([], (5, 5), prior_sd=0.04)
    with pytest.raises(ValueError, match="demo 0 contains NaN or inf"):
        fit_promp([as_demo(np.full((100, 2), np.nan))], (5, 5), prior_sd=0.04)
    with pytest.raises(ValueError, match="demo 1 has 3 dimensions"):
        fit_promp([as_demo(np.zeros((100, 2))), as_demo(np.zeros((100, 3)))], (5, 5), prior_sd=0.04)
    with pytest.raises(ValueError, match="fewer than the 50 basis"):
        fit_promp([np.column_stack([T[:20], np.zeros((20, 2))])], (50, 60), prior_sd=0.04)
    with pytest.raises(ValueError, match="starts and goals must both be"):
        good.reproduce_batch(T, np.zeros((3, 3)), np.zeros((3, 3)))
