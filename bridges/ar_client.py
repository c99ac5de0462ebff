"""The reference AR client: what a headset app needs, in Python.

A headset app subscribes to ``<prefix>/<session>/event/*`` and decodes each payload as
the store's canonical JSON (one object per event, ``kind`` names it). What it shows:

* ``PolicyEvaluated.success`` — per grid point, blue (true) or red (false) circles;
* ``EntropyMapComputed.entropy`` — the heatmap over the grid (heatmap display);
* ``GuidanceSuggested.suggested_index`` / ``.point`` — the single highlighted point
  (``display`` says "heatmap" or "single");
* grid geometry from ``SessionStarted.task`` (``start``/``goal`` regions, rows x cols).

A late joiner asks the queryable ``<prefix>/<session>/state`` for the replayed state.
This client folds the events it receives into the session state and can render the
headset view live into a Rerun recording (the same ``SessionLogger`` as ``lfdlog view``).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable

from lfdlog.codec import decode
from lfdlog.replay import SessionState, apply

from .keys import Keys


class ARClient:
    def __init__(self, zs, keys: Keys, on_event: Callable[[object], None] | None = None, log: Callable[[str], None] = print) -> None:
        self.zs, self.keys, self.log = zs, keys, log
        self.state = SessionState()
        self.lock = threading.Lock()
        self.received: list[int] = []
        self.suggestions: list[int] = []
        self.dropped = 0
        self.ended = threading.Event()
        self.on_event = on_event
        # Subscribe first and hold live events until the history is in, so nothing
        # published in between is lost; events are applied once each, in seq order.
        self._live: list[bytes] | None = []
        self.sub = zs.declare_subscriber(keys.events, self._on_sample)
        self.token = zs.liveliness().declare_token(keys.alive("ar"))

    def catch_up(self, timeout_s: float = 10.0) -> int:
        """Fetch the events published before this client joined (asking again until the
        service answers or ``timeout_s`` passes); returns how many."""
        import time

        history: list[dict] | None = None
        deadline = time.time() + timeout_s
        while history is None and time.time() < deadline:
            for reply in self.zs.get(self.keys.history, timeout=1.0):
                try:
                    history = json.loads(reply.ok.payload.to_bytes())
                    break
                except Exception:  # noqa: BLE001 - an error reply carries no history
                    continue
            if history is None:
                time.sleep(0.1)  # no service reachable yet
        if history is None:
            self.log("ar: no service answered the history query; showing live events only")
            history = []
        with self.lock:
            live, self._live = self._live or [], None
        for item in history:
            self._apply_bytes(json.dumps(item, sort_keys=True, separators=(",", ":")).encode())
        for data in live:
            self._apply_bytes(data)
        return len(history)

    def _on_sample(self, sample) -> None:
        data = sample.payload.to_bytes()
        with self.lock:
            if self._live is not None:
                self._live.append(data)
                return
        self._apply_bytes(data)

    def _apply_bytes(self, data: bytes) -> None:
        try:
            event = decode(data)
        except ValueError as exc:
            self.dropped += 1
            self.log(f"ar: dropped an undecodable event: {exc}")
            return
        with self.lock:
            if event.seq <= self.state.last_seq:
                return  # already applied (history and live overlap)
            self.state = apply(self.state, event)
            self.received.append(event.seq)
            if event.kind == "GuidanceSuggested":  # type: ignore[attr-defined]
                self.suggestions.append(event.suggested_index)  # type: ignore[attr-defined]
            if self.on_event is not None:
                self.on_event(event)
        if event.kind == "SessionEnded":  # type: ignore[attr-defined]
            self.ended.set()

    def query_state(self, timeout_s: float = 5.0) -> dict | None:
        """The service's replayed state (for a client that joins late)."""
        for reply in self.zs.get(self.keys.state, timeout=timeout_s):
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except Exception:  # noqa: BLE001 - a reply error carries no state
                continue
        return None

    def close(self) -> None:
        self.token.undeclare()
        self.sub.undeclare()
