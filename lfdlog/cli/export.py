"""``lfdlog export``: a session's events as JSON lines, or one CSV per kind (new files only)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter
from pathlib import Path

from ..events import EVENT_TYPES
from .options import one_of


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="events as JSON lines, or one CSV per kind")
    p.add_argument("file")
    p.add_argument("--format", choices=["jsonl", "csv"], default="jsonl")
    p.add_argument("--out", default=None, help="file (jsonl; default stdout) or folder (csv)")
    p.add_argument("--kinds", type=one_of(tuple(EVENT_TYPES), "event kind"), default=None, help="comma-separated event kinds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..store import SessionReader

    kinds = args.kinds
    reader = SessionReader(args.file)
    if args.format == "jsonl":
        out = open(args.out, "x", encoding="utf-8") if args.out else sys.stdout
        n = 0
        for item in reader.stored():
            if kinds and item.kind not in kinds:
                continue
            out.write(item.data.decode() + "\n")
            n += 1
        if args.out:
            out.close()
            print(f"wrote {n} events to {args.out}")
        return 0
    folder = Path(args.out or ".")
    folder.mkdir(parents=True, exist_ok=True)
    writers: dict[str, tuple[object, csv.DictWriter]] = {}
    counts: Counter[str] = Counter()
    for item in reader.stored():
        if kinds and item.kind not in kinds:
            continue
        row = {k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in item.stored.items()}
        if item.kind not in writers:
            fh = open(folder / f"{item.kind}.csv", "x", newline="", encoding="utf-8")
            w = csv.DictWriter(fh, fieldnames=list(row))
            w.writeheader()
            writers[item.kind] = (fh, w)
        writers[item.kind][1].writerow(row)
        counts[item.kind] += 1
    for fh, _ in writers.values():
        fh.close()  # type: ignore[attr-defined]
    print(f"wrote {', '.join(f'{k}.csv ({n})' for k, n in sorted(counts.items()))} to {folder}")
    return 0
