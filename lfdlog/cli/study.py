"""``lfdlog study run|answer|report|verify|catalogue``: teaching studies (issue 11).

A study is a folder: ``plan.toml`` and ``sessions/`` (``lfdlog.study``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

from ..errors import InvalidInputError


def _floats(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="teaching studies: run a plan, answer questionnaires, report, verify, catalogue")
    ss = p.add_subparsers(dest="study_command", required=True)

    r = ss.add_parser("run", help="run (or resume) a study plan into a study folder")
    r.add_argument("plan", help="the plan (TOML)")
    r.add_argument("--out", required=True, help="the study folder (created; an interrupted study resumes in it)")
    r.add_argument("--simulated", action="store_true", help="simulated participants (the only mode yet)")
    r.add_argument("--stop-after", type=int, default=None, help="stop after writing this many session files (an interruption on purpose)")
    r.add_argument("--cache", default=None, help="demo-library cache folder (default $LFDLOG_CACHE or ~/.cache/lfdlog)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=run_cmd)

    a = ss.add_parser("answer", help="record a participant's questionnaire (a new questionnaire session file)")
    a.add_argument("study")
    a.add_argument("--participant", required=True)
    a.add_argument("--after", required=True, help="the phase the questionnaire follows")
    g = a.add_mutually_exclusive_group(required=True)
    g.add_argument("--tlx", type=_floats, help="NASA-TLX: six ratings 0-100 (mental,physical,temporal,performance,effort,frustration)")
    g.add_argument("--sus", type=_floats, help="SUS: ten answers 1-5")
    g.add_argument("--notes", help="interview notes (text)")
    g.add_argument("--file", help="answers in a TOML file: tlx = [...] (and tlx_pairs = [...]), or sus = [...], or notes = '...'")
    a.add_argument("--tlx-pairs", type=_floats, default=(), help="NASA-TLX: the 15 pairwise choices (subscale names, in the standard pair order)")
    a.set_defaults(func=answer_cmd)

    p_rep = ss.add_parser("report", help="the study report: metrics, CIs, Bayes factors, questionnaires, figure, beside the paper")
    p_rep.add_argument("study")
    p_rep.add_argument("--out", default=None, help="new folder for the report (default STUDY/report)")
    p_rep.set_defaults(func=report_cmd)

    v = ss.add_parser("verify", help="audit the study: intact sessions, the plan, the protocol, the questionnaires (exit 1 on problems)")
    v.add_argument("study")
    v.set_defaults(func=verify_cmd)

    c = ss.add_parser("catalogue", help="a DuckDB file of every event of the study, built from the session files")
    c.add_argument("study")
    c.add_argument("--out", default=None, help="new DuckDB file (default STUDY/catalogue.duckdb)")
    c.set_defaults(func=catalogue_cmd)


def run_cmd(args: argparse.Namespace) -> int:
    from ..demo_cache import DemoCache, default_folder
    from ..study.run import run_study

    if not args.simulated:
        raise InvalidInputError("a live study run is not available yet: run with --simulated (see the README's study section)")
    if args.stop_after is not None and args.stop_after < 1:
        raise InvalidInputError(f"--stop-after must be at least 1, got {args.stop_after}")
    t0 = time.monotonic()

    def on_session(name: str, what: str) -> None:
        if not args.quiet:
            print(f"{what:8s} {name}", file=sys.stderr)

    s = run_study(args.plan, args.out, cache=DemoCache(args.cache or default_folder()), stop_after=args.stop_after, on_session=on_session)
    print(f"study {args.out}: {len(s.written)} session files written, {len(s.skipped)} already there, "
          f"{len(s.aborted)} unfinished set aside{' (stopped on request)' if s.stopped else ''} in {time.monotonic() - t0:.0f} s "
          "(SIMULATED participants)")
    return 0


def answer_cmd(args: argparse.Namespace) -> int:
    from ..study.plan import load_plan
    from ..study.questionnaires import build_answer
    from ..study.run import record_answer

    study = Path(args.study)
    plan = load_plan(study)
    tlx, pairs, sus, notes = args.tlx or (), args.tlx_pairs or (), args.sus or (), args.notes or ""
    if args.file:
        try:
            data = tomllib.loads(Path(args.file).read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise InvalidInputError(f"{args.file} is not valid TOML: {exc}") from None
        unknown = sorted(set(data) - {"tlx", "tlx_pairs", "sus", "notes"})
        if unknown:
            raise InvalidInputError(f"{args.file}: unknown keys {unknown} (use tlx, tlx_pairs, sus or notes)")
        tlx, pairs, sus, notes = data.get("tlx", ()), data.get("tlx_pairs", ()), data.get("sus", ()), data.get("notes", "")
    given = [n for n, v in (("nasa_tlx", tlx), ("sus", sus), ("interview", notes)) if v]
    if len(given) != 1:
        raise InvalidInputError(f"give one questionnaire's answers, got {given or 'none'}")
    answered = build_answer(given[0], args.after, tlx=tlx, pairwise=pairs, sus=sus, text=notes)
    path = record_answer(study, plan, args.participant, answered)
    score = "" if answered.score is None else f", score {answered.score:g}" + (
        "" if answered.weighted_score is None else f" (weighted {answered.weighted_score:.2f})")
    print(f"wrote {path}: {answered.instrument} of {args.participant} after {args.after}{score}")
    return 0


def report_cmd(args: argparse.Namespace) -> int:
    from ..study.collect import read_folder, rows
    from ..study.plan import load_plan
    from ..study.report import analyse, write_report

    t0 = time.monotonic()
    study = Path(args.study)
    plan = load_plan(study)
    trials, answers = rows(plan, read_folder(study))
    if not trials:
        raise InvalidInputError(f"{study} holds no finished teaching sessions to report on")
    result = analyse(plan, trials, answers)
    written = write_report(result, plan, Path(args.out) if args.out else study / "report")
    print(f"wrote {', '.join(str(p) for p in written)} in {time.monotonic() - t0:.1f} s"
          + (" (SIMULATED participants)" if result["simulated"] else ""))
    return 0


def verify_cmd(args: argparse.Namespace) -> int:
    from ..study.verify import verify_study

    problems, notes = verify_study(args.study)
    for n in notes:
        print(f"note: {n}")
    for p in problems:
        print(f"PROBLEM: {p}")
    print(f"study {args.study}: " + ("intact, complete and as planned" if not problems else f"{len(problems)} problem(s)"))
    return 1 if problems else 0


def catalogue_cmd(args: argparse.Namespace) -> int:
    from ..study.catalogue import build_catalogue

    out = Path(args.out) if args.out else Path(args.study) / "catalogue.duckdb"
    counts = build_catalogue(args.study, out)
    print(f"wrote {out}: " + json.dumps(counts))
    return 0
