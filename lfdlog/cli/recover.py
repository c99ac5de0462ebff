"""``lfdlog recover``: a finalized copy of a cut-off session file."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="a finalized copy of a cut-off session file")
    p.add_argument("src")
    p.add_argument("dst")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..store import recover, verify

    n, end = recover(args.src, args.dst)
    print(f"recovered {n} events from {args.src} ({end.describe() if end else '?'}) into {args.dst}")
    _, problem, _ = verify(args.dst)
    print(f"{args.dst}: {'intact' if problem is None else 'BROKEN: ' + problem}")
    return 0 if problem is None else 1
