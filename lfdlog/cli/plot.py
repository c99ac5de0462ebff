"""``lfdlog plot``: the heatmap and outcomes at a seq as a PNG."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="the heatmap and outcomes at a seq as a PNG")
    p.add_argument("file")
    p.add_argument("--png", required=True)
    p.add_argument("--seq", type=int, default=None, help="the state after this seq (default: the end)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..plots import plot_session_state
    from ..replay import fold
    from ..store import SessionReader

    events = list(SessionReader(args.file).events(seq=(None, args.seq)))
    state = fold(events)
    active = {d.demo_id for d in state.active_demos}
    demos = [(e.source, np.asarray(e.samples)[:, 1:3]) for e in events if e.kind == "DemonstrationRecorded" and e.demo_id in active]  # type: ignore[attr-defined]
    plot_session_state(state, args.png, demos)
    print(f"wrote {args.png} (state at seq {state.last_seq})")
    return 0
