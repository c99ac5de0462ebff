"""``lfdlog experiment``: the paper's simulation experiment (``lfdlog.experiment``):
tasks x learners x seeds x guidance rules x demo sources x initial points, analysed by
``learner.analysis`` (cells with CIs, paired comparisons, the 2 x 2 Bayesian ANOVA) per
task and learner. The JSON's ``tasks`` are keyed by the task's name, or, when several
learner families run (``--learner tpgmm,promp``), by ``task/learner``; each names both."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from .options import (
    add_cache,
    add_demo_source,
    add_guidance,
    add_learner,
    cache_from_args,
    describe_learner,
    library_settings,
    positive_int,
    rule_labels_list,
    seeds_list,
    settings_from_args,
    sources_list,
)
from ..errors import InvalidInputError
from ..output import refuse_existing, staged_new, write_new_text


def register(sub: argparse._SubParsersAction) -> None:
    from learner.tasks import TASKS

    p = sub.add_parser("experiment", help="the paper's simulation experiment: guidance rules x demo sources x seeds")
    p.add_argument("--task", default="maze", help=f"built-in task ({', '.join(TASKS)}) or a .json/.toml task file")
    p.add_argument("--tasks", default=None, help="comma-separated tasks run one after the other (a difficulty sweep)")
    p.add_argument("--rules", type=rule_labels_list, default=["entropy", "heuristic", "heuristic-radius"],
                   help="comma-separated rules, or a rule with a reading: heuristic-ring, heuristic-radius, lookahead-planner "
                        "(default entropy,heuristic,heuristic-radius)")
    p.add_argument("--sources", type=sources_list, default=["planner", "expert"], help="comma-separated demo sources (default planner,expert)")
    p.add_argument("--seeds", type=seeds_list, default=[0, 1, 2],
                   help="comma-separated seeds, each an independent pair of demo libraries (default 0,1,2)")
    p.add_argument("--points", type=positive_int, default=None, help="N initial points spread over the grid (default: all)")
    p.add_argument("--max-demos", type=positive_int, default=20, help="cap on demos per trial (default 20)")
    add_guidance(p, rule=False)
    add_learner(p, many_families=True)
    add_demo_source(p)
    p.add_argument("--jobs", type=positive_int, default=2, help="worker processes (default 2)")
    add_cache(p)
    p.add_argument("--json", default=None, help="write the trials and the analysis as JSON here (a new file)")
    p.add_argument("--plot", default=None, help="write a PNG of the demos-to-90 %% distributions and efficiencies here (a new file)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--bayes", choices=("jzs", "bic"), default="jzs",
                   help="ANOVA Bayes factors: jzs (BayesFactor's default priors, default) or bic (the BIC approximation)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from learner.analysis import analyse
    from learner.trials import initial_points, trials_as_dicts

    from ..demo_cache import load_library
    from ..experiment import libraries_for, run_experiment
    from ..task_files import task_by_name

    s = settings_from_args(args)
    tasks = [task_by_name(name) for name in args.tasks.split(",")] if args.tasks else [s.task]
    families = args.families or [s.learner.family]
    try:
        learners = {f: s.learner.replace(family=f) for f in families}
    except ValueError as exc:
        raise InvalidInputError(f"--learner: {exc}") from None
    from learner.assessment import check_for_task

    for task in tasks:
        for lrn in learners.values():
            try:
                check_for_task(lrn, task)
            except ValueError as exc:
                raise InvalidInputError(f"task {task.name!r}: {exc}") from None
    cache = cache_from_args(args)
    for out in (args.json, args.plot):
        if out:
            refuse_existing(out)  # before hours of work, not after
    if args.plot:
        from ..plots import figure_format

        try:
            plot_format = figure_format(args.plot)  # its temporary name has no suffix to tell
        except ValueError as exc:
            raise InvalidInputError(f"--plot {exc}") from None
    if args.json and args.plot and Path(args.json).resolve() == Path(args.plot).resolve():
        raise InvalidInputError(f"--json and --plot name the same file ({args.json}): give each its own")
    report: dict = {
        "settings": {
            "tasks": [t.name for t in tasks], "rules": args.rules, "sources": args.sources, "seeds": args.seeds,
            "max_demos": args.max_demos, "points": args.points, "learners": families,
            # the first family's settings (what one learner ran with), and each family's
            "learner": learners[families[0]].model_dump(mode="json"),
            "learner_by_family": {f: lrn.model_dump(mode="json") for f, lrn in learners.items()},
            "guidance": s.guidance.model_dump(mode="json"),
            "demo_source": {"timing": args.timing, "expert_style": args.expert_style},
        },
        "tasks": {},
    }
    t_all = time.perf_counter()
    for task, family in [(t, f) for t in tasks for f in families]:
        learner = learners[family]
        name = task.name if len(families) == 1 else f"{task.name}/{family}"
        points = initial_points(task, args.points)
        rows: list[dict] = []
        total = len(args.rules) * len(args.sources) * len(points) * len(args.seeds)
        t0 = time.perf_counter()
        with tqdm(total=total, desc=f"{name} trials", unit="trial", disable=args.quiet) as bar:
            say = (lambda _m: None) if args.quiet else bar.write

            def load(task, settings, say=say):
                t = time.perf_counter()
                library = load_library(task, settings, cache)
                say(f"demo library {settings.source} seed {settings.seed}: {task.n_points} demos in {time.perf_counter() - t:.1f} s")
                return library

            for seed in args.seeds:
                libs = libraries_for(task, args.sources, args.rules, s.guidance, seed, load,
                                     lambda source, sd: library_settings(args, source, sd))
                trials = run_experiment(
                    task, libs, args.rules, args.sources, points, learner, s.guidance, args.max_demos, seed,
                    progress=lambda _t: bar.update(1), jobs=args.jobs,
                )
                rows += [{**row, "task": task.name, "learner": family} for row in trials_as_dicts(trials)]
        result = analyse(rows, args.max_demos, bf_method=args.bayes)
        result.update(elapsed_s=time.perf_counter() - t0, points=points)
        report["tasks"][name] = {"task": task.name, "learner": family, "trials": rows, "analysis": result}
        print_analysis(name, result, len(points), args.seeds, args.max_demos)
        print(f"learner: {describe_learner(learner)}")
    report["elapsed_s"] = time.perf_counter() - t_all
    if args.json:
        write_new_text(args.json, json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        from ..plots import plot_demos_to_90

        with staged_new(args.plot) as tmp:
            plot_demos_to_90({name: r["analysis"] for name, r in report["tasks"].items()}, tmp, args.max_demos, plot_format)
        print(f"wrote {args.plot}")
    return 0


def _bf(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def describe_by_library(r: dict) -> str:
    """One line: the ratio with the library as the replicate (``learner.replicates``)."""
    lo, hi = r["ci95"]
    if r.get("design") == "independent":  # planner / expert: two independent groups of libraries
        na, nb = r["libraries_a"], r["libraries_b"]
        ci = f"two-stage bootstrap 95% CI {lo:.2f}, {hi:.2f}, per group" if lo == lo else "no CI from fewer than 3 libraries a group"
        bf = (f"; BF10 {_bf(r['library_bf10'])} (JZS two-sample t-test over the libraries' means, r = 0.707)"
              if "library_bf10" in r else "")
        means = " ".join(f"{v:.3f}" for v in r["library_means_a"]) + " vs " + " ".join(f"{v:.3f}" for v in r["library_means_b"])
        return f"over {na} + {nb} independent libraries: {r['ratio']:.2f} [{ci}]; library means {means}{bf}"
    n = r["libraries"]
    libs = f"{n} librar{'y' if n == 1 else 'ies'}"
    ci = f"two-stage bootstrap 95% CI {lo:.2f}, {hi:.2f}" if lo == lo else f"no CI from {libs} (fewer than 3)"
    bf = (f"; BF10 {_bf(r['library_bf10'])} (JZS paired t-test over the {r['libraries']} libraries' means, r = 0.707)"
          if "library_bf10" in r else "")
    per = " ".join(f"{v:.2f}" for v in r["per_library"])
    return f"over {libs}: {r['ratio']:.2f} [{ci}]; per library {per}{bf}"


def print_analysis(task: str, result: dict, n_points: int, seeds: list[int], cap: int) -> None:
    """The analysis of one task as text: a row per rule x source, the entropy/heuristic
    ratios with paired CIs, the planner-to-expert changes, the Bayes factors."""
    from learner.analysis import NO_CI

    print(f"\n== task {task!r}: {n_points} initial points x {len(seeds)} seeds {seeds}, cap {cap} demos ({result['elapsed_s']:.1f} s)")
    print(f"{'rule':<27} {'source':<8} {'efficiency [95% CI]':<24} {'demos':>6} {'median':>6} {'cap hit':>8}  demos-to-90 % counts")
    for c in result["cells"]:
        lo, hi = c["efficiency_ci95"]
        ci = f"[{lo:.3f}, {hi:.3f}]" if lo == lo else f"({NO_CI})"  # NaN: fewer than 3 trials
        label = c["rule"] + (" (oracle)" if c["oracle"] else "")
        counts = " ".join(f"{k}:{v}" for k, v in c["demos_to_90_counts"].items())
        median = c["demos_to_90_median"]
        print(f"{label:<27} {c['source']:<8} {c['efficiency_mean']:.3f} {ci:<19} "
              f"{c['n_demos_mean']:6.2f} {median if median is not None else float('nan'):6.1f} {c['cap_hit_rate']:8.1%}  {counts}")
    for key, r in result["entropy_over_heuristic"].items():
        source, rule = key.split("/")[:2]
        entropy = r.get("entropy", "entropy")
        lo, hi = r["ratio_ci95"]
        ci = f"paired 95% CI {lo:.2f}, {hi:.2f}" if lo == lo else "no CI from fewer than 3 pairs"  # NaN: none
        print(f"{entropy} / {rule} efficiency, {source} demos: {r['ratio']:.2f} [{ci}], "
              f"BF10 {_bf(r.get('bf10'))} (JZS paired t-test, r = 0.707; {r['pairs']} pairs, pooled over libraries; paper 3.1)")
        if r.get("libraries"):
            print("  " + describe_by_library(r["libraries"]))
    for rule, r in result.get("planner_over_expert_by_library", {}).items():
        print(f"{rule}: planner / expert efficiency " + describe_by_library(r))
    of_planner = result.get("planner_to_expert_drop_percent_of_planner", {})
    for rule, drop in result["planner_to_expert_drop_percent"].items():
        paper = result["paper_drop_percent"].get(rule)
        other = of_planner.get(rule)
        print(f"{rule}: planner -> expert efficiency drop (planner - expert) / expert = {drop:+.1f} %"
              + (f", (planner - expert) / planner = {other:+.1f} %" if other is not None else "")
              + (f" (paper {paper:+.1f} %, definition not stated)" if paper is not None else ""))
    for a in result["bayes_anova"]:
        bf = a["bf10"]
        err = a.get("bf_error")
        mc = f"; MC error {max(err.values()):.1%}" if err else ""
        print(f"2x2 Bayesian ANOVA ({a['levels']['rule'][0]} vs {a['levels']['rule'][1]} x planner vs expert; "
              f"{a['design_label']}): BF10 rule {bf['rule']:.3g}, source {bf['source']:.3g}, interaction {bf['interaction']:.3g} "
              f"(paper 7.43e15, 2.82e13, 184) [{a['method']}; {a['prior']}{mc}]")
