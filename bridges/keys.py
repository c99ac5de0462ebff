"""Key expressions of the live system, all under one prefix (default ``lfd``).

| key | from -> to | payload |
| --- | --- | --- |
| ``lfd/<session>/joystick`` | joystick host -> robot host, service | ``{"t_ns", "n", "axes": [x, y], "buttons": [start, stop, discard]}`` |
| ``lfd/<session>/robot/state`` | robot host -> service, AR client | ``{"t_ns", "n", "position": [x, y], "velocity": [vx, vy], "recording": bool}`` |
| ``lfd/<session>/robot/command`` | experimenter / simulated teacher -> robot host | ``{"reset": [x, y]}`` (place the end effector) |
| ``lfd/<session>/robot/demo`` | robot host -> service | ``{"samples": [[t, x, y], ...], "suggested_index": int or null}`` |
| ``lfd/<session>/robot/discard`` | robot host -> service | ``{"demo_id": int or null, "reason": str}`` (null: the last demo) |
| ``lfd/<session>/event/<Kind>`` | service -> everyone | one event, in the store's codec (canonical JSON) |
| ``lfd/<session>/state`` | queryable on the service | the replayed session state (``lfdlog replay --json``) |
| ``lfd/<session>/history`` | queryable on the service | every event published so far, as a JSON list of encoded events (late joiners) |
| ``lfd/<session>/alive/<host>`` | liveliness token per host | |

Events are published only after they are on disk. Device sample batches are recorded
but not republished (the devices publish their own samples).
"""

from __future__ import annotations

from dataclasses import dataclass

PREFIX = "lfd"


@dataclass(frozen=True)
class Keys:
    session: str
    prefix: str = PREFIX

    def _k(self, *parts: str) -> str:
        return "/".join((self.prefix, self.session) + parts)

    @property
    def joystick(self) -> str:
        return self._k("joystick")

    @property
    def robot_state(self) -> str:
        return self._k("robot", "state")

    @property
    def robot_command(self) -> str:
        return self._k("robot", "command")

    @property
    def robot_demo(self) -> str:
        return self._k("robot", "demo")

    @property
    def robot_discard(self) -> str:
        return self._k("robot", "discard")

    def event(self, kind: str) -> str:
        return self._k("event", kind)

    @property
    def events(self) -> str:
        return self._k("event", "*")

    @property
    def state(self) -> str:
        return self._k("state")

    @property
    def history(self) -> str:
        return self._k("history")

    def alive(self, host: str) -> str:
        return self._k("alive", host)

    @property
    def alive_all(self) -> str:
        return self._k("alive", "*")
