"""Shared by the service tests: run a ``SessionService``'s inbox by hand."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable


def pump(service, until: Callable[[], bool], what: str, log: list[str], timeout_s: float = 60.0) -> None:
    """Handle the service's inbound messages one by one until ``until()`` holds; a test
    failure naming ``what`` (and the log's last lines) after ``timeout_s``."""
    deadline = time.time() + timeout_s
    while not until():
        assert time.time() < deadline, f"timed out waiting for {what}; log: {log[-5:]}"
        try:
            item = service.inbox.get(timeout=0.1)
        except queue.Empty:
            continue
        service.handle(*item)
