"""Following the service's events: accept what the service published, nothing else.

The service publishes each event (exactly its stored bytes) on
``<prefix>/<session>/event/<Kind>`` with a Zenoh *attachment* holding the hash of the
event it published before (``GENESIS_HASH`` before the first): the *published chain*.
Device sample batches are recorded but not published, so the stored ``prev_hash`` of an
event may name a batch a consumer never saw; the attachment links what it does see.

``EventFollower`` accepts an event only when it is well-formed (size, depth, schema),
its key names its kind, it belongs to this session, its ``hash`` matches its content
under the session's canonical rule, and its attachment links it to the last event
accepted. A late joiner first takes the ``history`` queryable's reply (the same checks,
in order) and then the live events it held back meanwhile.

What this proves, and what not: a message put on an event key by another peer is
refused unless it is a well-formed, correctly hashed event that links to the chain head
and arrives before the service's own next event; such a race is then seen as a
``conflict`` when the real event arrives. Keeping other peers off the event keys
altogether is the access-control list's job (``bridges/examples/service-acl.json5``);
signatures over the chain head are issue 14 item 2, not done yet.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable

import zenoh

from lfdlog.codec import GENESIS_HASH, decode, digest, rule_of
from lfdlog.errors import LfdlogError
from lfdlog.events import Event
from lfdlog.wire import HistoryReply, WireError, decode_message, parse_bounded

from .keys import Keys

MAX_EVENT_BYTES = 64 << 20
MAX_EVENT_DEPTH = 10


class EventFollower:
    """Subscribes ``<prefix>/<session>/event/*`` and calls ``on_event`` once per accepted
    event, in order; refused ones are counted by reason in ``refused``."""

    def __init__(self, zs, keys: Keys, on_event: Callable[[Event], None], log: Callable[[str], None] = print, name: str = "follower") -> None:
        self.zs, self.keys, self.on_event, self.log, self.name = zs, keys, on_event, log, name
        self.lock = threading.RLock()
        self.rule: int | None = None
        self.last_seq = -1
        self.head = GENESIS_HASH
        self.seen: dict[int, str] = {}  # seq -> hash of every accepted event
        self.refused: Counter[str] = Counter()
        self.caught_up = threading.Event()
        # Held back until the history is in, so nothing published in between is lost.
        self._live: list[tuple[str, bytes, str | None]] | None = []
        self.sub = zs.declare_subscriber(keys.events, self._on_sample)

    # ------------------------------------------------------------------ input

    def _on_sample(self, sample) -> None:
        try:
            link = None if sample.attachment is None else sample.attachment.to_bytes().decode("ascii", "replace")
            item = (str(sample.key_expr), sample.payload.to_bytes(), link)
            with self.lock:
                if self._live is not None:
                    self._live.append(item)
                    return
                self.feed(*item)
        except Exception as exc:  # noqa: BLE001 - nothing a peer sends may raise out of a callback
            self._refuse("internal_error", f"{type(exc).__name__}: {exc}")

    def catch_up(self, timeout_s: float = 10.0) -> int:
        """Take the service's history (asking until it answers or ``timeout_s`` passes),
        then the live events held back; returns how many history events were accepted."""
        reply = None
        deadline = time.time() + timeout_s
        while reply is None and time.time() < deadline:
            for r in self.zs.get(self.keys.history, timeout=1.0):
                try:
                    reply = decode_message(r.ok.payload.to_bytes(), HistoryReply)
                    break
                except (WireError, AttributeError, TypeError) as exc:  # an error reply carries no history
                    self.log(f"{self.name}: refused a history reply: {exc}")
            if reply is None:
                time.sleep(0.1)  # no service reachable yet
        n = 0
        with self.lock:
            if reply is None:
                self.log(f"{self.name}: no service answered the history query; following live events only")
            elif reply.session_id != self.keys.session:
                self.log(f"{self.name}: refused a history of session {reply.session_id!r}")
            else:
                for stored in reply.events:
                    n += self._accept(str(stored.get("kind")), stored, self.head) is not None
            live, self._live = self._live or [], None
            for item in live:
                self.feed(*item)
        self.caught_up.set()
        return n

    def start_catch_up(self, timeout_s: float = 10.0) -> threading.Thread:
        """``catch_up`` on a background thread (hosts that must not wait for the service)."""
        def run() -> None:
            try:
                self.catch_up(timeout_s)
            except zenoh.ZError as exc:  # the host closed its Zenoh session while asking
                self.log(f"{self.name}: stopped catching up: {exc}")

        t = threading.Thread(target=run, name=f"{self.name}-catch-up", daemon=True)
        t.start()
        return t

    def feed(self, key: str, data: bytes, link: str | None) -> Event | None:
        """One published event (its key, bytes and attachment); the event if accepted."""
        with self.lock:
            try:
                stored = parse_bounded(data, MAX_EVENT_BYTES, MAX_EVENT_DEPTH)
            except WireError as exc:
                self._refuse(exc.reason.value, str(exc))
                return None
            kind = key.rsplit("/", 1)[-1]
            if stored.get("kind") != kind:
                self._refuse("wrong_key", f"a {stored.get('kind')!r} event on the {kind} key")
                return None
            return self._accept(kind, stored, link)

    # ------------------------------------------------------------------ checks

    def _refuse(self, reason: str, message: str) -> None:
        self.refused[reason] += 1
        self.log(f"{self.name}: ignored an event the service did not publish ({reason}): {message}")

    def _accept(self, kind: str, stored: dict, link: str | None) -> Event | None:
        seq = stored.get("seq")
        if stored.get("session_id") != self.keys.session:
            self._refuse("other_session", f"session {stored.get('session_id')!r}, not {self.keys.session!r}")
            return None
        try:
            rule = rule_of(stored) if kind == "SessionStarted" else self.rule
        except LfdlogError as exc:
            self._refuse("invalid", str(exc))
            return None
        if rule is None:
            self._refuse("unlinked", f"{kind} seq {seq} before the session's SessionStarted")
            return None
        try:
            intact = stored.get("hash") == digest(stored, rule)
        except (LfdlogError, ValueError) as exc:
            self._refuse("invalid", str(exc))
            return None
        if not intact:
            self._refuse("bad_hash", f"{kind} seq {seq}: the hash does not match the content")
            return None
        if not isinstance(seq, int) or isinstance(seq, bool):
            self._refuse("invalid", f"seq must be an integer, got {seq!r}")
            return None
        if seq <= self.last_seq:
            if self.seen.get(seq) != stored["hash"]:
                self._refuse("conflict", f"a second, different {kind} with seq {seq}")
            return None  # else: seen already (history and live overlap)
        if link != self.head or (seq == self.last_seq + 1 and stored.get("prev_hash") != self.head):
            self._refuse("unlinked", f"{kind} seq {seq} does not follow the last event published (seq {self.last_seq})")
            return None
        try:
            event = decode(stored)
        except (LfdlogError, ValueError) as exc:
            self._refuse("invalid", str(exc))
            return None
        if kind == "SessionStarted":
            self.rule = rule
        self.last_seq, self.head = seq, stored["hash"]
        self.seen[seq] = stored["hash"]
        self.on_event(event)
        return event

    def close(self) -> None:
        self.sub.undeclare()
