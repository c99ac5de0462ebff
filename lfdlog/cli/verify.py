"""``lfdlog verify``: check seq, hash chain and schemas; exit 1 naming the first bad seq."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("verify", help="check seq, hash chain and schemas; exit 1 naming the first bad seq")
    p.add_argument("file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..store import verify

    n, problem, end = verify(args.file)
    if problem is None:
        print(f"{args.file}: intact, {n} events, seq 0..{n - 1}, hash chain and schemas valid; {end.describe() if end else ''}")
        return 0
    print(f"{args.file}: BROKEN at {problem}; {n} events intact before it")
    return 1
