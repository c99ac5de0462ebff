"""Replicates that are replicates (issue 19 item 2) and the paper's entropy reading beside
ours (item 3): the two-stage bootstrap, the memo re-scored per entropy settings, and a
small experiment run with the new rows."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from learner.assessment import assess, rule_settings
from learner.settings import GuidanceSettings, LearnerSettings
from learner.replicates import flat_ratio, hierarchical_ratio, library_comparison, library_pairs
from lfdlog.experiment import MemoAssess, run_trial
from lfdlog.learning import ActiveDemo


def _synthetic(rng: np.random.Generator, libraries: int, points: int, tau: float, sigma: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Libraries whose true entropy/heuristic ratio varies: each library's log ratio is
    N(0, tau); within a library, points scatter by sigma around the library's level."""
    out = []
    for _ in range(libraries):
        lib_ratio = math.exp(rng.normal(0.0, tau))
        base = 0.2 + rng.normal(0, 0.01, size=points)
        y = base + rng.normal(0, sigma, size=points)
        x = base * lib_ratio + rng.normal(0, sigma, size=points)
        out.append((x, y))
    return out


def test_two_stage_bootstrap_recovers_the_spread_between_libraries() -> None:
    # The estimator's real spread over repeated experiments (new libraries each time)
    # against what one experiment's bootstrap says it is: the two-stage bootstrap's SE is
    # close; the pooled bootstrap (library ignored) is far too small.
    rng = np.random.default_rng(7)
    L, n, tau, sigma = 10, 40, 0.15, 0.01
    reps = [_synthetic(rng, L, n, tau, sigma) for _ in range(150)]
    estimates = np.array([sum(x.sum() for x, _ in r) / sum(y.sum() for _, y in r) for r in reps])
    true_sd = estimates.std(ddof=1)
    hier = np.array([hierarchical_ratio(r, n_resamples=800, seed=i)["se"] for i, r in enumerate(reps)])
    flat = np.array([flat_ratio(r, n_resamples=800, seed=i)["se"] for i, r in enumerate(reps)])
    # Stated tolerance: the mean bootstrap SE within 25 % of the true SD (10 libraries
    # make a bootstrap SE about 5 % low and the second stage a little high).
    assert np.mean(hier) == pytest.approx(true_sd, rel=0.25)
    assert np.mean(flat) < 0.5 * true_sd  # ignoring the libraries understates the spread
    # Coverage of the population ratio (1 in the median library; E exp(N(0, tau)) for the mean).
    truth = math.exp(tau**2 / 2)
    cover_h = np.mean([lo <= truth <= hi for lo, hi in (hierarchical_ratio(r, n_resamples=800, seed=i)["ci95"] for i, r in enumerate(reps[:60]))])
    cover_f = np.mean([lo <= truth <= hi for lo, hi in (flat_ratio(r, n_resamples=800, seed=i)["ci95"] for i, r in enumerate(reps[:60]))])
    assert cover_h >= 0.8 and cover_f <= 0.6


def test_hierarchical_ratio_reports_each_library_and_no_ci_from_two() -> None:
    libs = [(np.array([2.0, 4.0]), np.array([1.0, 2.0])), (np.array([1.0, 1.0]), np.array([1.0, 1.0]))]
    r = hierarchical_ratio(libs)
    assert r["per_library"] == pytest.approx([2.0, 1.0]) and r["ratio"] == pytest.approx(8.0 / 5.0)
    assert math.isnan(r["ci95"][0]) and math.isnan(r["se"]) and r["libraries"] == 2
    three = hierarchical_ratio([*libs, (np.array([3.0]), np.array([2.0]))])
    lo, hi = three["ci95"]
    assert lo <= three["ratio"] <= hi and three["per_library_min"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="one or more pairs"):
        hierarchical_ratio([(np.array([]), np.array([]))])


def test_library_comparison_pairs_within_each_library() -> None:
    rows = []
    for seed, lift in ((0, 1.1), (1, 1.3), (2, 1.2), (3, 1.25)):
        for p in range(5):
            rows.append({"rule": "heuristic", "source": "expert", "seed": seed, "initial_point": p, "efficiency": 0.2 + 0.01 * p})
            rows.append({"rule": "entropy", "source": "expert", "seed": seed, "initial_point": p, "efficiency": (0.2 + 0.01 * p) * lift})
    pairs = library_pairs(rows, ("entropy", "expert"), ("heuristic", "expert"))
    assert list(pairs) == [0, 1, 2, 3] and all(x.size == 5 for x, _ in pairs.values())
    c = library_comparison(rows, ("entropy", "expert"), ("heuristic", "expert"))
    assert c["per_library"] == pytest.approx([1.1, 1.3, 1.2, 1.25])
    assert c["ci95"][0] >= 1.1 - 1e-9 and c["ci95"][1] <= 1.3 + 1e-9
    assert c["library_bf10"] > 1 and "4 libraries" in c["library_bf_design"]


def test_the_memo_rescores_under_each_trials_entropy_settings(maze_libraries) -> None:
    # One memo, fitted under the default entropy settings, asked for the paper's reading:
    # the maps must be the paper's, computed afresh, not the cached default ones.
    task, _, libs = maze_libraries
    learner = LearnerSettings(search="scratch")  # so that a plain assess is the same fit
    base = GuidanceSettings()
    paper = rule_settings("entropy-paper", base)
    assert (paper.formula, paper.normalisation) == ("paper", "grid_max")
    memo = MemoAssess(task, libs, learner, base)
    starts, goals = task.situations()
    demos = [ActiveDemo(n, "expert", i, libs["expert"].learning_data(i), starts[i], goals[i]) for n, i in enumerate((0, 27))]
    default_update = memo(demos)
    paper_update = memo.under(paper)(demos)
    direct = assess(task, [d.data for d in demos], starts[[0, 27]], goals[[0, 27]], learner, paper)
    np.testing.assert_allclose(paper_update.failure, direct.failure, atol=1e-9)
    np.testing.assert_allclose(paper_update.entropy, direct.entropy, atol=1e-9)
    assert np.max(np.abs(paper_update.entropy - default_update.entropy)) > 1e-3
    assert paper_update.model is default_update.model  # the fit is shared
    # Asked under the default again: the default maps, not the paper's.
    np.testing.assert_allclose(memo.under(base)(demos).entropy, default_update.entropy, atol=0)
    # A whole trial: the paper's reading on a shared memo equals a run whose base is the paper's.
    warm = LearnerSettings()
    shared_memo = MemoAssess(task, libs, warm, base)
    run_trial(shared_memo, "entropy", "expert", 27, 4)  # fills the memo under the default reading first
    shared = run_trial(shared_memo, "entropy-paper", "expert", 27, 4)
    alone = run_trial(MemoAssess(task, libs, warm, paper), "entropy-paper", "expert", 27, 4)  # no re-scoring here
    assert shared.points == alone.points and shared.efficacy_curve == pytest.approx(alone.efficacy_curve, abs=1e-12)


def test_a_small_experiment_reports_the_papers_reading_and_the_libraries(maze_libraries, tmp_path, capsys) -> None:
    from lfdlog.cli import main

    _, cache, _ = maze_libraries
    js = tmp_path / "out.json"
    args = ["experiment", "--rules", "entropy,entropy-paper,heuristic", "--sources", "expert", "--points", "2", "--max-demos", "4",
            "--cache", str(cache.folder), "--json", str(js), "--quiet", "--jobs", "1", "--seeds", "0,1,2"]
    assert main(args) == 0
    out = capsys.readouterr().out
    analysis = json.loads(js.read_text())["tasks"]["maze"]["analysis"]
    ratios = analysis["entropy_over_heuristic"]
    assert set(ratios) == {"expert/heuristic", "expert/heuristic/entropy-paper"}
    for r in ratios.values():
        lib = r["libraries"]
        assert lib["libraries"] == 3 and len(lib["per_library"]) == 3 and lib["seeds"] == [0, 1, 2]
        assert lib["ci95"][0] <= lib["ratio"] <= lib["ci95"][1]
    assert "entropy-paper / heuristic efficiency, expert demos" in out and "over 3 libraries" in out
    trials = json.loads(js.read_text())["tasks"]["maze"]["trials"]
    assert {t["seed"] for t in trials} == {0, 1, 2}


def _source_rows(seed_level: dict[int, float], lift: float, points: int = 4) -> list[dict]:
    """Rows of one rule on both sources whose library means move together with the seed
    number (planner = expert x lift in every seed): a coincidence of seed numbers, since a
    seed's planner and expert libraries are independent draws."""
    rows = []
    for seed, level in seed_level.items():
        for source, scale in (("expert", 1.0), ("planner", lift)):
            for p in range(points):
                eff = level * scale + 0.002 * (p - (points - 1) / 2)  # centred: library mean = level x scale
                rows.append({"rule": "heuristic", "source": source, "seed": seed, "initial_point": p, "n_demos": 4,
                             "efficacy": eff * 4, "efficiency": eff, "reached": True, "points": [p], "efficacy_curve": [eff * 4],
                             "oracle": False, "k_curve": [1], "task": "maze"})
    return rows


def test_planner_over_expert_compares_independent_libraries_not_seed_pairs() -> None:
    from learner.analysis import analyse
    from learner.ttests import ttest

    levels = {0: 0.15, 1: 0.30, 2: 0.20, 3: 0.26, 4: 0.17, 5: 0.23}
    rows = _source_rows(levels, 1.05)
    r = analyse(rows, cap=6)["planner_over_expert_by_library"]["heuristic"]
    assert r["design"] == "independent" and (r["libraries_a"], r["libraries_b"]) == (6, 6)
    means_p = [levels[s] * 1.05 for s in sorted(levels)]
    means_e = [levels[s] for s in sorted(levels)]
    np.testing.assert_allclose(r["library_means_a"], means_p, atol=1e-12)
    np.testing.assert_allclose(r["library_means_b"], means_e, atol=1e-12)
    # The two-sample JZS test over library means; paired by seed it would be overwhelming
    # (every seed's ratio is exactly 1.05), which is what the old code reported.
    two = ttest(means_p, means_e, paired=False)
    assert r["library_bf10"] == pytest.approx(two["bf10"], rel=1e-6) and r["library_bf10"] < 1
    assert ttest(means_p, means_e, paired=True)["bf10"] > 100
    assert "independent" in r["library_bf_design"]
    # The CI spans the between-library spread of each source, so it includes 1; paired by
    # seed it would be a point at 1.05.
    lo, hi = r["ci95"]
    assert lo < 1.0 < hi and hi - lo > 0.2
    assert r["ratio"] == pytest.approx(1.05, abs=1e-9)
    # Within one source the comparison stays paired (the same library feeds both rules).
    more = [dict(x, rule="entropy", efficiency=x["efficiency"] * 1.2) for x in rows]
    ratios = library_comparison(rows + more, ("entropy", "expert"), ("heuristic", "expert"))
    assert ratios["design"] == "paired" and ratios["per_library"] == pytest.approx([1.2] * 6)


def test_independent_ratio_needs_three_libraries_a_group() -> None:
    from learner.replicates import independent_ratio

    a = [np.array([1.0, 2.0]), np.array([2.0]), np.array([3.0, 3.0])]
    b = [np.array([1.0]), np.array([1.0, 2.0])]
    r = independent_ratio(a, b)
    assert r["ratio"] == pytest.approx((11.0 / 5.0) / (4.0 / 3.0)) and math.isnan(r["ci95"][0])
    r3 = independent_ratio(a, [*b, np.array([2.0, 2.0])])
    lo, hi = r3["ci95"]
    assert lo <= r3["ratio"] <= hi and r3["se"] > 0
    with pytest.raises(ValueError, match="one or more libraries"):
        independent_ratio(a, [np.array([])])


def test_the_paired_anova_takes_the_library_not_the_point_as_the_source_replicate() -> None:
    """The 2 x 2 JZS ANOVA's paired design (learner.analysis.bayes_anova): with no source
    effect but a spread between the (independent) libraries, the source's evidence must stay
    weak; taking the seed's points as pairs across sources, or the points as replicates of
    the source, made it overwhelming (6e13 on data like these before 2026-12-22)."""
    from learner.analysis import bayes_anova

    rng = np.random.default_rng(1)
    rows = []
    for seed in range(6):
        for source in ("planner", "expert"):
            lib = rng.normal(0, 0.03)  # each library its own level, independent of the other source's
            for p in range(8):
                pt = rng.normal(0, 0.02)
                for rule, shift in (("entropy", 0.02), ("heuristic", 0.0)):
                    rows.append({"rule": rule, "source": source, "seed": seed, "initial_point": p, "n_demos": 4, "efficacy": 0.9,
                                 "reached": True, "efficiency": 0.25 + lib + pt + shift + rng.normal(0, 0.005)})
    a = bayes_anova(rows, ("entropy", "heuristic"), design="paired", iterations=4000)
    assert a["bf10"]["source"] < 10 and a["bf10"]["rule"] > 1e10
    assert "library" in a["design_label"]
    bic = bayes_anova(rows, ("entropy", "heuristic"), design="paired", method="bic")
    assert math.isnan(bic["log10_bf10"]["source"])  # fixed blocks nested in the source: not estimable
