"""The ``lfdlog`` command line. Each subcommand is a function returning an exit code;
errors of lfdlog (and refused input) are caught once, here at the edge."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import __version__
from learner.demos import EXPERT_STYLES, TIMINGS
from learner.entropy import FORMULAS, NORMALISATIONS
from learner.guidance import HEURISTIC_READINGS, RULES
from learner.loop import PROXIES, RULE_VARIANTS
from learner.task import TASKS

from .cli_learner import _cmd_demo, _cmd_experiment, _cmd_teach, _k_range, _positive_int
from .cli_session import add_session_commands
from .errors import LfdlogError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfdlog", description=__doc__)
    parser.add_argument("--version", action="version", version=f"lfdlog {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="TP-GMM demo: fit synthetic reaching demos, choose K by BIC, reproduce")
    demo.add_argument("--demos", type=_positive_int, default=6, help="number of demonstrations (default 6)")
    demo.add_argument("--samples", type=_positive_int, default=100, help="samples per demonstration (default 100)")
    demo.add_argument("--kmax", type=_positive_int, default=8, help="largest K tried by BIC (default 8)")
    demo.add_argument("--reg", type=float, default=1e-6, help="covariance regularisation in m^2 (default 1e-6)")
    demo.add_argument("--noise", type=float, default=0.002, help="demo noise in metres (default 0.002)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    demo.set_defaults(func=_cmd_demo)

    teach = sub.add_parser("teach", help="a simulated teacher teaches the maze, guided by a rule (printed step by step)")
    teach.add_argument("--task", default="maze", help="built-in task name (maze, maze-transfer) or a .json/.toml task file")
    teach.add_argument("--rule", default="entropy", help="entropy, heuristic, random, corners, lookahead, disagreement")
    teach.add_argument("--source", default="expert", choices=["planner", "expert"], help="demo source (default expert)")
    teach.add_argument("--start", type=int, default=0, help="grid index of the first demo (default 0)")
    teach.add_argument("--max-demos", type=_positive_int, default=20)
    teach.add_argument("--weights", default="1,1,1", help="entropy weights alpha,beta,gamma")
    teach.add_argument("--formula", default="monotone", choices=FORMULAS, help="entropy formula (default monotone)")
    teach.add_argument("--k-range", type=_k_range, default=(1, 8))
    teach.add_argument("--reg", type=float, default=1e-6)
    teach.add_argument("--seed", type=int, default=0)
    teach.add_argument("--cache", default=None, help="demo library cache folder")
    teach.set_defaults(func=_cmd_teach)

    exp = sub.add_parser("experiment", help="the paper's simulation experiment: guidance rules x demo sources x seeds")
    exp.add_argument("--task", default="maze", help="built-in task name or a .json/.toml task file")
    exp.add_argument("--tasks", default=None, help=f"comma-separated tasks to run one after the other (built-in: {', '.join(TASKS)})")
    exp.add_argument("--rules", default="entropy,heuristic,heuristic-radius",
                     help=f"comma-separated: {', '.join(RULES)}, or a reading: {', '.join(RULE_VARIANTS)}")
    exp.add_argument("--sources", default="planner,expert", help="comma-separated demo sources: planner, expert")
    exp.add_argument("--seeds", default="0,1,2", help="comma-separated seeds, each an independent pair of demo libraries (default 0,1,2)")
    exp.add_argument("--points", type=_positive_int, default=None, help="N initial points spread over the grid (default: all)")
    exp.add_argument("--max-demos", type=_positive_int, default=20, help="cap on demos per trial (default 20)")
    exp.add_argument("--weights", default="1,1,1", help="entropy weights alpha,beta,gamma (default 1,1,1)")
    exp.add_argument("--formula", default="monotone", choices=FORMULAS, help="entropy formula (default monotone)")
    exp.add_argument("--normalisation", default="task", choices=NORMALISATIONS, help="entropy feature scales (default task)")
    exp.add_argument("--heuristic", default="ring", choices=HEURISTIC_READINGS, help="the heuristic rule's reading (default ring)")
    exp.add_argument("--proxy", default="independent", choices=PROXIES, help="the lookahead rule's proxy teacher (default independent)")
    exp.add_argument("--timing", default="trapezoid", choices=TIMINGS, help="planner demos' timing (default trapezoid)")
    exp.add_argument("--expert-style", default="human", choices=sorted(EXPERT_STYLES), help="simulated expert (default human)")
    exp.add_argument("--k-range", type=_k_range, default=(1, 8), help="K tried by BIC, 'first,last' (default 1,8)")
    exp.add_argument("--k-grow", type=int, default=4, help="grow the K range by this many while BIC picks its top (0: fixed)")
    exp.add_argument("--reg", type=float, default=1e-6, help="TP-GMM regularisation in m^2 (default 1e-6)")
    exp.add_argument("--jobs", type=_positive_int, default=2, help="worker processes (default 2)")
    exp.add_argument("--cache", default=None, help="demo library cache folder (default $LFDLOG_CACHE or ~/.cache/lfdlog)")
    exp.add_argument("--json", default=None, help="write trials and the analysis as JSON here (a new file)")
    exp.add_argument("--plot", default=None, help="write a PNG of the demos-to-90 % distributions here")
    exp.add_argument("--quiet", action="store_true", help="no progress bar")
    exp.set_defaults(func=_cmd_experiment)

    add_session_commands(sub, _positive_int, _k_range)

    live = sub.add_parser("live", help="the live system over Zenoh: service, robot host, AR client and joystick as processes")
    live.add_argument("--out", default=None, help="session file (default sessions/<session_id>.mcap)")
    live.add_argument("--demos", type=_positive_int, default=3)
    live.add_argument("--simulated", action="store_true", help="a simulated teacher drives the joystick")
    live.add_argument("--script", default=None, help="replay a recorded joystick stream (JSON lines)")
    live.add_argument("--task", default="maze")
    live.add_argument("--rule", default="entropy")
    live.add_argument("--start", type=int, default=0, help="grid index of the simulated teacher's first demo")
    live.add_argument("--connect", action="append", default=[], help="also connect to this Zenoh endpoint (a router: tcp/HOST:7447)")
    live.add_argument("--rrd", default=None, help="the AR client also renders the headset view into this .rrd")
    live.add_argument("--time-scale", type=float, default=1.0, help="< 1 runs the simulated joystick faster than real time")
    live.add_argument("--session-id", default=None)
    live.set_defaults(func=_cmd_live)
    return parser


def _cmd_live(args: argparse.Namespace) -> int:
    # The launcher lives in bridges (the only package that imports zenoh); imported only here.
    from pathlib import Path

    from bridges.run import launch

    from .session import new_session_id

    session = args.session_id or new_session_id()
    out = Path(args.out) if args.out else Path("sessions") / f"{session}.mcap"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not args.simulated and not args.script:
        print("lfdlog live: a real gamepad needs the joystick host on its machine; here use --simulated or --script FILE")
    rc = launch(
        str(out.resolve()), args.demos, session, task=args.task, simulated=args.simulated or not args.script,
        script=args.script, start=args.start, time_scale=args.time_scale, rrd=args.rrd, rule=args.rule, connect=args.connect,
    )
    print(f"live session {session} recorded in {out}" if rc == 0 else f"live session failed (service exit code {rc})")
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (LfdlogError, ValueError, OSError) as exc:
        print(f"lfdlog {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
