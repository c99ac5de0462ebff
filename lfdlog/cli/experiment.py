"""``lfdlog experiment``: the paper's simulation experiment, guidance rules x demo sources
x initial points (``lfdlog.experiment``)."""

from __future__ import annotations

import argparse
import json
import time

from .options import (
    add_cache,
    add_guidance,
    add_learner,
    add_seed,
    add_task,
    cache_from_args,
    positive_int,
    rules_list,
    settings_from_args,
    sources_list,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="the paper's simulation experiment: guidance rules x demo sources")
    add_task(p)
    p.add_argument("--rules", type=rules_list, default=["entropy", "heuristic"], help="comma-separated guidance rules (default entropy,heuristic)")
    p.add_argument("--sources", type=sources_list, default=["planner", "expert"], help="comma-separated demo sources (default planner,expert)")
    p.add_argument("--points", type=positive_int, default=None, help="N initial points spread over the grid (default: all)")
    p.add_argument("--max-demos", type=positive_int, default=20, help="cap on demos per trial (default 20)")
    add_guidance(p, rule=False)
    add_learner(p)
    add_seed(p)
    p.add_argument("--jobs", type=positive_int, default=2, help="worker processes (default 2)")
    add_cache(p)
    p.add_argument("--json", default=None, help="write trials and summary as JSON here (a new file)")
    p.add_argument("--plot", default=None, help="write a PNG of mean efficiency per rule and source here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from learner.experiment import initial_points, summarise, trials_as_dicts

    from ..demo_cache import load_library
    from ..experiment import libraries_for, run_experiment

    s = settings_from_args(args)
    task, rules, sources = s.task, args.rules, args.sources
    points = initial_points(task, args.points)
    cache = cache_from_args(args)

    def load(task, settings):
        t0 = time.perf_counter()
        library = load_library(task, settings, cache)
        print(f"demo library {settings.source}: {task.n_points} demos ready in {time.perf_counter() - t0:.1f} s")
        return library

    libs = libraries_for(task, sources, rules, args.seed, load)
    total = len(rules) * len(sources) * len(points)
    t0 = time.perf_counter()
    with tqdm(total=total, desc="trials", unit="trial", disable=args.quiet) as bar:
        trials = run_experiment(
            task, libs, rules, sources, points, s.learner, s.guidance, args.max_demos, args.seed,
            progress=lambda _t: bar.update(1), jobs=args.jobs,
        )
    elapsed = time.perf_counter() - t0
    summary = summarise(trials)
    print(f"\n{total} trials on task {task.name!r} in {elapsed:.1f} s; {len(points)} initial points, cap {args.max_demos} demos")
    print(f"weights alpha,beta,gamma = {args.weights}, formula {args.formula}, K in {args.k_range[0]}..{args.k_range[1]}, reg {args.reg:g} m^2")
    print(f"{'rule':<12} {'source':<8} {'efficiency [95% CI]':<26} {'demos':>6} {'efficacy':>8} {'reached':>8}")
    for g in summary["groups"]:
        lo, hi = g["efficiency_ci95"]
        print(
            f"{g['rule']:<12} {g['source']:<8} {g['efficiency_mean']:.3f} [{lo:.3f}, {hi:.3f}]{'':<8} "
            f"{g['n_demos_mean']:6.2f} {g['efficacy_mean']:8.3f} {g['reached_share']:8.0%}"
        )
    for source, ratio in summary["entropy_over_heuristic"].items():
        print(f"entropy / heuristic efficiency, {source} demos: {ratio:.2f} ({(ratio - 1) * 100:+.0f} %; paper: about +210 %)")
    for rule, drop in summary["planner_to_expert_drop_percent"].items():
        print(f"{rule}: planner -> expert efficiency change (planner - expert) / expert = {drop:+.1f} %")
    if args.json:
        out = {
            "task": task.name,
            "settings": {
                "rules": rules, "sources": sources, "points": points, "seed": args.seed, "max_demos": args.max_demos,
                "weights": list(s.guidance.weights.as_tuple()), "formula": args.formula,
                "k_range": list(args.k_range), "reg": args.reg,
            },
            "elapsed_s": elapsed,
            "trials": trials_as_dicts(trials),
            "summary": summary,
        }
        with open(args.json, "x", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
        print(f"wrote {args.json}")
    if args.plot:
        from ..plots import plot_experiment

        plot_experiment(summary, args.plot, title=f"{task.name}: mean efficiency, 95 % CI ({len(points)} initial points)")
        print(f"wrote {args.plot}")
    return 0
