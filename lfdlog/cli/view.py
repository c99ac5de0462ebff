"""``lfdlog view``: show sessions in Rerun (``lfdlog.viewer``): ``--save OUT.rrd``,
``--spawn`` (the native viewer) or ``--serve`` (the web viewer)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="show sessions in Rerun: --save OUT.rrd, --spawn (native viewer) or --serve (web)")
    p.add_argument("files", nargs="+", help="session files (several are shown side by side)")
    p.add_argument("--save", default=None, help="write the recording(s) here (.rrd) instead of only a temporary file")
    p.add_argument("--spawn", action="store_true", help="open the native viewer (needs a display)")
    p.add_argument("--serve", action="store_true", help="serve the web viewer")
    p.add_argument("--bind", default="127.0.0.1", help="address the web viewer binds to (default 127.0.0.1)")
    p.add_argument("--web-port", type=int, default=9090)
    p.add_argument("--no-reproductions", action="store_true", help="leave out the reproduced trajectories")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import subprocess
    import tempfile

    from ..store import SessionReader
    from ..viewer import save_rrd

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
