"""The simulation experiment's analysis (paper IV-C): summaries, paired comparisons and
the 2 x 2 Bayesian ANOVA of efficiency on guidance rule x demonstration source.

Input is a list of trial rows (dicts with at least ``rule``, ``source``, ``seed``,
``initial_point``, ``n_demos``, ``efficiency``, ``reached``); every function is pure and
returns JSON-ready dicts.

Trials are *paired*: the same initial point (and seed) is taught under every rule and
source, so rules are compared on the differences per initial point, not on two
independent samples.

Bayes factors. The paper reports a "2x2 Bayesian ANOVA" (BF10 rule 7.43e15, demo type
2.82e13, interaction 184.11) from JASP, i.e. R's BayesFactor with its default JZS priors.
``learner.bayes`` computes those (``method="jzs"``, the default; Rouder et al. 2012:
fixed effects r = 1/2, random effects r = 1, t-tests r = sqrt(2)/2), tested against R's
BayesFactor. The BIC approximation of Wagenmakers (2007) through statsmodels' OLS stays
as ``method="bic"``: with blocks as fixed effects it inflates the evidence (the
parameters grow with the data), so it is an option, labelled, not the default. The
effects tested, as BayesFactor's model table reports them: ``rule`` (efficiency ~ rule
vs ~ 1), ``source`` (~ source vs ~ 1) and ``interaction`` (~ rule * source vs ~ rule +
source). ``design="paired"`` adds two random effects to every model (``whichRandom``):
the demo library (one source's draw for one seed: the planner and the expert libraries
of a seed are independent) and, nested in it, the initial point of that library (a
block holding the two rules' trials from it). The source is thus judged against the
spread between libraries, its replicates, and the rule within each point. Until
2026-12-22 the block was the seed's point across both sources and there was no library
term: that paired independent libraries and took points for replicates of the source
(the JZS agreement with R's anovaBF for this design: ``tests/test_bayes_oracle.py``,
"synthetic-nested-library"). Under BIC the blocks are fixed effects, nested in the
source, which they then leave nothing to explain: its Bayes factor is NaN there.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from . import bayes
from .replicates import independent_comparison, library_comparison
from .ttests import ttest

PAPER_BF10 = {"rule": 7.43e15, "source": 2.82e13, "interaction": 184.11}
PAPER_RATIO = 3.1  # entropy / heuristic efficiency ("improve ... by 210 %")
PAPER_DROP_PERCENT = {"heuristic": 200.0, "entropy": 33.9}  # planner -> expert
BF_METHODS = ("jzs", "bic")
JZS_METHOD = "JZS (Rouder et al. 2012; learner.bayes, as R BayesFactor)"
BIC_METHOD = "BIC approximation (Wagenmakers 2007), statsmodels OLS"
JZS_PRIOR = f"fixed effects r = {bayes.R_FIXED:g}, random effects r = {bayes.R_RANDOM:g}"
EXPERIMENT_DESIGNS = {"independent": "independent groups (rule x source)",
                      "paired": "rule x source + the library (source x seed) and its initial points, random under JZS "
                                "(fixed blocks under BIC)"}


def _check_method(method: str) -> None:
    if method not in BF_METHODS:
        raise ValueError(f"Bayes-factor method must be one of {BF_METHODS}, got {method!r}")


NO_CI = "n < 3: no CI"  # what a report prints where mean_ci gave NaN ends


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean and the two ends of its Student-t confidence interval; NaN ends from fewer
    than 3 values (two give an interval, but not one to report: ``NO_CI``)."""
    x = np.asarray(values, dtype=float)
    m = float(x.mean())
    if x.size < 3:
        return m, math.nan, math.nan
    if np.all(x == x[0]):
        return m, m, m
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - half, m + half


def _groups(rows: Sequence[dict]) -> dict[tuple[str, str], list[dict]]:
    out: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        out.setdefault((r["rule"], r["source"]), []).append(r)
    return out


def cell_summary(rows: Sequence[dict], cap: int) -> list[dict[str, Any]]:
    """Per rule x source: mean efficiency (95 % CI), demos to 90 % (mean, median,
    distribution over the trials that reached it), cap-hit rate."""
    out = []
    for (rule, source), ts in _groups(rows).items():
        m, lo, hi = mean_ci([t["efficiency"] for t in ts])
        reached = [t["n_demos"] for t in ts if t["reached"]]
        out.append(
            {
                "rule": rule,
                "source": source,
                "trials": len(ts),
                "seeds": sorted({t["seed"] for t in ts}),
                "efficiency_mean": m,
                "efficiency_ci95": [lo, hi],
                "n_demos_mean": float(np.mean([t["n_demos"] for t in ts])),
                "demos_to_90_median": float(np.median(reached)) if reached else None,
                "demos_to_90_counts": dict(sorted(Counter(reached).items())),
                "efficacy_mean": float(np.mean([t["efficacy"] for t in ts])),
                "reached_share": len(reached) / len(ts),
                "cap_hit_rate": float(np.mean([(not t["reached"]) and t["n_demos"] >= cap for t in ts])),
                "oracle": any(t.get("oracle", False) for t in ts),
            }
        )
    return out


def _paired(rows: Sequence[dict], a: tuple[str, str], b: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """Efficiencies of cells a and b matched on (seed, initial point)."""
    g = _groups(rows)
    xa = {(t["seed"], t["initial_point"]): t["efficiency"] for t in g.get(a, [])}
    xb = {(t["seed"], t["initial_point"]): t["efficiency"] for t in g.get(b, [])}
    keys = sorted(set(xa) & set(xb))
    return np.array([xa[k] for k in keys]), np.array([xb[k] for k in keys])


def ratio_ci(x: np.ndarray, y: np.ndarray, level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """mean(x) / mean(y) of paired samples with a paired bootstrap (BCa) CI."""
    ratio = float(x.mean() / y.mean())
    if x.size < 3:
        return ratio, math.nan, math.nan  # no interval from fewer than 3 pairs
    if np.all(x == x[0]) and np.all(y == y[0]):
        return ratio, ratio, ratio
    res = stats.bootstrap(
        (x, y), lambda a, b, axis=-1: a.mean(axis=axis) / b.mean(axis=axis), paired=True, vectorized=True,
        confidence_level=level, n_resamples=4000, method="BCa", random_state=np.random.default_rng(seed),
    )
    return ratio, float(res.confidence_interval.low), float(res.confidence_interval.high)


def paired_comparison(rows: Sequence[dict], a: tuple[str, str], b: tuple[str, str]) -> dict[str, Any] | None:
    """Cell a against cell b on the same initial points: the mean difference of
    efficiency with its paired 95 % CI, the efficiency ratio with a paired bootstrap CI,
    and the paired t-test (p, JZS BF10). None when they share no trial."""
    x, y = _paired(rows, a, b)
    if x.size == 0:
        return None
    d = x - y
    m, lo, hi = mean_ci(d)
    out: dict[str, Any] = {
        "a": list(a), "b": list(b), "pairs": int(x.size),
        "diff_mean": m, "diff_ci95": [lo, hi],
        "a_better": int(np.sum(d > 0)), "b_better": int(np.sum(d < 0)), "ties": int(np.sum(d == 0)),
    }
    r, rlo, rhi = ratio_ci(x, y)
    out.update(ratio=r, ratio_ci95=[rlo, rhi])
    if x.size >= 3 and np.std(d) > 0:
        t = ttest(x, y, paired=True)
        out.update(t=t["t"], p=t["p"], bf10=t["bf10"], bf_method=t["method"], bf_prior=t["prior"], bf_design=t["design"])
    return out


def _bic(formula: str, data: Any) -> float:
    import statsmodels.formula.api as smf

    return float(smf.ols(formula, data=data).fit().bic)


def jzs_two_way(y: Sequence[float], factors: dict[str, Sequence[object]], names: tuple[str, str],
                random: Sequence[str] = (), iterations: int = 20000, seed: int = 0) -> dict[str, dict[str, float]]:
    """anovaBF on a 2-factor design: log10 BF10 and proportional error of each main effect
    (model with it alone vs the random-only model) and of the interaction (full vs additive)."""
    m = bayes.anova_bf(y, factors, list(names), random, iterations=iterations, seed=seed)
    extra = [f" + {r}" for r in random]
    key = lambda terms: " + ".join(terms) + "".join(extra)  # noqa: E731
    a, b = names
    eff = {a: m[key([a])], b: m[key([b])], "interaction": bayes.ratio(m[key([a, b, f"{a}:{b}"])], m[key([a, b])])}
    return {"log10_bf10": {k: v.log_bf / math.log(10) for k, v in eff.items()},
            "bf_error": {k: v.error for k, v in eff.items()}, "integration": {k: v.method for k, v in eff.items()}}


def _bfs(log10: dict[str, float]) -> dict[str, float]:
    return {k: math.exp(min(700.0, v * math.log(10))) for k, v in log10.items()}


def bayes_anova(rows: Sequence[dict], rules: tuple[str, str], sources: tuple[str, str] = ("planner", "expert"),
                design: str = "independent", method: str = "jzs", iterations: int = 20000, seed: int = 0) -> dict[str, Any] | None:
    """The 2 x 2 Bayesian ANOVA of efficiency (see the module docstring). ``rules`` and
    ``sources`` pick the two levels of each factor; ``method`` "jzs" or "bic"."""
    import pandas as pd

    _check_method(method)
    if design not in EXPERIMENT_DESIGNS:
        raise ValueError(f"design must be 'independent' or 'paired', got {design!r}")
    keep = [r for r in rows if r["rule"] in rules and r["source"] in sources]
    if len({(r["rule"], r["source"]) for r in keep}) < 4:
        return None
    df = pd.DataFrame(
        {"eff": [r["efficiency"] for r in keep], "rule": [r["rule"] for r in keep], "source": [r["source"] for r in keep],
         # a library is one source's draw for one seed (the sources' libraries are independent); a block one of its points
         "library": [f"{r['source']}:{r['seed']}" for r in keep],
         "block": [f"{r['source']}:{r['seed']}:{r['initial_point']}" for r in keep]}
    )
    if not np.ptp(df["eff"].to_numpy(dtype=float)) > 0:  # all alike (one trial per cell, all at the cap): no Bayes factor
        return None
    out: dict[str, Any] = {"design": design, "design_label": EXPERIMENT_DESIGNS[design],
                           "levels": {"rule": list(rules), "source": list(sources)}, "n": len(df), "paper_bf10": PAPER_BF10}
    if method == "jzs":
        random = ["block", "library"] if design == "paired" else []
        res = jzs_two_way(df["eff"].to_numpy(), {c: list(df[c]) for c in ("rule", "source", "block", "library")}, ("rule", "source"),
                          random, iterations, seed)
        out.update(method=JZS_METHOD, prior=JZS_PRIOR, **res, bf10=_bfs(res["log10_bf10"]),
                   iterations=iterations, seed=seed)
        return out
    if design == "paired":
        # Fixed blocks nested in the source span it: the source term is the blocks' own
        # (not estimable, NaN) and is left out of the models that would repeat it.
        # The interaction as its one contrast column (patsy's C(rule):C(source) without the
        # source's main effect would add dummies the blocks already span).
        df["ix"] = [float(r == rules[0] and s == sources[0]) for r, s in zip(df["rule"], df["source"])]
        b0 = _bic("eff ~ C(block)", df)
        b_add = _bic("eff ~ C(rule) + C(block)", df)
        log10 = {"rule": (b0 - b_add) / 2 / math.log(10), "source": math.nan,
                 "interaction": (b_add - _bic("eff ~ C(rule) + ix + C(block)", df)) / 2 / math.log(10)}
    else:
        b0 = _bic("eff ~ 1", df)
        b_add = _bic("eff ~ C(rule) + C(source)", df)
        log10 = {"rule": (b0 - _bic("eff ~ C(rule)", df)) / 2 / math.log(10), "source": (b0 - _bic("eff ~ C(source)", df)) / 2 / math.log(10),
                 "interaction": (b_add - _bic("eff ~ C(rule) * C(source)", df)) / 2 / math.log(10)}
    out.update(method=BIC_METHOD, prior="unit information (BIC)", log10_bf10=log10, bf10=_bfs(log10))
    return out


DROP_DEFINITIONS = {
    "of_expert": "(planner - expert) / expert: ours, the reading under which the paper's 200 % is possible",
    "of_planner": "(planner - expert) / planner: a decrease from planner to expert as the paper words it, "
                  "relative to where it starts (at most 100 %)",
}


def drop_percent(rows: Sequence[dict], relative_to: str = "expert") -> dict[str, float]:
    """Per rule, the "decrease from planner to expert" in %: (planner - expert) / expert
    (``relative_to="expert"``, ours) or / planner (``"planner"``, see ``DROP_DEFINITIONS``)."""
    if relative_to not in ("expert", "planner"):
        raise ValueError(f"relative_to must be 'expert' or 'planner', got {relative_to!r}")
    eff = {k: float(np.mean([t["efficiency"] for t in ts])) for k, ts in _groups(rows).items()}
    out = {}
    for rule in sorted({r for r, _ in eff}):
        p, e = eff.get((rule, "planner")), eff.get((rule, "expert"))
        base = e if relative_to == "expert" else p
        if p is not None and e is not None and base is not None and base > 0:
            out[rule] = (p - e) / base * 100.0
    return out


def analyse(rows: Sequence[dict], cap: int, bf_method: str = "jzs") -> dict[str, Any]:
    """Everything the experiment reports: cells, entropy/heuristic ratios per source and
    heuristic reading, all paired rule comparisons per source, the Bayesian ANOVAs."""
    cells = cell_summary(rows, cap)
    rules = sorted({r["rule"] for r in rows})
    sources = sorted({r["source"] for r in rows})
    comparisons = []
    for source in sources:
        for i, a in enumerate(rules):
            for b in rules[i + 1 :]:
                c = paired_comparison(rows, (a, source), (b, source))
                if c is not None:
                    comparisons.append(c)
    ratios = {}
    heuristics = [r for r in rules if r.startswith("heuristic")]
    # The default entropy reading and any other (``entropy-paper``, ...) each against every heuristic reading.
    entropies = [r for r in rules if r == "entropy" or r.startswith("entropy-")]
    for source in sources:
        for e in entropies:
            for h in heuristics:
                c = paired_comparison(rows, (e, source), (h, source))
                if c is not None:
                    key = f"{source}/{h}" if e == "entropy" else f"{source}/{h}/{e}"
                    ratios[key] = {"entropy": e, "heuristic": h, "source": source, "ratio": c["ratio"],
                                   "ratio_ci95": c["ratio_ci95"], "pairs": c["pairs"], "bf10": c.get("bf10"),
                                   "paper": PAPER_RATIO, "libraries": library_comparison(rows, (e, source), (h, source))}
    # The demo source with the library as the replicate: planner / expert efficiency per rule.
    # A seed's planner and expert libraries are independent draws: not paired by seed.
    source_ratio = {}
    if {"planner", "expert"} <= set(sources):
        for rule in rules:
            c = independent_comparison(rows, (rule, "planner"), (rule, "expert"))
            if c is not None:
                source_ratio[rule] = c
    anovas = []
    if entropies and {"planner", "expert"} <= set(sources):
        for e in entropies:
            for h in heuristics:
                for design in ("independent", "paired"):
                    a = bayes_anova(rows, (e, h), design=design, method=bf_method)
                    if a is not None:
                        anovas.append(a)
    return {
        "cells": cells, "comparisons": comparisons, "entropy_over_heuristic": ratios,
        "planner_to_expert_drop_percent": drop_percent(rows),
        "planner_to_expert_drop_percent_of_planner": drop_percent(rows, "planner"), "drop_definitions": DROP_DEFINITIONS,
        "paper_drop_percent": PAPER_DROP_PERCENT,
        "planner_over_expert_by_library": source_ratio,
        "bayes_anova": anovas,
    }


# ---------------------------------------------------------------------- the user study (paper IV-D)
#
# Rows are one per participant x phase (training trials averaged first), dicts with at
# least ``participant``, ``group``, ``phase`` and the metric. Bayes factors:
# * the training effect and the display effect of the 2 (phase: baseline, retention;
#   within) x 2 (group; between) mixed design, as the paper's Bayesian mixed ANOVA: JZS
#   (the default) is BayesFactor's ``anovaBF(y ~ phase * group + participant,
#   whichRandom = "participant")``, every model against the participants-only model:
#   training = phase, display = group, interaction = full vs additive. The BIC option
#   (``method="bic"``) splits the design into its within part (phase, participants as
#   fixed blocks) and its between part (group, on participant means; the interaction on
#   participant changes), each through statsmodels OLS: it inflates the training BF.
# * transfer efficiency heatmap vs single, SUS against the benchmark 68, raw TLX retention
#   vs baseline: JZS t-tests (independent, one-sample, paired; r = sqrt(2)/2, as JASP).

PAPER_STUDY = {
    "efficiency_change_percent": {("heatmap", "retention"): 140.0, ("single", "retention"): 164.0,
                                  ("heatmap", "transfer"): 146.0, ("single", "transfer"): 198.0},
    "bf10_training": 1387.16,
    "bf10_display": 0.4,
    "bf10_transfer_display": 0.60,
    "sus_mean": {"heatmap": 75.21, "single": 62.71},
    "sus_ci95": {"heatmap": (64.99, 85.42), "single": (55.89, 69.53)},
    "sus_bf10_vs_68": {"heatmap": 0.75, "single": 0.89},
    "median_demos": {("heatmap", "baseline"): 6, ("single", "baseline"): 7, ("heatmap", "retention"): 4,
                     ("single", "retention"): 4, ("heatmap", "transfer"): 4, ("single", "transfer"): 4},
}


def _bf_from_bic(b_without: float, b_with: float) -> tuple[float, float]:
    """(BF10, log10 BF10) of the model with the effect over the one without."""
    log10 = (b_without - b_with) / 2 / math.log(10)
    return math.exp(min(700.0, (b_without - b_with) / 2)), log10


def group_phase_summary(rows: Sequence[dict], metrics: Sequence[str]) -> list[dict[str, Any]]:
    """Per group x phase: n, and per metric the mean with its 95 % t-interval and the median."""
    cells: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        cells.setdefault((r["group"], r["phase"]), []).append(r)
    out = []
    for (group, phase), rs in cells.items():
        entry: dict[str, Any] = {"group": group, "phase": phase, "n": len(rs)}
        for m in metrics:
            x = [float(r[m]) for r in rs]
            mean, lo, hi = mean_ci(x)
            entry[m] = {"mean": mean, "ci95": [lo, hi], "median": float(np.median(x))}
        out.append(entry)
    return out


def change_from_baseline(rows: Sequence[dict], metric: str, phase: str, group: str,
                         baseline: str = "baseline", seed: int = 0) -> dict[str, Any] | None:
    """The change of ``metric`` from ``baseline`` to ``phase`` in ``group``: the paper's
    percent change of the group means, (mean_phase - mean_baseline) / mean_baseline x
    100, with a 95 % bootstrap CI over participants (percentile, 4000 resamples), and
    the mean of the per-participant differences with its t-interval. None without pairs."""
    by = {(r["participant"], r["phase"]): float(r[metric]) for r in rows if r["group"] == group}
    pids = sorted({p for p, ph in by if ph == baseline} & {p for p, ph in by if ph == phase})
    if not pids:
        return None
    b = np.array([by[(p, baseline)] for p in pids])
    a = np.array([by[(p, phase)] for p in pids])
    pct = float((a.mean() - b.mean()) / b.mean() * 100.0) if b.mean() != 0 else float("nan")
    lo = hi = math.nan  # no interval from fewer than 3 participants
    if len(pids) >= 3:
        rng = np.random.default_rng(seed)
        idx = rng.integers(0, len(pids), size=(4000, len(pids)))
        bm, am = b[idx].mean(axis=1), a[idx].mean(axis=1)
        ok = bm != 0
        boot = (am[ok] - bm[ok]) / bm[ok] * 100.0
        lo, hi = (float(v) for v in np.percentile(boot, [2.5, 97.5]))
    d, dlo, dhi = mean_ci(a - b)
    return {"group": group, "phase": phase, "metric": metric, "n": len(pids), "percent": pct, "percent_ci95": [lo, hi],
            "diff_mean": d, "diff_ci95": [dlo, dhi], "baseline_mean": float(b.mean()), "phase_mean": float(a.mean())}


MIXED_DESIGN = "2 x 2 mixed: phase within, group between, participant random"


def mixed_design_gap(rows: Sequence[dict], phases: tuple[str, str] = ("baseline", "retention")) -> str | None:
    """Why ``mixed_bayes_anova`` gives no result for these rows (None when it gives one)."""
    by = {(r["participant"], r["phase"]): r for r in rows if r["phase"] in phases}
    pids = sorted({p for p, _ in by if all((p, ph) in by for ph in phases)})
    groups = sorted({by[(p, phases[0])]["group"] for p in pids})
    if len(pids) < 4:
        return f"needs >= 4 participants with both {phases[0]} and {phases[1]}, has {len(pids)}"
    if len(groups) != 2:
        return f"needs 2 groups with both {phases[0]} and {phases[1]}, has {len(groups)} ({', '.join(groups) or 'none'})"
    return None


def ttest_gap(x: Sequence[float], y: Sequence[float] | None = None, paired: bool = False) -> str | None:
    """Why the ``bf_ttest_*`` functions give no result (None when they give one)."""
    a = np.asarray(x, dtype=float)
    if paired:
        b = np.asarray(y, dtype=float)
        if a.size < 3:
            return f"needs >= 3 pairs, has {a.size}"
        return "no variance in the differences" if np.std(a - b) == 0 else None
    if y is None:
        if a.size < 2:
            return f"needs >= 2 values, has {a.size}"
        return "no variance" if np.std(a) == 0 else None
    b = np.asarray(y, dtype=float)
    if a.size < 2 or b.size < 2:
        return f"needs >= 2 per group, has {a.size} and {b.size}"
    return "no variance" if np.std(np.concatenate([a, b])) == 0 else None


def mixed_bayes_anova(rows: Sequence[dict], metric: str = "efficiency",
                      phases: tuple[str, str] = ("baseline", "retention"), method: str = "jzs",
                      iterations: int = 20000, seed: int = 0) -> dict[str, Any] | None:
    """BF10 of the training (phase), the display (group) and their interaction in the
    2 x 2 mixed design (see the comment above ``PAPER_STUDY``). None when a cell is empty."""
    import pandas as pd

    _check_method(method)
    keep = [r for r in rows if r["phase"] in phases]
    by = {(r["participant"], r["phase"]): r for r in keep}
    pids = sorted({p for p, _ in by if all((p, ph) in by for ph in phases)})
    groups = sorted({by[(p, phases[0])]["group"] for p in pids})
    if len(pids) < 4 or len(groups) != 2:
        return None
    out: dict[str, Any] = {"metric": metric, "phases": list(phases), "participants": len(pids), "groups": groups,
                           "design_label": MIXED_DESIGN}
    if method == "jzs":
        y = [float(by[(p, ph)][metric]) for p in pids for ph in phases]
        factors = {"phase": [ph for _ in pids for ph in phases], "group": [by[(p, phases[0])]["group"] for p in pids for _ in phases],
                   "participant": [p for p in pids for _ in phases]}
        res = jzs_two_way(y, factors, ("phase", "group"), ["participant"], iterations, seed)
        ren = {"phase": "training", "group": "display", "interaction": "interaction"}
        res = {k: {ren[e]: v for e, v in d.items()} for k, d in res.items()}
        out.update(method=JZS_METHOD, prior=JZS_PRIOR, **res, bf10=_bfs(res["log10_bf10"]), iterations=iterations, seed=seed)
        return out
    long = pd.DataFrame([{"y": float(by[(p, ph)][metric]), "participant": p, "phase": ph} for p in pids for ph in phases])
    b_block = _bic("y ~ C(participant)", long)
    b_phase = _bic("y ~ C(participant) + C(phase)", long)
    wide = pd.DataFrame([{"participant": p, "group": by[(p, phases[0])]["group"],
                          "mean": np.mean([float(by[(p, ph)][metric]) for ph in phases]),
                          "change": float(by[(p, phases[1])][metric]) - float(by[(p, phases[0])][metric])} for p in pids])
    training, training_log = _bf_from_bic(b_block, b_phase)
    display, display_log = _bf_from_bic(_bic("mean ~ 1", wide), _bic("mean ~ C(group)", wide))
    inter, inter_log = _bf_from_bic(_bic("change ~ 1", wide), _bic("change ~ C(group)", wide))
    out.update(method=BIC_METHOD + "; phase within participants (participants as fixed blocks), "
               "group between (on participant means), interaction on participant changes",
               prior="unit information (BIC)",
               bf10={"training": training, "display": display, "interaction": inter},
               log10_bf10={"training": training_log, "display": display_log, "interaction": inter_log})
    return out


def bf_ttest_independent(x: Sequence[float], y: Sequence[float]) -> dict[str, Any] | None:
    """Independent-samples t-test with its JZS BF10 (None under 2 per sample or without variance)."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if a.size < 2 or b.size < 2 or np.std(np.concatenate([a, b])) == 0:
        return None
    return {**ttest(a, b), "n": [int(a.size), int(b.size)]}


def bf_ttest_one_sample(x: Sequence[float], mu: float) -> dict[str, Any] | None:
    """One-sample t-test against ``mu`` with its JZS BF10."""
    a = np.asarray(x, dtype=float)
    if a.size < 2 or np.std(a) == 0:
        return None
    return {**ttest(a, mu=mu), "n": int(a.size), "mu": mu}


def bf_ttest_paired(x: Sequence[float], y: Sequence[float]) -> dict[str, Any] | None:
    """Paired t-test with its JZS BF10 (x and y in the same participant order)."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if a.size < 3 or np.std(a - b) == 0:
        return None
    return {**ttest(a, b, paired=True), "n": int(a.size)}
