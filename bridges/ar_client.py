"""The reference AR client: what a headset app needs, in Python.

A headset app subscribes to ``<prefix>/<session>/event/*`` and decodes each payload as
the store's canonical JSON (one object per event, ``kind`` names it), accepting only
events that the service published (hash under the session's canonical rule, and the
attachment naming the previous published event's hash; see ``bridges.follow``). What
it shows:

* ``PolicyEvaluated.success`` — per grid point, blue (true) or red (false) circles;
* ``EntropyMapComputed.entropy`` — the heatmap over the grid (heatmap display);
* ``GuidanceSuggested.suggested_index`` / ``.point`` — the single highlighted point
  (``display`` says "heatmap" or "single");
* grid geometry from ``SessionStarted.task`` (``start``/``goal`` regions, rows x cols).

A late joiner asks the queryable ``<prefix>/<session>/history`` for the events so far
(``HistoryReply``), or ``<prefix>/<session>/state`` for the replayed state (``StateReply``).
This client folds the events it receives into the session state and can render the
headset view live into a Rerun recording (the same ``SessionLogger`` as ``lfdlog view``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from lfdlog.events import Event
from lfdlog.replay import SessionState, apply
from lfdlog.wire import StateReply, WireError, decode_message

from .follow import EventFollower
from .keys import Keys


class ARClient:
    def __init__(self, zs, keys: Keys, on_event: Callable[[object], None] | None = None, log: Callable[[str], None] = print) -> None:
        self.zs, self.keys, self.log = zs, keys, log
        self.state = SessionState()
        self.lock = threading.Lock()
        self.received: list[int] = []
        self.suggestions: list[int] = []
        self.ended = threading.Event()
        self.on_event = on_event
        # Subscribes first and holds live events until the history is in; each event is
        # checked to come from the service (bridges.follow) and applied once, in order.
        self.events = EventFollower(zs, keys, self._apply, log, name="ar")
        self.token = zs.liveliness().declare_token(keys.alive("ar"))

    @property
    def dropped(self) -> int:
        """Events refused as not published by the service (all reasons)."""
        return sum(self.events.refused.values())

    def catch_up(self, timeout_s: float = 10.0) -> int:
        """Fetch the events published before this client joined (asking again until the
        service answers or ``timeout_s`` passes); returns how many."""
        return self.events.catch_up(timeout_s)

    def _apply(self, event: Event) -> None:
        with self.lock:
            self.state = apply(self.state, event)
            self.received.append(event.seq)
            if event.kind == "GuidanceSuggested":
                self.suggestions.append(event.suggested_index)
            if self.on_event is not None:
                self.on_event(event)
        if event.kind == "SessionEnded":
            self.ended.set()

    def query_state(self, timeout_s: float = 5.0) -> dict | None:
        """The service's replayed state (for a client that joins late)."""
        for reply in self.zs.get(self.keys.state, timeout=timeout_s):
            try:
                return decode_message(reply.ok.payload.to_bytes(), StateReply).state
            except (WireError, AttributeError, TypeError):  # a reply error carries no state
                continue
        return None

    def close(self) -> None:
        self.token.undeclare()
        self.events.close()
