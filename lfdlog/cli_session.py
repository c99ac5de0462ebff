"""Session commands: ``simulate``, ``info``, ``replay``, ``verify``, ``recover``,
``rescore`` and ``export``. Each returns an exit code."""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from collections import Counter
from pathlib import Path

from .events import EVENT_TYPES, Envelope


def _cmd_simulate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from learner.entropy import EntropyWeights
    from learner.guidance import check_rule
    from learner.loop import GuidanceSettings, LearnerSettings

    from .cli_learner import _task
    from .simulate import simulate

    task = _task(args.task)
    guidance = GuidanceSettings(
        weights=EntropyWeights.parse(args.weights), formula=args.formula, rule=check_rule(args.rule), display=args.display
    )
    learner = LearnerSettings(k_range=args.k_range, reg=args.reg)
    from .session import new_session_id

    session_id = args.session_id or new_session_id()
    out = Path(args.out) if args.out else Path("sessions") / f"{session_id}.mcap"
    out.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=args.max_demos, desc="demos", unit="demo", disable=args.quiet, file=sys.stderr)

    def on_events(events: list[Envelope]) -> None:
        for e in events:
            if e.kind == "PolicyEvaluated":  # type: ignore[attr-defined]
                bar.update(1)
                bar.set_postfix(efficacy=f"{e.efficacy:.2f}")  # type: ignore[attr-defined]

    session = simulate(
        out, task, args.source, learner, guidance, seed=args.seed, max_demos=args.max_demos,
        start_index=args.start, session_id=session_id, cache_dir=args.cache, on_events=on_events,
    )
    bar.close()
    ev = session.last.evaluation  # type: ignore[union-attr]
    print(
        f"wrote {out}: session {session.writer.session_id}, {session.n_active} demos, "
        f"efficacy {ev.efficacy:.2f}, efficiency {ev.efficiency(session.n_active):.3f}, "
        f"{'reached' if ev.reached else 'did not reach'} 90 %"
    )
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .replay import fold
    from .store import SessionReader, verify

    reader = SessionReader(args.file)
    events = list(reader.events())
    state = fold(events)
    h = state.header
    n_ok, problem, end = verify(args.file)
    if h is None:
        print(f"{args.file}: no session header")
        return 1
    task = h.task
    print(f"session {h.session_id}  (tool {h.tool_version}, file format {reader.metadata.get('format_version', '?')})")
    print(f"task {task.get('name')!r}; phase {state.phase}; participant {h.participant!r}; condition {h.condition!r}; seed {h.seed}")
    g, lrn = h.guidance, h.learner
    print(f"guidance: rule {g.rule}, display {g.display}, entropy formula {g.formula}, weights {tuple(g.weights)}")
    print(f"learner: K {lrn.k_range[0]}..{lrn.k_range[1]}, reg {lrn.reg:g} m^2, init {lrn.init}, {lrn.method}")
    if h.derived_from is not None:
        print(f"derived from session {h.derived_from.session_id} (file sha256 {h.derived_from.file_sha256[:16]}...)")
    print("events:")
    for kind, n in sorted(Counter(e.kind for e in events).items()):  # type: ignore[attr-defined]
        print(f"  {kind:<24} {n}")
    demos = state.demos
    print(f"demonstrations: {len(demos)} recorded, {len(state.active_demos)} active")
    if state.evaluation is not None:
        ev = state.evaluation
        print(f"last evaluation: efficacy {ev.efficacy:.3f}, efficiency {ev.efficiency:.3f} with {ev.n_demos} demos")
    if state.ended is not None:
        print(f"ended: {state.ended.reason}")
    else:
        print("ended: no SessionEnded event (still recording, or cut off)")
    print(f"file: {end.describe() if end else '?'}")
    print(f"integrity: {'intact' if problem is None else 'BROKEN: ' + problem} ({n_ok} events checked)")
    return 0 if problem is None else 1


def _cmd_replay(args: argparse.Namespace) -> int:
    from .replay import fold
    from .store import SessionReader

    state = fold(SessionReader(args.file).events(), until_seq=args.until_seq, until_time_ns=args.until_time_ns)
    summary = state.summary()
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        print()
        return 0
    print(f"session {state.session_id} up to seq {state.last_seq} (phase {state.phase})")
    print(f"demonstrations: {[(d['demo_id'], d['grid_index']) for d in summary['demos'] if d['active']]} active")
    if state.evaluation is not None:
        ev = state.evaluation
        print(f"evaluation (seq {ev.seq}): efficacy {ev.efficacy:.3f}, {sum(ev.success)}/{len(ev.success)} grid points successful")
    if state.suggestion is not None:
        s = state.suggestion
        print(f"shown to the teacher (seq {s.seq}): {s.display} guidance, rule {s.rule}, next point {s.suggested_index} at {list(s.point)}")
    else:
        print("shown to the teacher: no suggestion")
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from .store import verify

    n, problem, end = verify(args.file)
    if problem is None:
        print(f"{args.file}: intact, {n} events, seq 0..{n - 1}, hash chain and schemas valid; {end.describe() if end else ''}")
        return 0
    print(f"{args.file}: BROKEN at {problem}; {n} events intact before it")
    return 1


def _cmd_recover(args: argparse.Namespace) -> int:
    from .store import recover, verify

    n, end = recover(args.src, args.dst)
    print(f"recovered {n} events from {args.src} ({end.describe() if end else '?'}) into {args.dst}")
    _, problem, _ = verify(args.dst)
    print(f"{args.dst}: {'intact' if problem is None else 'BROKEN: ' + problem}")
    return 0 if problem is None else 1


def _cmd_rescore(args: argparse.Namespace) -> int:
    from learner.entropy import FORMULAS, EntropyWeights
    from learner.guidance import check_rule

    from .rescore import audit, rescore
    from .store import file_sha256

    weights = EntropyWeights.parse(args.weights).as_tuple() if args.weights else None
    if args.formula and args.formula not in FORMULAS:
        raise ValueError(f"entropy formula must be one of {FORMULAS}, got {args.formula!r}")
    if args.rule:
        check_rule(args.rule)
    from tqdm import tqdm

    before = file_sha256(args.src)
    with tqdm(desc="re-scoring", unit="event", file=sys.stderr, disable=args.quiet) as bar:
        summary = rescore(args.src, args.out, weights, args.formula, args.rule, progress=bar.update)
    assert file_sha256(args.src) == before  # the original is only read
    print(f"wrote {args.out}: session {summary.new_session}, re-scored from {summary.source_session} ({summary.n_demos} demos)")
    print(f"{'update':>6} {'efficacy before':>16} {'after':>7} {'suggested before':>17} {'after':>6}")
    for i in range(max(len(summary.efficacy_before), len(summary.efficacy_after))):
        eb = summary.efficacy_before[i] if i < len(summary.efficacy_before) else float("nan")
        ea = summary.efficacy_after[i] if i < len(summary.efficacy_after) else float("nan")
        sb = summary.suggestions_before[i] if i < len(summary.suggestions_before) else None
        sa = summary.suggestions_after[i] if i < len(summary.suggestions_after) else None
        mark = "  *" if sb != sa else ""
        print(f"{i + 1:>6} {eb:16.3f} {ea:7.3f} {str(sb):>17} {str(sa):>6}{mark}")
    changed = summary.changed_suggestions
    print(f"suggestions that differ: {len(changed)} of {len(summary.suggestions_before)}")
    if not (args.weights or args.formula or args.rule):
        problems = audit(args.src, args.out)
        print("determinism audit: " + ("derived events identical to the original" if not problems else "; ".join(problems)))
        return 0 if not problems else 1
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .store import SessionReader

    kinds = args.kinds.split(",") if args.kinds else None
    if kinds:
        unknown = [k for k in kinds if k not in EVENT_TYPES]
        if unknown:
            raise ValueError(f"unknown event kinds {unknown}: choose from {sorted(EVENT_TYPES)}")
    reader = SessionReader(args.file)
    if args.format == "jsonl":
        out = open(args.out, "w", encoding="utf-8") if args.out else sys.stdout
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
            fh = open(folder / f"{item.kind}.csv", "w", newline="", encoding="utf-8")
            w = csv.DictWriter(fh, fieldnames=list(row))
            w.writeheader()
            writers[item.kind] = (fh, w)
        writers[item.kind][1].writerow(row)
        counts[item.kind] += 1
    for fh, _ in writers.values():
        fh.close()  # type: ignore[attr-defined]
    print(f"wrote {', '.join(f'{k}.csv ({n})' for k, n in sorted(counts.items()))} to {folder}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    import subprocess
    import tempfile

    from .store import SessionReader
    from .viewer import save_rrd

    outs = []
    for i, path in enumerate(args.files):
        reader = SessionReader(path)
        if args.save and len(args.files) == 1:
            target = Path(args.save)
        elif args.save:
            target = Path(args.save).with_name(f"{Path(args.save).stem}-{i}{Path(args.save).suffix or '.rrd'}")
        else:
            target = Path(tempfile.mkdtemp()) / f"{Path(path).stem}.rrd"
        logger = save_rrd(reader.events(), target, show_reproductions=not args.no_reproductions)
        end = reader.end
        if end is not None and not end.complete:
            print(f"warning: {path} is {end.describe()}; shown up to its last whole record", file=sys.stderr)
        for w in logger.warnings:
            print(f"warning: {path}: {w}", file=sys.stderr)
        print(f"{path} -> {target}")
        outs.append(str(target))
    rerun = [sys.executable, "-m", "rerun"]
    if args.serve:
        cmd = rerun + ["--serve-web", "--bind", args.bind, "--web-viewer-port", str(args.web_port)] + outs
        print(f"serving the web viewer on http://{args.bind}:{args.web_port} (Ctrl-C to stop)", flush=True)
        return _run_until_stopped(cmd)
    if args.spawn:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print("no display: use --save OUT.rrd or --serve instead of --spawn", file=sys.stderr)
            return 2
        subprocess.Popen(rerun + outs)
    return 0


def _run_until_stopped(cmd: list[str]) -> int:
    """Run ``cmd`` in its own process group; Ctrl-C or SIGTERM stops it (and all it started)."""
    import signal
    import subprocess

    proc = subprocess.Popen(cmd, start_new_session=True)

    def stop(*_: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


def _cmd_plot(args: argparse.Namespace) -> int:
    import numpy as np

    from .plots import plot_session_state
    from .replay import fold
    from .store import SessionReader

    events = list(SessionReader(args.file).events(seq=(None, args.seq)))
    state = fold(events)
    active = {d.demo_id for d in state.active_demos}
    demos = [(e.source, np.asarray(e.samples)[:, 1:3]) for e in events if e.kind == "DemonstrationRecorded" and e.demo_id in active]  # type: ignore[attr-defined]
    plot_session_state(state, args.png, demos)
    print(f"wrote {args.png} (state at seq {state.last_seq})")
    return 0


def add_session_commands(sub: argparse._SubParsersAction, positive_int, k_range) -> None:
    sim = sub.add_parser("simulate", help="a simulated teacher teaches a task; the session is recorded as it happens")
    sim.add_argument("--out", default=None, help="session file to write, must not exist (default sessions/<session_id>.mcap)")
    sim.add_argument("--task", default="maze", help="built-in task name or a .json/.toml task file")
    sim.add_argument("--rule", default="entropy", help="entropy, heuristic, random, corners, lookahead, disagreement")
    sim.add_argument("--source", default="expert", choices=["planner", "expert"])
    sim.add_argument("--display", default="heatmap", choices=["heatmap", "single", "none"])
    sim.add_argument("--start", type=int, default=0, help="grid index of the first demo")
    sim.add_argument("--max-demos", type=positive_int, default=20)
    sim.add_argument("--weights", default="1,1,1")
    sim.add_argument("--formula", default="paper")
    sim.add_argument("--k-range", type=k_range, default=(1, 8))
    sim.add_argument("--reg", type=float, default=1e-6)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--session-id", default=None)
    sim.add_argument("--cache", default=None, help="demo library cache folder")
    sim.add_argument("--quiet", action="store_true")
    sim.set_defaults(func=_cmd_simulate)

    info = sub.add_parser("info", help="header, counts per kind, metrics and integrity of a session")
    info.add_argument("file")
    info.set_defaults(func=_cmd_info)

    rep = sub.add_parser("replay", help="the session state after a given seq (or time)")
    rep.add_argument("file")
    rep.add_argument("--until-seq", type=int, default=None)
    rep.add_argument("--until-time-ns", type=int, default=None)
    rep.add_argument("--json", action="store_true")
    rep.set_defaults(func=_cmd_replay)

    ver = sub.add_parser("verify", help="check seq, hash chain and schemas; exit 1 naming the first bad seq")
    ver.add_argument("file")
    ver.set_defaults(func=_cmd_verify)

    rec = sub.add_parser("recover", help="a finalized copy of a cut-off session file")
    rec.add_argument("src")
    rec.add_argument("dst")
    rec.set_defaults(func=_cmd_recover)

    res = sub.add_parser("rescore", help="re-run a session's demonstrations with other settings into a new file")
    res.add_argument("src")
    res.add_argument("--out", required=True)
    res.add_argument("--weights", default=None, help="alpha,beta,gamma")
    res.add_argument("--formula", default=None)
    res.add_argument("--rule", default=None)
    res.add_argument("--quiet", action="store_true", help="no progress bar")
    res.set_defaults(func=_cmd_rescore)

    view = sub.add_parser("view", help="show sessions in Rerun: --save OUT.rrd, --spawn (native viewer) or --serve (web)")
    view.add_argument("files", nargs="+", help="session files (several are shown side by side)")
    view.add_argument("--save", default=None, help="write the recording(s) here (.rrd) instead of only a temporary file")
    view.add_argument("--spawn", action="store_true", help="open the native viewer (needs a display)")
    view.add_argument("--serve", action="store_true", help="serve the web viewer")
    view.add_argument("--bind", default="127.0.0.1", help="address the web viewer binds to (default 127.0.0.1)")
    view.add_argument("--web-port", type=int, default=9090)
    view.add_argument("--no-reproductions", action="store_true", help="leave out the reproduced trajectories")
    view.set_defaults(func=_cmd_view)

    plot = sub.add_parser("plot", help="the heatmap and outcomes at a seq as a PNG")
    plot.add_argument("file")
    plot.add_argument("--png", required=True)
    plot.add_argument("--seq", type=int, default=None, help="the state after this seq (default: the end)")
    plot.set_defaults(func=_cmd_plot)

    exp = sub.add_parser("export", help="events as JSON lines, or one CSV per kind")
    exp.add_argument("file")
    exp.add_argument("--format", choices=["jsonl", "csv"], default="jsonl")
    exp.add_argument("--out", default=None, help="file (jsonl; default stdout) or folder (csv)")
    exp.add_argument("--kinds", default=None, help="comma-separated event kinds")
    exp.set_defaults(func=_cmd_export)
