"""A test that leaves a non-daemon thread waiting forever (run by tests/test_leak_guard.py):
the run must still end, naming the thread."""

from __future__ import annotations

import threading

NEVER = threading.Event()


def test_leaves_a_thread_behind() -> None:
    threading.Thread(target=NEVER.wait, name="forgotten-worker").start()
