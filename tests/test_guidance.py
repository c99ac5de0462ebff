"""Guidance rules on constructed evaluations of the maze grid (4 x 14, index = row * 14 + col)."""

from __future__ import annotations

import numpy as np
import pytest

from learner.guidance import GuidanceState, best, lookahead_candidates, suggest
from learner.scoring import Evaluation
from learner.task import maze_task

TASK = maze_task()
G = TASK.n_points


def make_state(success, entropy=None, demonstrated=(), **kw) -> GuidanceState:
    success = np.asarray(success, bool)
    fail = (~success).astype(float)
    ev = Evaluation(fail * 0.05, fail.astype(int), np.zeros(G, int), success, np.zeros((G, 2, 2)))
    ent = np.zeros(G) if entropy is None else np.asarray(entropy, float)
    return GuidanceState(TASK, ev, ent, list(demonstrated), np.random.default_rng(0), **kw)


def idx(row: int, col: int) -> int:
    return row * 14 + col


def test_best_breaks_ties_by_index_and_rounding() -> None:
    keys = np.zeros(G)
    keys[[7, 3, 40]] = 1.0
    keys[40] += 1e-15  # a float-noise "win" is a tie
    assert best(np.arange(G), keys) == 3
    assert best(np.array([40, 7]), keys) == 7
    second = np.zeros(G)
    second[40] = 1.0
    assert best(np.arange(G), keys, second) == 40


def test_entropy_rule_takes_the_highest_undemonstrated_point() -> None:
    ent = np.linspace(0, 1, G)
    state = make_state(np.zeros(G, bool), ent, demonstrated=[G - 1])
    assert suggest("entropy", state) == G - 2
    # Once every point has a demo, any point may be suggested again.
    state = make_state(np.zeros(G, bool), ent, demonstrated=range(G))
    assert suggest("entropy", state) == G - 1


def test_heuristic_phase_ii_stays_within_4cm_of_the_first() -> None:
    success = np.zeros(G, bool)
    first = idx(1, 5)
    success[[first, idx(1, 4)]] = True  # left neighbour succeeds, others fail
    state = make_state(success, demonstrated=[first])
    got = suggest("heuristic", state)
    assert got in (idx(0, 5), idx(2, 5), idx(1, 6))  # a failing point within 4 cm
    assert np.linalg.norm(TASK.grid_points()[got] - TASK.grid_points()[first]) <= 0.04


def test_heuristic_phase_iii_goes_to_the_largest_failed_area() -> None:
    success = np.ones(G, bool)
    small = [idx(0, 0)]  # one failed point at the left
    large = [idx(r, c) for r in range(4) for c in range(10, 14)]  # 16 failed points at the right
    success[small + large] = False
    first = idx(1, 5)  # surrounded by successes
    state = make_state(success, demonstrated=[first])
    got = suggest("heuristic", state)
    assert got in large
    # ... on the area's frontier: within 4 cm of a successful point.
    near_success = np.linalg.norm(TASK.grid_points()[success] - TASK.grid_points()[got], axis=1).min()
    assert near_success <= 0.04


def test_heuristic_without_demos_starts_in_the_middle() -> None:
    got = suggest("heuristic", make_state(np.zeros(G, bool)))
    pts = TASK.grid_points()
    assert np.linalg.norm(pts[got] - pts.mean(0)) <= np.linalg.norm(pts - pts.mean(0), axis=1).min() + 1e-12


def test_corners_rule() -> None:
    corners = {0, 13, 42, 55}
    state = make_state(np.zeros(G, bool), demonstrated=[0])
    assert suggest("corners", state) == 55  # the opposite corner is the farthest
    seq = [0]
    for _ in range(3):
        seq.append(suggest("corners", make_state(np.zeros(G, bool), demonstrated=seq)))
    assert set(seq) == corners
    # After the corners: the failing point farthest from every demo.
    success = np.ones(G, bool)
    success[[idx(1, 6), idx(2, 7), idx(0, 1)]] = False
    got = suggest("corners", make_state(success, demonstrated=seq))
    assert got in (idx(1, 6), idx(2, 7))


def test_random_rule_is_seeded_and_skips_demonstrated() -> None:
    a = [suggest("random", make_state(np.zeros(G, bool), demonstrated=[3, 4])) for _ in range(3)]
    assert len(set(a)) == 1 and a[0] not in (3, 4)


def test_lookahead_picks_the_largest_predicted_gain() -> None:
    success = np.zeros(G, bool)
    predicted_gain = {i: (i * 7) % 11 for i in range(G)}

    def predict(i: int) -> Evaluation:
        s = np.zeros(G, bool)
        s[: predicted_gain[i]] = True
        return Evaluation(np.zeros(G), np.zeros(G, int), np.zeros(G, int), s, np.zeros((G, 2, 2)))

    state = make_state(success, np.linspace(0, 1, G), demonstrated=[0], lookahead=predict)
    cand = lookahead_candidates(state, 12)
    assert len(cand) == 12 and 0 not in cand
    got = suggest("lookahead", state)
    assert got in cand and predicted_gain[got] == max(predicted_gain[int(i)] for i in cand)
    with pytest.raises(ValueError, match="proxy teacher"):
        suggest("lookahead", make_state(success))


def test_disagreement_rule_prefers_failing_points() -> None:
    success = np.zeros(G, bool)
    success[50] = True
    dis = np.zeros(G)
    dis[50], dis[20] = 9.0, 5.0
    state = make_state(success, demonstrated=[0, 1], disagreement=lambda: dis)
    assert suggest("disagreement", state) == 20
    # One demo: no committee, the entropy rule decides.
    ent = np.linspace(0, 1, G)
    assert suggest("disagreement", make_state(success, ent, demonstrated=[0])) == G - 1


def test_unknown_rule() -> None:
    with pytest.raises(ValueError, match="unknown guidance rule"):
        suggest("oracle", make_state(np.zeros(G, bool)))


def test_heuristic_readings_of_surrounded_on_a_hand_made_grid() -> None:
    # The first demo's 4 edge neighbours (3.2 and 3.75 cm away) succeed, its 4 diagonal
    # neighbours (4.9 cm) fail, and a large failed area lies at the right.
    success = np.ones(G, bool)
    first = idx(1, 5)
    diagonals = [idx(0, 4), idx(0, 6), idx(2, 4), idx(2, 6)]
    large = [idx(r, c) for r in range(4) for c in range(10, 14)]
    success[diagonals + large] = False
    radius = suggest("heuristic", make_state(success, demonstrated=[first], heuristic="radius"))
    ring = suggest("heuristic", make_state(success, demonstrated=[first], heuristic="ring"))
    # "Within 4 cm" as a radius: the edge neighbours are all there is, so the first demo
    # counts as surrounded and rule (iii) goes to the largest failed area.
    assert radius in large
    # As the ring of 8 neighbours, the failing diagonals still have to be covered (rule ii).
    assert ring in diagonals
    with pytest.raises(ValueError, match="heuristic reading"):
        suggest("heuristic", make_state(success, demonstrated=[first], heuristic="disc"))


def test_ring_neighbours_at_edges_and_corners() -> None:
    from learner.guidance import ring_neighbours

    ring = ring_neighbours(TASK)
    assert sorted(ring[idx(1, 5)].tolist()) == sorted([idx(r, c) for r in (0, 1, 2) for c in (4, 5, 6) if (r, c) != (1, 5)])
    assert sorted(ring[idx(0, 0)].tolist()) == [idx(0, 1), idx(1, 0), idx(1, 1)]
    assert len(ring[idx(3, 13)]) == 3 and len(ring[idx(0, 7)]) == 5
