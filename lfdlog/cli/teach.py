"""``lfdlog teach``: a simulated teacher teaches a task, guided by a rule; every step is
printed (the session runs over an in-memory log: nothing is recorded)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from .options import add_simulated_teacher, cache_from_args, grid_index, library_settings, settings_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("teach", help="a simulated teacher teaches a task (the maze, the shelf...), guided by a rule (printed step by step)")
    add_simulated_teacher(p)
    p.set_defaults(func=run)


def grid_text(task, success, entropy, demonstrated, suggestion, formula: str = "monotone") -> list[str]:
    """The test grid as text, far row first (as the teacher sees the start zone):
    'o' success, 'x' failure, uppercase where a demo was given, '*' the suggestion;
    and the entropy heatmap in shades of ' .:-=+#' on the formula's absolute scale (0 to
    its largest possible value, ``learner.entropy.FORMULA_MAX``), not the map's own maximum.
    A 3-D grid (the shelf) is drawn one layer (shelf level) at a time, the top one first."""
    from learner.entropy import FORMULA_MAX

    shape = task.grid_shape
    layers, (rows, cols) = (1, shape) if len(shape) == 2 else (shape[0], shape[1:])
    shades = " .:-=+#"
    top = FORMULA_MAX[formula]
    lines = []
    for layer in reversed(range(layers)):
        if layers > 1:
            lines.append(f"  layer {layer} (z = {task.grid_points()[layer * rows * cols, 2]:.3f} m):")
        for r in reversed(range(rows)):
            cells, heat = [], []
            for c in range(cols):
                i = (layer * rows + r) * cols + c
                ch = "o" if success[i] else "x"
                if i in demonstrated:
                    ch = ch.upper()
                if i == suggestion:
                    ch = "*"
                cells.append(ch)
                heat.append(shades[min(len(shades) - 1, int(entropy[i] / top * (len(shades) - 1) + 0.5))])
            lines.append(f"  {' '.join(cells)}    |{''.join(heat)}|")
    return lines


def run(args: argparse.Namespace) -> int:
    from ..demo_cache import load_library
    from ..events import Envelope, PrimitiveFitted
    from ..learning import proxy_loader
    from ..log import MemoryLog
    from ..session import TeachingSession, new_session_id
    from ..teaching import stop_rule_text, teach

    s = settings_from_args(args)
    task = s.task
    grid_index(task, args.start, "--start")
    cache = cache_from_args(args)
    t0 = time.perf_counter()
    library = load_library(task, library_settings(args, args.source, args.seed), cache)
    print(f"demo library {args.source}: {task.n_points} demos ready in {time.perf_counter() - t0:.1f} s")

    print(f"task {task.name!r}: {task.n_points} test points ({' x '.join(map(str, task.grid_shape))}), "
          f"{args.source} demos, rule {s.guidance.rule}, entropy formula {s.guidance.formula}, weights {','.join(f'{w:g}' for w in s.guidance.weights.as_tuple())}")
    # One random stream for the whole run (the random rule), as a trial has.
    session = TeachingSession.start(
        MemoryLog(new_session_id()), task, s.learner, s.guidance, seed=args.seed,
        proxy=proxy_loader(task, args.seed, s.guidance, cache=cache), rng=np.random.default_rng(args.seed),
    )
    clock = [time.perf_counter()]

    def show(_events: list[Envelope]) -> None:
        state = session.state
        ev, n = state.evaluation, len(state.active_demos)
        elapsed, clock[0] = time.perf_counter() - clock[0], time.perf_counter()
        done = state.reached or n >= args.max_demos
        size = f"{state.model.n_basis} basis functions" if isinstance(state.model, PrimitiveFitted) else f"K={state.model.n_components}"  # type: ignore[union-attr]
        print(f"\ndemo {n} from point {state.demonstrated[-1]}: {size} by BIC, "
              f"efficacy {ev.efficacy:.2f} ({sum(ev.success)}/{task.n_points}), efficiency {ev.efficiency:.3f}, "  # type: ignore[union-attr]
              f"max entropy {max(state.entropy.entropy):.3f}, update {elapsed * 1e3:.0f} ms")  # type: ignore[union-attr]
        for line in grid_text(task, ev.success, np.asarray(state.entropy.entropy), state.demonstrated, None if done else state.suggested_index, s.guidance.formula):  # type: ignore[union-attr]
            print(line)
        if not done and state.suggestion is not None:
            print(f"  next: point {state.suggested_index} at {np.round(state.suggestion.point, 3).tolist()} m")

    state = teach(session, library, args.start, args.max_demos, on_events=show)
    ev, n = state.evaluation, len(state.active_demos)
    verdict = "reached" if state.reached else "did not reach"
    print(f"\n{verdict} the stop criterion (>= {stop_rule_text()}) with {n} demos: efficacy {ev.efficacy:.2f}, "  # type: ignore[union-attr]
          f"efficiency {ev.efficiency:.3f}; demos at {list(state.demonstrated)}")  # type: ignore[union-attr]
    return 0
