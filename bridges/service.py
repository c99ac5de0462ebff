"""The session service: the single writer of a live session.

It subscribes to the joystick and the robot host, appends device samples and the
teacher's demonstrations to the MCAP file through ``TeachingSession``, and publishes
every event on ``<prefix>/<session>/event/<Kind>`` only after it is on disk. A queryable
``<prefix>/<session>/state`` answers late joiners with the replayed state. A malformed
message on any key is reported and dropped, never written; gaps in the devices' sample
numbers are counted and reported when the session ends.
"""

from __future__ import annotations

import json
import queue
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from learner.loop import GuidanceSettings, LearnerSettings
from learner.task import TaskSpec
from lfdlog.codec import encode
from lfdlog.errors import InvalidInputError
from lfdlog.events import Envelope
from lfdlog.replay import SessionState
from lfdlog.session import TeachingSession
from lfdlog.store import SessionWriter

from .keys import Keys
from .net import payload_json


class SessionService:
    def __init__(
        self,
        zs,
        keys: Keys,
        out: str | Path,
        task: TaskSpec,
        learner: LearnerSettings = LearnerSettings(),
        guidance: GuidanceSettings = GuidanceSettings(),
        max_demos: int = 20,
        source: str = "human",
        log: Callable[[str], None] = print,
    ) -> None:
        self.zs, self.keys, self.log = zs, keys, log
        self.max_demos = max_demos
        self.source = source
        self.inbox: queue.Queue = queue.Queue()
        self.state_lock = threading.Lock()
        self.dropped = 0
        self.missed: dict[str, int] = {"JoystickSampled": 0, "RobotStateSampled": 0}
        self._last_n: dict[str, int] = {}
        self.published = 0
        self.history: list[bytes] = []
        self.writer = SessionWriter(out, keys.session)
        self.session = TeachingSession.start(self.writer, task, learner, guidance, participant="live", condition=f"live {source}")
        self._publish([self.session.header])
        self.subs = [
            zs.declare_subscriber(keys.joystick, lambda s: self.inbox.put(("joystick", s))),
            zs.declare_subscriber(keys.robot_state, lambda s: self.inbox.put(("robot", s))),
            zs.declare_subscriber(keys.robot_demo, lambda s: self.inbox.put(("demo", s))),
            zs.declare_subscriber(keys.robot_discard, lambda s: self.inbox.put(("discard", s))),
            zs.liveliness().declare_subscriber(keys.alive_all, self._on_liveliness),
        ]
        self.queryable = zs.declare_queryable(keys.state, self._on_query)
        self.history_queryable = zs.declare_queryable(keys.history, self._on_history)
        self.token = zs.liveliness().declare_token(keys.alive("service"))
        self.stop_requested = threading.Event()

    # ------------------------------------------------------------------ wire

    def _publish(self, events: list[Envelope]) -> None:
        for e in events:
            data = encode(e)
            self.history.append(data)
            # Reliable and never dropped under load: a headset must see every suggestion.
            self.zs.put(self.keys.event(e.kind), data, congestion_control=zenoh.CongestionControl.BLOCK)  # type: ignore[attr-defined]
            self.published += 1

    @property
    def state(self) -> SessionState:
        """The session's own state (the fold of what it appended); no second copy here."""
        return self.session.state

    def _on_query(self, query) -> None:
        with self.state_lock:
            summary = self.state.summary()
        query.reply(self.keys.state, json.dumps(summary).encode())

    def _on_history(self, query) -> None:
        with self.state_lock:
            items = list(self.history)
        query.reply(self.keys.history, b"[" + b",".join(items) + b"]")

    def _on_liveliness(self, sample) -> None:
        host = str(sample.key_expr).rsplit("/", 1)[-1]
        self.log(f"service: host {host} {'joined' if sample.kind == zenoh.SampleKind.PUT else 'left'}")

    # ------------------------------------------------------------------ work

    def _sample(self, kind: str, msg: dict) -> None:
        t_ns, n = int(msg["t_ns"]), int(msg["n"])
        last = self._last_n.get(kind)
        if last is not None and n > last + 1:
            self.missed[kind] += n - last - 1
        self._last_n[kind] = n
        if kind == "JoystickSampled":
            axes = [float(a) for a in msg["axes"]]
            buttons = [int(b) for b in msg.get("buttons", [])]
            if not all(np.isfinite(axes)):
                raise ValueError("axes must be finite")
            self.writer.add_sample(kind, t_ns, sample_number=n, axes=axes, buttons=buttons)
        else:
            pos = [float(x) for x in msg["position"]]
            vel = [float(x) for x in msg.get("velocity", [])]
            if not all(np.isfinite(pos + vel)):
                raise ValueError("position and velocity must be finite")
            self.writer.add_sample(kind, t_ns, sample_number=n, position=pos, velocity=vel)

    def handle(self, what: str, sample) -> None:
        """Process one inbound message; malformed ones are reported and dropped."""
        try:
            msg = payload_json(sample)
            if what == "joystick":
                self._sample("JoystickSampled", msg)
            elif what == "robot":
                self._sample("RobotStateSampled", msg)
            elif what == "demo":
                samples = np.asarray(msg["samples"], float)
                suggested = msg.get("suggested_index")
                self._publish(self.session.record_demonstration(samples, self.source, suggested))
            elif what == "discard":
                demo_id = msg.get("demo_id")
                if demo_id is None:
                    active = self.state.active_demos
                    if not active:
                        raise InvalidInputError("nothing to discard")
                    demo_id = active[-1].demo_id
                self._publish(self.session.discard(int(demo_id), str(msg.get("reason", ""))))
        except (ValueError, KeyError, TypeError, InvalidInputError) as exc:
            self.dropped += 1
            self.log(f"service: dropped a malformed {what} message: {exc}")

    @property
    def done(self) -> bool:
        return self.session.ended or self.session.reached or self.session.n_active >= self.max_demos

    def run(self, timeout_s: float | None = None) -> None:
        """Serve until the session is done (reached, or ``max_demos``) or ``stop()``."""
        import time

        deadline = None if timeout_s is None else time.time() + timeout_s
        while not self.done and not self.stop_requested.is_set():
            if deadline is not None and time.time() > deadline:
                break
            try:
                what, sample = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            self.handle(what, sample)
        # Drain what already arrived (samples of the last demo), then end.
        while True:
            try:
                what, sample = self.inbox.get_nowait()
            except queue.Empty:
                break
            if what in ("joystick", "robot"):
                self.handle(what, sample)

    def stop(self) -> None:
        self.stop_requested.set()

    def close(self, reason: str | None = None) -> None:
        """End the session (reporting missed samples), publish the end, finalize the file."""
        if not self.session.ended:
            if reason is None:
                reason = "reached 90 % of the grid" if self.session.reached else (
                    f"{self.session.n_active} demonstrations" if self.session.n_active >= self.max_demos else "stopped"
                )
            missed = sum(self.missed.values())
            if missed or self.dropped:
                reason += f"; {missed} device samples missed, {self.dropped} malformed messages dropped"
            self._publish([self.session.end(reason, missed_samples=self.missed, dropped_messages=self.dropped)])
        self.writer.close()
        self.token.undeclare()
        self.queryable.undeclare()
        self.history_queryable.undeclare()
        for s in self.subs:
            s.undeclare()
