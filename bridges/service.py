"""The session service: the single writer of a live session.

It subscribes to the joystick and the robot host, appends device samples and the
teacher's demonstrations to the MCAP file through ``TeachingSession``, and publishes
every event on ``<prefix>/<session>/event/<Kind>`` only after it is on disk (exactly the
stored bytes, with the previous published event's hash as the attachment, see
``bridges.follow``). A queryable ``<prefix>/<session>/state`` answers late joiners with
the replayed state (``StateReply``), ``<prefix>/<session>/history`` with every event
published so far (``HistoryReply``).

Every inbound message is checked against its contract (``lfdlog.wire``) before anything
is appended; a refused one is logged, counted by reason and never written. A learner
failure after ``DemonstrationRecorded`` was appended is not a refusal: the recorded
events are published and the failure is counted as such. Gaps in the devices' sample
numbers (of accepted samples only) are counted. ``SessionEnded`` reports both.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from learner.loop import GuidanceSettings, LearnerSettings
from learner.task import TaskSpec
from lfdlog.codec import GENESIS_HASH
from lfdlog.errors import InvalidInputError
from lfdlog.events import DEVICE_KINDS, Envelope, SessionEnded, SessionStarted
from lfdlog.mapping import session_header
from lfdlog.replay import SessionState
from lfdlog.session import TeachingSession
from lfdlog.signing import HostKey
from lfdlog.store import SessionWriter
from lfdlog.wire import (
    DemoMessage,
    DiscardMessage,
    DropReason,
    HeadsetCalibration,
    HeadsetDrawReport,
    JoystickSample,
    RobotState,
    StateReply,
    WireError,
    WireMessage,
    decode_message,
    encode_history,
    encode_message,
)

from .headset.reports import ReportGate
from .keys import Keys

# The inbox's tags and the message type each key carries.
MESSAGES: dict[str, type[WireMessage]] = {
    "joystick": JoystickSample, "robot": RobotState, "demo": DemoMessage, "discard": DiscardMessage,
    "calibration": HeadsetCalibration, "drew": HeadsetDrawReport,
}
HEADSET_GRACE_S = 2.0  # s the service waits at the end for the headset's report of the last display


class PublishingLog:
    """The session's event log in the service: appends through the writer and keeps
    what was appended (stored bytes included) until the service publishes it, so events
    appended before a failure are published too. ``SessionEnded`` gets the service's
    counts (``end_fields()``: drops by reason, learner failures), which the teaching
    session does not know."""

    def __init__(self, writer: SessionWriter) -> None:
        self.writer = writer
        self.pending: list[tuple[Envelope, bytes]] = []
        self.end_fields: Callable[[], dict[str, Any]] = dict

    def append(self, event: Envelope, time_ns: int | None = None) -> Envelope:
        if isinstance(event, SessionEnded):
            event = event.model_copy(update=self.end_fields())
        sealed, data = self.writer.append_encoded(event, time_ns)
        self.pending.append((sealed, data))
        return sealed

    def sign_head(self) -> Envelope | None:
        return self.writer.sign_head()  # recorded, not published (consumers link by the attachment)

    def take(self) -> list[tuple[Envelope, bytes]]:
        out, self.pending = self.pending, []
        return out


class SessionService:
    def __init__(
        self,
        zs,
        keys: Keys,
        out: str | Path,
        task: TaskSpec | None,
        learner: LearnerSettings = LearnerSettings(),
        guidance: GuidanceSettings = GuidanceSettings(),
        max_demos: int = 20,
        source: str = "human",
        log: Callable[[str], None] = print,
        signer: HostKey | None = None,
        headset_key: str | None = None,
        shown_events: bool = False,
        header: SessionStarted | dict[str, Any] | None = None,
    ) -> None:
        """``header``: the session header (``lfdlog.mapping.session_header``; ``task``,
        ``learner``, ``guidance``, ``headset_key`` and ``shown_events`` are then its own:
        leave them out), or ``TeachingSession.start``'s header fields (a study's participant,
        phase, condition, notes...) for a header of ``task``, ``learner`` and ``guidance``;
        default a plain live session."""
        if not isinstance(header, SessionStarted):
            if task is None:
                raise InvalidInputError("a session service needs a task, or a whole session header")
            fields = {"participant": "live", "condition": f"live {source}", "shown_events": shown_events, "headset_key": headset_key} | dict(header or {})
            header = session_header(task, learner, guidance, **fields)
        headset_key = header.headset_key
        self.zs, self.keys, self.log = zs, keys, log
        # The headset host's ed25519 public key (hex): only reports it signed are recorded.
        self.headset_key = headset_key
        self.headset = ReportGate(keys.session, headset_key)
        self.kinds: dict[int, str] = {}  # seq -> kind of every published event (what a drawing may name)
        self.max_demos = max_demos
        self.source = source
        self.inbox: queue.Queue = queue.Queue()
        self.state_lock = threading.Lock()
        self.dropped_by_reason: Counter[str] = Counter()
        self.learner_failures = 0
        self.missed: dict[str, int] = {"JoystickSampled": 0, "RobotStateSampled": 0}
        self._last_n: dict[str, int] = {}
        self.published = 0
        self.history: list[bytes] = []
        self._head = GENESIS_HASH  # hash of the last published event (the attachment)
        self.writer = SessionWriter(out, keys.session, signer=signer)
        self.events = PublishingLog(self.writer)
        self.events.end_fields = lambda: {
            "dropped_by_reason": dict(sorted(self.dropped_by_reason.items())),
            "learner_failures": self.learner_failures,
        }
        self.session = TeachingSession(self.events, header)
        self._publish_pending()
        self.subs = [
            zs.declare_subscriber(keys.joystick, lambda s: self.inbox.put(("joystick", s))),
            zs.declare_subscriber(keys.robot_state, lambda s: self.inbox.put(("robot", s))),
            zs.declare_subscriber(keys.robot_demo, lambda s: self.inbox.put(("demo", s))),
            zs.declare_subscriber(keys.robot_discard, lambda s: self.inbox.put(("discard", s))),
            zs.declare_subscriber(keys.headset_calibration, lambda s: self.inbox.put(("calibration", s))),
            zs.declare_subscriber(keys.headset_drew, lambda s: self.inbox.put(("drew", s))),
            zs.liveliness().declare_subscriber(keys.alive_all, self._on_liveliness),
        ]
        self.queryable = zs.declare_queryable(keys.state, self._on_query)
        self.history_queryable = zs.declare_queryable(keys.history, self._on_history)
        self.token = zs.liveliness().declare_token(keys.alive("service"))
        self.stop_requested = threading.Event()

    @property
    def dropped(self) -> int:
        """Inbound messages refused (never written), all reasons together."""
        return sum(self.dropped_by_reason.values())

    # ------------------------------------------------------------------ wire

    def _publish_pending(self) -> None:
        """Publish what was appended since the last call (never device batches), in order."""
        for e, data in self.events.take():
            with self.state_lock:
                if e.kind in DEVICE_KINDS:
                    continue
                self.history.append(data)
                self.kinds[e.seq] = e.kind  # type: ignore[attr-defined]
                link, self._head = self._head, e.hash
            # Reliable and never dropped under load: a headset must see every suggestion.
            self.zs.put(self.keys.event(e.kind), data, attachment=link.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
            self.published += 1

    @property
    def state(self) -> SessionState:
        """The session's own state (the fold of what it appended); no second copy here."""
        return self.session.state

    def _on_query(self, query) -> None:
        with self.state_lock:
            reply = StateReply(session_id=self.keys.session, head_hash=self._head, state=self.state.summary())
        query.reply(self.keys.state, encode_message(reply))

    def _on_history(self, query) -> None:
        with self.state_lock:
            items = list(self.history)
        query.reply(self.keys.history, encode_history(self.keys.session, items))

    def _on_liveliness(self, sample) -> None:
        host = str(sample.key_expr).rsplit("/", 1)[-1]
        self.log(f"service: host {host} {'joined' if sample.kind == zenoh.SampleKind.PUT else 'left'}")

    # ------------------------------------------------------------------ work

    def _drop(self, what: str, reason: DropReason, exc: Exception) -> None:
        self.dropped_by_reason[reason.value] += 1
        self.log(f"service: dropped a {what} message ({reason.value}): {exc}")

    def _sample(self, kind: str, msg: JoystickSample | RobotState) -> None:
        if isinstance(msg, JoystickSample):
            self.writer.add_sample(kind, msg.t_ns, sample_number=msg.n, axes=msg.axes, buttons=msg.buttons)
        else:
            self.writer.add_sample(kind, msg.t_ns, sample_number=msg.n, position=msg.position, velocity=msg.velocity)
        # Only accepted samples count for the gaps (a refused one never moves the count).
        last = self._last_n.get(kind)
        if last is not None and msg.n > last + 1:
            self.missed[kind] += msg.n - last - 1
        self._last_n[kind] = msg.n

    def _apply(self, msg: WireMessage) -> None:
        if isinstance(msg, JoystickSample):
            self._sample("JoystickSampled", msg)
        elif isinstance(msg, RobotState):
            self._sample("RobotStateSampled", msg)
        elif isinstance(msg, DemoMessage):
            self.session.record_demonstration(np.asarray(msg.samples, float), self.source, msg.suggested_index)
        elif isinstance(msg, DiscardMessage):
            demo_id = msg.demo_id
            if demo_id is None:
                with self.state_lock:
                    active = self.state.active_demos
                if not active:
                    raise InvalidInputError("nothing to discard")
                demo_id = active[-1].demo_id
            self.session.discard(demo_id, msg.reason)
        elif isinstance(msg, (HeadsetCalibration, HeadsetDrawReport)):
            self._headset(msg)

    def _headset(self, msg: HeadsetCalibration | HeadsetDrawReport) -> None:
        """Record a headset report that ``bridges.headset.reports.ReportGate`` accepts."""
        if self.session.ended:
            raise InvalidInputError("the session has ended")
        with self.state_lock:
            event = self.headset.check(msg, self.kinds)
        # Through the session, so its state (and the state queryable) holds the report too.
        self.session.record_report(event)

    def handle(self, what: str, sample) -> None:
        """Process one inbound message: check its contract, then apply it. Nothing
        raises out of here; refusals are counted by reason."""
        try:
            msg = decode_message(sample.payload.to_bytes(), MESSAGES[what])
        except WireError as exc:
            self._drop(what, exc.reason, exc)
            return
        except Exception as exc:  # noqa: BLE001 - a peer's bytes must never stop the service
            self._drop(what, DropReason.INTERNAL_ERROR, exc)
            return
        try:
            self._apply(msg)
        except Exception as exc:  # noqa: BLE001
            recorded = [e for e, _ in self.events.pending]
            if recorded:
                # The message was good and is on disk; what failed came after it.
                self.learner_failures += 1
                kinds = ", ".join(f"{e.kind} seq {e.seq}" for e in recorded)
                self.log(f"service: recorded {kinds}, then failed: {type(exc).__name__}: {exc}")
            elif isinstance(exc, WireError):
                self._drop(what, exc.reason, exc)
            elif isinstance(exc, InvalidInputError):
                self._drop(what, DropReason.REFUSED, exc)
            else:
                self._drop(what, DropReason.INTERNAL_ERROR, exc)
                self.log(traceback.format_exc())
        finally:
            self._publish_pending()

    @property
    def done(self) -> bool:
        return self.session.ended or self.session.reached or self.session.n_active >= self.max_demos

    def run(self, timeout_s: float | None = None) -> None:
        """Serve until the session is done (reached, or ``max_demos``) or ``stop()``."""
        deadline = None if timeout_s is None else time.time() + timeout_s
        while not self.done and not self.stop_requested.is_set():
            if deadline is not None and time.time() > deadline:
                break
            try:
                what, sample = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            self.handle(what, sample)
        # Drain what already arrived (samples of the last demo), then end. With a headset,
        # wait a moment for its report of the last display (it is drawn after the events
        # are published), so the recording holds what the headset showed at the end.
        grace = time.time() + (HEADSET_GRACE_S if self.headset_key is not None else 0.0)
        while True:
            waiting = time.time() < grace and not self._last_display_reported()
            try:
                what, sample = self.inbox.get(timeout=0.05) if waiting else self.inbox.get_nowait()
            except queue.Empty:
                if waiting:
                    continue
                break
            if what in ("joystick", "robot", "calibration", "drew"):
                self.handle(what, sample)

    def _last_display_reported(self) -> bool:
        shown = self.state.shown
        drawn = self.state.drawn
        return shown is None or (drawn is not None and drawn.evaluation_seq == shown.evaluation_seq and drawn.display == shown.display)

    def stop(self) -> None:
        self.stop_requested.set()

    def close(self, reason: str | None = None) -> None:
        """End the session (reporting missed samples and refused messages by reason),
        publish the end, finalize the file."""
        if not self.session.ended:
            if reason is None:
                reason = "reached 90 % of the grid" if self.session.reached else (
                    f"{self.session.n_active} demonstrations" if self.session.n_active >= self.max_demos else "stopped"
                )
            missed = sum(self.missed.values())
            if missed or self.dropped:
                reason += f"; {missed} device samples missed, {self.dropped} malformed messages dropped"
            if self.dropped:
                reason += " (" + ", ".join(f"{k} {v}" for k, v in sorted(self.dropped_by_reason.items())) + ")"
            if self.learner_failures:
                reason += f"; the learner failed after {self.learner_failures} recorded messages"
            try:
                self.session.end(reason, missed_samples=self.missed, dropped_messages=self.dropped)
            finally:
                self._publish_pending()
        self._release()

    def abandon(self) -> None:
        """Finalize the file *without* ending the session (an interrupted study run: the
        resumed run sets the unfinished session aside and records it again)."""
        self._release()

    def _release(self) -> None:
        self.writer.close()
        self.token.undeclare()
        self.queryable.undeclare()
        self.history_queryable.undeclare()
        for s in self.subs:
            s.undeclare()
