"""``lfdlog demo``, ``teach`` and ``experiment``: the learner without a recording."""

from __future__ import annotations

import argparse
import time

import numpy as np

from learner.entropy import FORMULA_MAX

def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _cmd_demo(args: argparse.Namespace) -> int:
    """Fit a TP-GMM with BIC-chosen K to synthetic reaching demos and report what it did."""
    from learner.synthetic import random_situations, reaching_model, sample_demos
    from learner.tpgmm import select_by_bic

    rng = np.random.default_rng(args.seed)
    t = np.linspace(0.0, 1.0, args.samples)
    truth = reaching_model()
    train = random_situations(args.demos, rng)
    held_out = random_situations(56, rng)
    demos = sample_demos(truth, train, t, noise=args.noise, rng=rng)
    print(
        f"data: {args.demos} synthetic reaching demos x {args.samples} samples, 2 task frames "
        f"(start, rotated target), from a known 4-component TP-GMM + {args.noise * 1000:.1f} mm smooth noise"
    )

    t0 = time.perf_counter()
    model, scores = select_by_bic(demos, train, range(1, args.kmax + 1), reg=args.reg)
    fit_ms = (time.perf_counter() - t0) * 1e3
    print(f"BIC over K = 1..{args.kmax} ({fit_ms:.1f} ms for all fits):")
    for k, b in scores.items():
        mark = "  <- chosen" if k == model.n_components else ""
        print(f"  K={k}: BIC {b:12.1f}{mark}")
    print(f"chosen model: K={model.n_components}, {model.n_iter_} EM steps, converged={model.converged_}")

    for method in ("gmr_then_product", "product_then_gmr"):
        t0 = time.perf_counter()
        mean, _ = model.reproduce_batch(t, held_out, method=method)
        repro_ms = (time.perf_counter() - t0) * 1e3
        ref, _ = truth.reproduce_batch(t, held_out, method=method)
        err = np.linalg.norm(mean - ref, axis=-1) * 100.0
        print(
            f"{method}: 56 held-out situations in {repro_ms:.1f} ms; distance to the known model's "
            f"reproduction: mean {err.mean():.2f} cm, end point mean {err[:, -1].mean():.2f} cm, max {err.max():.2f} cm"
        )
    return 0


def _task(name: str):
    from learner.task import builtin_task, load_task

    return load_task(name) if name.endswith((".json", ".toml")) else builtin_task(name)


def _k_range(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'first,last' (e.g. 1,8), got {text!r}") from None
    return lo, hi


def _library_settings(source: str, seed: int, args: argparse.Namespace):
    from learner.demos import EXPERT_STYLES, LibrarySettings

    return LibrarySettings(
        source=source, seed=seed, timing=getattr(args, "timing", "trapezoid"),  # type: ignore[arg-type]
        expert=EXPERT_STYLES[getattr(args, "expert_style", "human")],
    )


def _libraries(task, sources, seed: int, cache: str | None, args: argparse.Namespace, proxies=(), log=print):
    """The demo libraries of one seed: one per source, and one per lookahead proxy (the
    same object as a source's library when their settings are equal: then the proxy is
    an oracle and the experiment says so)."""
    from learner.demos import DemoLibrary
    from learner.experiment import PROXY, proxy_key
    from learner.loop import proxy_seed

    libs: dict = {}
    built: dict = {}

    def build(settings):
        if settings not in built:
            t0 = time.perf_counter()
            built[settings] = DemoLibrary.build(task, settings, cache_dir=cache)
            log(f"demo library {settings.source} (seed {settings.seed}, {settings.timing if settings.source == 'planner' else 'expert'}): "
                f"{task.n_points} demos ready in {time.perf_counter() - t0:.1f} s")
        return built[settings]

    for source in sources:
        libs[source] = build(_library_settings(source, seed, args))
    for g in proxies:
        libs[proxy_key(g)] = build(_library_settings(PROXY, proxy_seed(g, seed), args))
    return libs


def _cmd_experiment(args: argparse.Namespace) -> int:
    """The paper's simulation experiment: tasks x seeds x rules x sources x initial points."""
    import json
    from dataclasses import asdict

    from tqdm import tqdm

    from learner.analysis import analyse
    from learner.demos import SOURCES
    from learner.entropy import EntropyWeights
    from learner.experiment import initial_points, run_experiment, trials_as_dicts
    from learner.loop import GuidanceSettings, LearnerSettings, rule_settings

    tasks = [_task(name) for name in args.tasks.split(",")] if args.tasks else [_task(args.task)]
    sources = args.sources.split(",")
    for s in sources:
        if s not in SOURCES:
            raise ValueError(f"unknown demo source {s!r}: choose from {', '.join(SOURCES)}")
    seeds = _seeds(args.seeds)
    learner = LearnerSettings(k_range=args.k_range, reg=args.reg, k_grow=args.k_grow)
    guidance = GuidanceSettings(
        weights=EntropyWeights.parse(args.weights), formula=args.formula, normalisation=args.normalisation,
        heuristic=args.heuristic, proxy=args.proxy,
    )
    rules = args.rules.split(",")
    variants = [rule_settings(r, guidance) for r in rules]
    proxies = [g for g in variants if g.rule == "lookahead"]
    report: dict = {"settings": {
        "tasks": [t.name for t in tasks], "rules": rules, "sources": sources, "seeds": seeds, "max_demos": args.max_demos,
        "learner": asdict(learner), "guidance": {**asdict(guidance), "weights": list(guidance.weights.as_tuple())},
        "timing": args.timing, "expert_style": args.expert_style,
    }, "tasks": {}}
    t_all = time.perf_counter()
    for task in tasks:
        points = initial_points(task, args.points)
        rows: list[dict] = []
        total = len(rules) * len(sources) * len(points) * len(seeds)
        t0 = time.perf_counter()
        with tqdm(total=total, desc=f"{task.name} trials", unit="trial", disable=args.quiet) as bar:
            for seed in seeds:
                libs = _libraries(task, sources, seed, args.cache, args, proxies, log=(lambda m: None) if args.quiet else bar.write)
                trials = run_experiment(
                    task, libs, rules, sources, points, learner, guidance, args.max_demos, seed,
                    progress=lambda _t: bar.update(1), jobs=args.jobs,
                )
                rows += [{**row, "task": task.name} for row in trials_as_dicts(trials)]
        result = analyse(rows, args.max_demos)
        result["elapsed_s"] = time.perf_counter() - t0
        result["points"] = points
        report["tasks"][task.name] = {"trials": rows, "analysis": result}
        _print_analysis(task, result, len(points), seeds, args)
    report["elapsed_s"] = time.perf_counter() - t_all
    if args.json:
        _write_new(args.json, json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        from .plots import plot_demos_to_90

        plot_demos_to_90({name: r["analysis"] for name, r in report["tasks"].items()}, args.plot, args.max_demos)
        print(f"wrote {args.plot}")
    return 0


def _seeds(text: str) -> list[int]:
    from learner.demos import MAX_SEED

    try:
        seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--seeds must be comma-separated whole numbers, got {text!r}") from None
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must be distinct whole numbers 0..{MAX_SEED}, got {text!r}")
    return seeds


def _write_new(path: str, text: str) -> None:
    """Write a new file (never an existing one) through a temporary file and a rename."""
    import os
    from pathlib import Path

    target = Path(path)
    if target.exists():
        raise FileExistsError(f"{target} already exists: choose a new file")
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    try:
        os.link(tmp, target)  # fails if the target appeared meanwhile: never overwrites
    finally:
        tmp.unlink()


def _fmt_bf(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def _print_analysis(task, result: dict, n_points: int, seeds: list[int], args: argparse.Namespace) -> None:
    print(f"\n== task {task.name!r}: {n_points} initial points x {len(seeds)} seeds {seeds}, cap {args.max_demos} demos "
          f"({result['elapsed_s']:.1f} s)")
    print(f"{'rule':<18} {'source':<8} {'efficiency [95% CI]':<24} {'demos':>6} {'median':>6} {'cap hit':>8}  demos-to-90 % counts")
    for c in result["cells"]:
        lo, hi = c["efficiency_ci95"]
        label = c["rule"] + (" (oracle)" if c["oracle"] else "")
        counts = " ".join(f"{k}:{v}" for k, v in c["demos_to_90_counts"].items())
        print(f"{label:<18} {c['source']:<8} {c['efficiency_mean']:.3f} [{lo:.3f}, {hi:.3f}]     "
              f"{c['n_demos_mean']:6.2f} {c['demos_to_90_median'] or float('nan'):6.1f} {c['cap_hit_rate']:8.1%}  {counts}")
    for key, r in result["entropy_over_heuristic"].items():
        lo, hi = r["ratio_ci95"]
        print(f"entropy / {key.split('/')[1]} efficiency, {key.split('/')[0]} demos: {r['ratio']:.2f} "
              f"[paired 95% CI {lo:.2f}, {hi:.2f}], BF10 {_fmt_bf(r.get('bf10'))} ({r['pairs']} pairs; paper 3.1)")
    for rule, drop in result["planner_to_expert_drop_percent"].items():
        print(f"{rule}: planner -> expert efficiency change (planner - expert) / expert = {drop:+.1f} %"
              + (f" (paper {result['paper_drop_percent'][rule]:+.1f} %)" if rule in result["paper_drop_percent"] else ""))
    for a in result["bayes_anova"]:
        bf = a["bf10"]
        print(f"2x2 Bayesian ANOVA ({a['levels']['rule'][0]} vs {a['levels']['rule'][1]} x planner vs expert, {a['design']}): "
              f"BF10 rule {bf['rule']:.3g}, source {bf['source']:.3g}, interaction {bf['interaction']:.3g} "
              f"(paper 7.43e15, 2.82e13, 184)")


def _grid_text(task, success, entropy, demonstrated, suggestion, formula: str = "monotone") -> list[str]:
    """The test grid as text, far row first (as the teacher sees the start zone):
    'o' success, 'x' failure, uppercase where a demo was given, '*' the suggestion;
    and the entropy heatmap in shades of ' .:-=+#' on the formula's absolute scale
    (0 to its largest possible value), not relative to the map's own maximum."""
    rows, cols = task.grid_shape
    shades = " .:-=+#"
    top = FORMULA_MAX[formula]
    lines = []
    for r in reversed(range(rows)):
        cells, heat = [], []
        for c in range(cols):
            i = r * cols + c
            ch = "o" if success[i] else "x"
            if i in demonstrated:
                ch = ch.upper()
            if i == suggestion:
                ch = "*"
            cells.append(ch)
            heat.append(shades[min(len(shades) - 1, int(entropy[i] / top * (len(shades) - 1) + 0.5))])
        lines.append(f"  {' '.join(cells)}    |{''.join(heat)}|")
    return lines


def _cmd_teach(args: argparse.Namespace) -> int:
    """A simulated teacher teaches a task, guided by a rule; every step is printed."""
    from learner.entropy import EntropyWeights
    from learner.experiment import proxy_key
    from learner.guidance import check_rule
    from learner.loop import GuidanceSettings, LearnerSettings, update

    task = _task(args.task)
    rule = check_rule(args.rule)
    if not 0 <= args.start < task.n_points:
        raise ValueError(f"--start must be a grid index 0..{task.n_points - 1}, got {args.start}")
    learner = LearnerSettings(k_range=args.k_range, reg=args.reg)
    guidance = GuidanceSettings(weights=EntropyWeights.parse(args.weights), formula=args.formula, rule=rule)
    libs = _libraries(task, [args.source], args.seed, args.cache, args, [guidance] if rule == "lookahead" else [])
    lib = libs[args.source]
    starts, goals = task.situations()
    rng = np.random.default_rng(args.seed)
    print(f"task {task.name!r}: {task.n_points} test points ({task.grid_shape[0]} x {task.grid_shape[1]}), "
          f"{args.source} demos, rule {rule}, entropy formula {args.formula}, weights {args.weights}")
    points = [args.start]
    while True:
        data = [lib.learning_data(i) for i in points]

        proxy = libs.get(proxy_key(guidance))
        u = update(task, data, starts[points], goals[points], points, learner, guidance, rng, proxy)
        ev = u.evaluation
        n = len(points)
        done = ev.reached or n >= args.max_demos
        print(f"\ndemo {n} from point {points[-1]}: K={u.model.n_components} by BIC, "
              f"efficacy {ev.efficacy:.2f} ({int(ev.success.sum())}/{task.n_points}), efficiency {ev.efficiency(n):.3f}, "
              f"max entropy {u.entropy.max():.3f}, update {sum(u.timings.values()) * 1e3:.0f} ms")
        for line in _grid_text(task, ev.success, u.entropy, points, None if done else u.suggestion, guidance.formula):
            print(line)
        if done:
            break
        print(f"  next: point {u.suggestion} at {np.round(task.grid_points()[u.suggestion], 3).tolist()} m")
        points.append(int(u.suggestion))
    verdict = "reached" if ev.reached else "did not reach"
    print(f"\n{verdict} the stop criterion (>= 90 % of the grid) with {n} demos: efficacy {ev.efficacy:.2f}, "
          f"efficiency {ev.efficiency(n):.3f}; demos at {points}")
    return 0


