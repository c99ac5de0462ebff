"""Hosts on machines of their own that follow a study run live from session to session.

In a lab the joystick sits at the teacher's table and the robot's host beside the
robot, not on the coordinator's machine. ``lfdlog study run --hosts remote`` starts no
host itself: it puts each session's ``StudyCursor`` (``bridges.study.wire``) and waits for
a robot and a joystick host to join that session. ``StudyHostFollower`` is what such a
host runs (``python -m bridges.run robot --study ID --connect tcp/RUNNER:PORT``, the same
for ``joystick``): on each ``running`` cursor it opens its host on that session's keys
(closing the one before), on ``ended`` it closes it, on ``done`` it stops; when the run's
liveliness token goes (the run was killed) it leaves the session and waits for the
resumed run, whose cursors are newer by their start time. A cursor that
is malformed, of another study, or not newer than the last is refused with a log line
(keeping other peers off the cursor key is the access-control list's job).
"""

from __future__ import annotations

import secrets
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from ..keys import Keys, StudyKeys
from .wire import StudyCursor, read_cursor


class StudyHostFollower:
    """Opens ``make_host(keys, cursor)`` for each running session of study ``study_id``;
    the host it returns must have ``close()``. ``on_session`` (optional) runs on a thread
    of its own with the new host, e.g. to replay a joystick script into that session."""

    def __init__(self, zs, study_id: str, make_host: Callable[[Keys, StudyCursor], Any], log: Callable[[str], None] = print,
                 on_session: Callable[[Any, Keys, StudyCursor], None] | None = None, name: str = "host") -> None:
        self.zs, self.study, self.make_host, self.log, self.on_session, self.name = zs, StudyKeys(study_id), make_host, log, on_session, name
        self.lock = threading.Lock()
        self.cursor_n = (0, 0)  # the last cursor's (started_ns, n)
        self.host: Any = None
        self.session: str | None = None
        self.sessions: list[str] = []  # every session this host joined, in order
        self.done = threading.Event()
        self._closed = False
        # Besides its role's token, each host says which instance it is (``<role>-<id>``), so
        # the run can tell two robot hosts in one session apart (Zenoh merges equal tokens).
        self.instance = f"{name}-{secrets.token_hex(4)}"
        self._instance_token = None
        self._asks: list[threading.Thread] = []
        self.sub = zs.declare_subscriber(self.study.current, lambda s: self.on_cursor(s.payload.to_bytes()))
        # The run went away (killed, or its machine lost): leave its session; a resumed run's cursors bring the next.
        # Its token appearing (now or later: history) says it is reachable: ask where the study is then too.
        self.runner_sub = zs.liveliness().declare_subscriber(self.study.runner, self._on_runner, history=True)
        self._ask()  # joined late: where is the study now?

    def _ask(self) -> None:
        """Query the run's current cursor (a late joiner's, or once the run becomes
        reachable: a cursor put before this host was routed to the run is otherwise
        missed until the next one)."""
        try:
            for reply in self.zs.get(self.study.current, timeout=5.0):
                if reply.ok is not None:
                    self.on_cursor(reply.ok.payload.to_bytes())
        except zenoh.ZError:
            pass  # the session closed meanwhile (close())

    def on_cursor(self, data: bytes) -> None:
        cursor = read_cursor(data, self.study, self.log, self.name)
        if cursor is None:
            return
        with self.lock:
            if self._closed or cursor.order() <= self.cursor_n:
                return  # seen already (the query's answer and the put can both arrive), or older
            self.cursor_n = cursor.order()
            if cursor.state == "running" and cursor.session_id != self.session:
                self._close_host()
                keys = Keys(cursor.session_id, self.study.prefix)
                try:
                    host = self.make_host(keys, cursor)
                except Exception as exc:  # noqa: BLE001 - say why and wait for the next session (the run sees no host join)
                    self.log(f"{self.name}: cannot join session {cursor.session_id}: {type(exc).__name__}: {exc}")
                    return
                self.host, self.session = host, cursor.session_id
                self._instance_token = self.zs.liveliness().declare_token(keys.alive(self.instance))
                self.sessions.append(cursor.session_id)
                self.log(f"{self.name}: joined session {cursor.session_id} ({cursor.participant} {cursor.phase} trial {cursor.trial})")
                if self.on_session is not None:
                    threading.Thread(target=self.on_session, args=(self.host, keys, cursor), name=f"{self.name}-session", daemon=True).start()
            elif cursor.state in ("ended", "done") and cursor.session_id == self.session:
                self._close_host()
            if cursor.state == "done":
                self.done.set()

    def _on_runner(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            # Not on Zenoh's callback thread: a query there would wait on the thread that delivers its replies.
            with self.lock:  # started under the lock: close() never joins a thread not yet started
                if self._closed:
                    return
                self._asks = [a for a in self._asks if a.is_alive()]
                ask = threading.Thread(target=self._ask, name=f"{self.name}-ask", daemon=True)
                self._asks.append(ask)
                ask.start()
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            with self.lock:
                if self.host is not None:
                    self.log(f"{self.name}: the study run went away; waiting for it to resume")
                self._close_host()

    def _close_host(self) -> None:
        if self._instance_token is not None:
            self._instance_token.undeclare()
            self._instance_token = None
        if self.host is not None:
            self.host.close()
            self.log(f"{self.name}: left session {self.session}")
        self.host, self.session = None, None

    def leave(self, session: str) -> None:
        """Leave ``session`` now (this host cannot go on in it; the run sees it leave)."""
        with self.lock:
            if self.session == session:
                self._close_host()

    def current(self) -> tuple[Any, str | None]:
        """The host of the running session (None between sessions) and its session id."""
        with self.lock:
            return self.host, self.session

    def close(self) -> None:
        self.sub.undeclare()
        self.runner_sub.undeclare()
        with self.lock:
            self._closed = True
            self._close_host()
            asks = list(self._asks)
        for ask in asks:  # each query ends by its own timeout
            ask.join(timeout=10.0)
