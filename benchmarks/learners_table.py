"""Print the task x learner x rule tables (markdown) of an ``lfdlog experiment --json``
file run with several tasks and ``--learner tpgmm,promp`` (issue 24, item 4).

    .venv/bin/python benchmarks/learners_table.py OUT.json [--anova]

(OUT.json or OUT.json.gz; 2026-12-22's run is benchmarks/results/2026-12-22-learners.json.gz.)

Per task/learner block and demo source: each rule's mean efficiency (the paper's
measure: efficacy / demos at the stop), mean demos, the share of trials at the cap, the
mean efficacy after 5 and after 10 demos (a trial that stopped earlier keeps its last
efficacy: what it would have been is not measured) and the mean final efficacy. Then
entropy against each other rule with the library as the replicate
(``learner.replicates.library_comparison``: pooled ratio of efficiencies, two-stage
bootstrap 95 % CI, JZS paired t-test over the libraries' means) and the rules ranked by
mean efficiency. Where every trial of a block stops at the cap, efficiency is final
efficacy / cap: the ratio then compares final efficacies. ``--anova`` adds, per block,
the 2 x 2 JZS ANOVA (entropy vs each rule x planner vs expert) recomputed from the
trials with this version's ``learner.analysis.bayes_anova`` (paired design: the library
and its points as random effects).
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import os
import sys
from collections import defaultdict

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from learner.analysis import bayes_anova  # noqa: E402
from learner.replicates import library_comparison  # noqa: E402


def _bf(x: float | None) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3g}"


def after(curve: list[float], n: int) -> float:
    """Efficacy after n demos (the last one carried when the trial stopped before)."""
    return curve[min(n, len(curve)) - 1]


def block_tables(name: str, block: dict, cap: int) -> list[str]:
    rows = block["trials"]
    rules = list(dict.fromkeys(r["rule"] for r in rows))
    sources = list(dict.fromkeys(r["source"] for r in rows))
    seeds = sorted({r["seed"] for r in rows})
    points = sorted({r["initial_point"] for r in rows})
    out = [f"### {name}: {len(points)} initial points x {len(seeds)} libraries per source, cap {cap} demos", ""]
    ranking: dict[str, list[str]] = {}
    for source in sources:
        cells: dict[str, list[dict]] = defaultdict(list)
        for r in rows:
            if r["source"] == source:
                cells[r["rule"]].append(r)
        out += [f"{source} demos:", "",
                "| rule | efficiency | demos | at cap | efficacy after 5 | after 10 | final efficacy | entropy / rule [95% CI], BF10 over libraries |",
                "|---|---|---|---|---|---|---|---|"]
        for rule in rules:
            c = cells[rule]
            eff = sum(r["efficiency"] for r in c) / len(c)
            demos = sum(r["n_demos"] for r in c) / len(c)
            capped = sum(1 for r in c if not r["reached"] and r["n_demos"] >= cap) / len(c)
            a5 = sum(after(r["efficacy_curve"], 5) for r in c) / len(c)
            a10 = sum(after(r["efficacy_curve"], 10) for r in c) / len(c)
            fin = sum(r["efficacy"] for r in c) / len(c)
            cmp = "" if rule == "entropy" else _versus(rows, rule, source)
            out.append(f"| {rule} | {eff:.3f} | {demos:.2f} | {capped:.0%} | {a5:.3f} | {a10:.3f} | {fin:.3f} | {cmp} |")
        means = {rule: sum(r["efficiency"] for r in cells[rule]) / len(cells[rule]) for rule in rules}
        ranking[source] = _ranked(means)
        out.append("")
    out += ["ranked by mean efficiency (= : equal to 3 decimals; not a test): " + "; ".join(f"{s}: {r}" for s, r in ranking.items()), ""]
    return out


def _ranked(means: dict[str, float]) -> str:
    """'a > b = c': the rules by mean efficiency, equal ones (to 3 decimals) joined by '='."""
    order = sorted(means, key=lambda k: -means[k])
    text = order[0]
    for prev, rule in zip(order, order[1:]):
        text += (" = " if round(means[prev], 3) == round(means[rule], 3) else " > ") + rule
    return text


def _versus(rows: list[dict], rule: str, source: str) -> str:
    r = library_comparison(rows, ("entropy", source), (rule, source))
    if r is None:
        return "no shared points"
    lo, hi = r["ci95"]
    ci = f"[{lo:.2f}, {hi:.2f}]" if lo == lo else "(no CI)"
    return f"{r['ratio']:.2f} {ci}, BF10 {_bf(r.get('library_bf10'))}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("json")
    ap.add_argument("--anova", action="store_true", help="the 2 x 2 JZS ANOVAs too (slow: a minute or more per block)")
    args = ap.parse_args()
    opener = gzip.open if args.json.endswith(".gz") else open
    with opener(args.json, "rt") as fh:
        data = json.load(fh)
    cap = data["settings"]["max_demos"]
    for name, block in data["tasks"].items():
        print("\n".join(block_tables(name, block, cap)))
        if args.anova:
            print("\n".join(anova_lines(block["trials"])) + "\n")


def anova_lines(rows: list[dict]) -> list[str]:
    rules = [r for r in dict.fromkeys(x["rule"] for x in rows) if r != "entropy"]
    out = ["| 2 x 2 JZS ANOVA (paired: library and its points random) | BF10 rule | BF10 source | BF10 interaction |", "|---|---|---|---|"]
    for rule in rules:
        a = bayes_anova(rows, ("entropy", rule), design="paired")
        if a is None:
            out.append(f"| entropy vs {rule} x planner vs expert | - | - | - |")
            continue
        bf = a["bf10"]
        out.append(f"| entropy vs {rule} x planner vs expert | {_bf(bf['rule'])} | {_bf(bf['source'])} | {_bf(bf['interaction'])} |")
    return out


if __name__ == "__main__":
    main()
