"""A test that hangs with a Zenoh session open (run by tests/test_leak_guard.py): a
per-test timeout or SIGTERM must end it, naming it, with its session closed."""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

from bridges.net import open_session


def test_hangs_with_a_session_open() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    zs = open_session([f"tcp/127.0.0.1:{port}"], [])
    try:
        zs.declare_subscriber("lfdlog/hang/**", lambda sample: None)
        Path(os.environ["LFDLOG_HANG_MARKER"]).write_text("running")
        threading.Event().wait()  # forever
    finally:
        zs.close()
