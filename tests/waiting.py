"""Waiting on conditions, never on the clock (issue 18, item 7): a test waits until what it
needs holds, with a deadline generous enough for a loaded 2-core machine, and fails
naming what never came."""

from __future__ import annotations

import time
from collections.abc import Callable

GENEROUS_S = 120.0


def wait_until(cond: Callable[[], object], what: str, timeout_s: float = GENEROUS_S, poll_s: float = 0.05):
    """``cond()``'s first true value; an ``AssertionError`` naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(poll_s)


def linked(a, b, timeout_s: float = GENEROUS_S) -> None:
    """Wait until Zenoh sessions ``a`` and ``b`` see each other as peers (their link is up)."""
    za, zb = str(a.info.zid()), str(b.info.zid())
    wait_until(lambda: zb in {str(z) for z in a.info.peers_zid()} and za in {str(z) for z in b.info.peers_zid()},
               f"the Zenoh link between {za} and {zb}", timeout_s)
