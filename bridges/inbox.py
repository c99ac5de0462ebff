"""The session service's inbox: bounded, in arrival order, every refusal counted.

Zenoh's callbacks put what arrives here; the service's loop takes it out. A flood of
device samples must not grow the service's memory without end (78 k samples/s for a
minute grew it to 2.6 GB), yet a demonstration or a discard must not be lost behind
the samples. So the two are bounded apart, in one queue (the order of arrival holds):

* device samples (joystick, robot state, headset reports): at most ``max_samples``
  waiting; one more is refused as ``overloaded`` (counted, never decoded);
* the teacher's messages (demonstrations, discards): at most ``max_control_bytes`` of
  payload waiting (a demonstration is up to a few MiB), beyond that ``overloaded`` too.

``arrived`` counts every message a callback saw, per key tag, so the service can show
that what arrived was either recorded or counted by reason.
"""

from __future__ import annotations

import queue
import threading
from collections import Counter, deque
from typing import Any

DEVICE_TAGS = frozenset({"joystick", "robot", "calibration", "drew", "refused"})
MAX_SAMPLES = 20_000  # device samples waiting (at 4 KiB at most each: 80 MiB at worst; 200 s of 100 Hz)
MAX_CONTROL_BYTES = 64 << 20  # bytes of demonstrations and discards waiting
DONE_MARK = b'"done":true'


class Inbox:
    def __init__(self, max_samples: int = MAX_SAMPLES, max_control_bytes: int = MAX_CONTROL_BYTES) -> None:
        self.max_samples, self.max_control_bytes = max_samples, max_control_bytes
        self._items: deque[tuple[str, Any, int]] = deque()
        self._cv = threading.Condition()
        self._samples = 0
        self._control_bytes = 0
        self.arrived: Counter[str] = Counter()  # per tag, every message a callback handed in
        self.overloaded: Counter[str] = Counter()  # per tag, refused for a full inbox
        self.closed: Counter[str] = Counter()  # per tag, arrived after the inbox was closed
        self._open = True

    def put(self, what: str, sample: Any) -> bool:
        """Hand in one message (a Zenoh callback); False when it was refused (counted).

        What waits is a copy of the payload's bytes, never the Zenoh sample: a received
        sample's payload can be a slice of the whole receive batch (tens of KiB), so
        20 000 waiting samples held ~750 MB under a flood on a loaded machine."""
        data = sample.payload.to_bytes() if hasattr(sample, "payload") else bytes(sample)
        # A robot state after the done button ends a live session: it waits as the
        # teacher's messages do (its canonical encoding says "done":true), never refused
        # for a full inbox of samples.
        device = what in DEVICE_TAGS and not (what == "robot" and DONE_MARK in data)
        size = 0 if device else len(data)
        with self._cv:
            self.arrived[what] += 1
            if not self._open:
                self.closed[what] += 1
                return False
            if (self._samples >= self.max_samples) if device else (self._control_bytes + size > self.max_control_bytes and self._items):
                self.overloaded[what] += 1
                return False
            self._items.append((what, data, -1 if device else size))
            if device:
                self._samples += 1
            else:
                self._control_bytes += size
            self._cv.notify()
        return True

    def get(self, timeout: float | None = None) -> tuple[str, bytes]:
        """The oldest message (its tag and payload bytes); ``queue.Empty`` after ``timeout`` s (0: do not wait)."""
        with self._cv:
            if not self._items and timeout:
                self._cv.wait(timeout)
            if not self._items:
                raise queue.Empty
            what, sample, size = self._items.popleft()
            if size < 0:
                self._samples -= 1
            else:
                self._control_bytes -= size
            return what, sample

    def get_nowait(self) -> tuple[str, Any]:
        return self.get(0)

    def close(self) -> None:
        """Refuse (and count) what arrives from now on; what waits can still be taken."""
        with self._cv:
            self._open = False

    def empty(self) -> bool:
        with self._cv:
            return not self._items

    def qsize(self) -> int:
        with self._cv:
            return len(self._items)
