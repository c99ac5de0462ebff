"""``lfdlog demo``, ``teach`` and ``experiment``: the learner without a recording."""

from __future__ import annotations

import argparse
import time

import numpy as np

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


def _libraries(task, sources, seed: int, cache: str | None, log=print):
    from learner.demos import DemoLibrary, LibrarySettings

    libs = {}
    for source in sources:
        t0 = time.perf_counter()
        libs[source] = DemoLibrary.build(task, LibrarySettings(source=source, seed=seed), cache_dir=cache)
        log(f"demo library {source}: {task.n_points} demos ready in {time.perf_counter() - t0:.1f} s")
    return libs


def _cmd_experiment(args: argparse.Namespace) -> int:
    """The paper's simulation experiment: rules x sources x initial points."""
    import json

    from tqdm import tqdm

    from learner.demos import SOURCES
    from learner.entropy import EntropyWeights
    from learner.experiment import initial_points, run_experiment, summarise, trials_as_dicts
    from learner.guidance import check_rule
    from learner.loop import GuidanceSettings, LearnerSettings

    task = _task(args.task)
    rules = [check_rule(r) for r in args.rules.split(",")]
    sources = args.sources.split(",")
    for s in sources:
        if s not in SOURCES:
            raise ValueError(f"unknown demo source {s!r}: choose from {', '.join(SOURCES)}")
    learner = LearnerSettings(k_range=args.k_range, reg=args.reg)
    guidance = GuidanceSettings(weights=EntropyWeights.parse(args.weights), formula=args.formula)
    points = initial_points(task, args.points)
    libs = _libraries(task, sources, args.seed, args.cache)
    total = len(rules) * len(sources) * len(points)
    t0 = time.perf_counter()
    with tqdm(total=total, desc="trials", unit="trial", disable=args.quiet) as bar:
        trials = run_experiment(
            task, libs, rules, sources, points, learner, guidance, args.max_demos, args.seed,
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
                "weights": list(EntropyWeights.parse(args.weights).as_tuple()), "formula": args.formula,
                "k_range": list(args.k_range), "reg": args.reg,
            },
            "elapsed_s": elapsed,
            "trials": trials_as_dicts(trials),
            "summary": summary,
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
        print(f"wrote {args.json}")
    if args.plot:
        from .plots import plot_experiment

        plot_experiment(summary, args.plot, title=f"{task.name}: mean efficiency, 95 % CI ({len(points)} initial points)")
        print(f"wrote {args.plot}")
    return 0


def _grid_text(task, success, entropy, demonstrated, suggestion) -> list[str]:
    """The test grid as text, far row first (as the teacher sees the start zone):
    'o' success, 'x' failure, uppercase where a demo was given, '*' the suggestion;
    and the entropy heatmap in shades of ' .:-=+#'."""
    rows, cols = task.grid_shape
    shades = " .:-=+#"
    top = float(np.max(entropy)) or 1.0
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
    from learner.experiment import PROXY
    from learner.guidance import check_rule
    from learner.loop import GuidanceSettings, LearnerSettings, update

    task = _task(args.task)
    rule = check_rule(args.rule)
    if not 0 <= args.start < task.n_points:
        raise ValueError(f"--start must be a grid index 0..{task.n_points - 1}, got {args.start}")
    sources = [args.source] + ([PROXY] if rule == "lookahead" and args.source != PROXY else [])
    libs = _libraries(task, sources, args.seed, args.cache)
    lib = libs[args.source]
    learner = LearnerSettings(k_range=args.k_range, reg=args.reg)
    guidance = GuidanceSettings(weights=EntropyWeights.parse(args.weights), formula=args.formula, rule=rule)
    starts, goals = task.situations()
    rng = np.random.default_rng(args.seed)
    print(f"task {task.name!r}: {task.n_points} test points ({task.grid_shape[0]} x {task.grid_shape[1]}), "
          f"{args.source} demos, rule {rule}, entropy formula {args.formula}, weights {args.weights}")
    points = [args.start]
    while True:
        data = [lib.learning_data(i) for i in points]

        proxy = libs[PROXY if PROXY in libs else args.source]
        u = update(task, data, starts[points], goals[points], points, learner, guidance, rng, proxy)
        ev = u.evaluation
        n = len(points)
        done = ev.reached or n >= args.max_demos
        print(f"\ndemo {n} from point {points[-1]}: K={u.model.n_components} by BIC, "
              f"efficacy {ev.efficacy:.2f} ({int(ev.success.sum())}/{task.n_points}), efficiency {ev.efficiency(n):.3f}, "
              f"max entropy {u.entropy.max():.3f}, update {sum(u.timings.values()) * 1e3:.0f} ms")
        for line in _grid_text(task, ev.success, u.entropy, points, None if done else u.suggestion):
            print(line)
        if done:
            break
        print(f"  next: point {u.suggestion} at {np.round(task.grid_points()[u.suggestion], 3).tolist()} m")
        points.append(int(u.suggestion))
    verdict = "reached" if ev.reached else "did not reach"
    print(f"\n{verdict} the stop criterion (>= 90 % of the grid) with {n} demos: efficacy {ev.efficacy:.2f}, "
          f"efficiency {ev.efficiency(n):.3f}; demos at {points}")
    return 0


