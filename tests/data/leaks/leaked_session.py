"""Issue 26's minimal reproduction (run by tests/test_leak_guard.py, never collected by the
main run: its name is no test_*.py): a Zenoh session on loopback with a Python callback,
and a test that fails before closing it. Without tests/leak_guard.py pytest never exits."""

from __future__ import annotations

import socket

from bridges.net import open_session


def test_fails_before_closing_its_session() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    zs = open_session([f"tcp/127.0.0.1:{port}"], [])
    zs.declare_subscriber("lfdlog/leak/**", lambda sample: None)
    assert False, "the test fails before it closes its session"
