"""Live bridges over real Zenoh sessions on 127.0.0.1 (peer mode, no multicast)."""

from __future__ import annotations

import json
import socket
import time

import numpy as np

from bridges.keys import Keys
from bridges.net import open_session
from bridges.run import launch
from bridges.service import SessionService
from lfdlog.replay import fold
from lfdlog.store import SessionReader, verify

DEVICE = ("JoystickSampled", "RobotStateSampled")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_end_to_end_with_real_processes(maze_libraries, tmp_path) -> None:
    _, cache, _ = maze_libraries
    out, state_out = tmp_path / "live.mcap", tmp_path / "ar.json"
    rc = launch(str(out), 2, "e2e00001", time_scale=0.1, state_out=str(state_out), cache=str(cache), timeout_s=240)
    assert rc == 0
    n, problem, end = verify(out)
    assert problem is None and end.complete
    events = list(SessionReader(out).events())
    kinds = [e.kind for e in events]
    assert kinds.count("DemonstrationRecorded") == 2 and kinds[-1] == "SessionEnded"
    assert kinds.count("JoystickSampled") > 0 and kinds.count("RobotStateSampled") > 0
    # Joystick -> robot host -> service: the demos are the robot's recorded paths.
    demo = next(e for e in events if e.kind == "DemonstrationRecorded")
    assert len(demo.samples) > 50 and demo.source == "simulated"
    ar = json.loads(state_out.read_text())
    published = [e.seq for e in events if e.kind not in DEVICE]
    assert ar["received"] == published  # the AR client got every event; all of them are in the file
    assert ar["suggestions"] == [e.suggested_index for e in events if e.kind == "GuidanceSuggested"]
    replayed = fold(events).summary()
    for part in ("evaluation", "entropy", "suggestion", "demos", "ended"):
        assert ar["state"][part] == replayed[part], part  # replaying the MCAP gives the AR client's state
    assert "missed" not in events[-1].reason


def test_malformed_messages_are_dropped_not_written(maze_libraries, tmp_path) -> None:
    task, _, libs = maze_libraries
    port = free_port()
    keys = Keys("bad00001")
    zs = open_session([f"tcp/127.0.0.1:{port}"], [])
    other = open_session([], [f"tcp/127.0.0.1:{port}"])
    out = tmp_path / "s.mcap"
    service = SessionService(zs, keys, out, task, max_demos=5, log=lambda m: None)
    try:
        time.sleep(0.5)
        good_demo = libs["expert"].demo(0)
        bad_nan = good_demo.copy()
        bad_nan[3, 1] = np.nan
        messages = [
            (keys.joystick, b"not json"),
            (keys.joystick, b"[1, 2]"),
            (keys.joystick, json.dumps({"t_ns": 1, "n": 1, "axes": ["x", 0]}).encode()),
            (keys.robot_state, json.dumps({"t_ns": 1}).encode()),
            (keys.robot_demo, json.dumps({"samples": []}).encode()),
            (keys.robot_demo, json.dumps({"samples": json.loads(json.dumps(bad_nan.tolist(), allow_nan=True))}, allow_nan=True).encode()),
            (keys.robot_discard, json.dumps({"demo_id": 9}).encode()),
            (keys.robot_demo, json.dumps({"samples": good_demo.tolist(), "suggested_index": None}).encode()),
        ]
        for key, payload in messages:
            other.put(key, payload)
        deadline = time.time() + 30
        while time.time() < deadline and (service.session.n_active < 1 or service.dropped < 7):
            try:
                what, sample = service.inbox.get(timeout=0.1)
            except Exception:  # noqa: BLE001
                continue
            service.handle(what, sample)
        assert service.dropped == 7 and service.session.n_active == 1
    finally:
        service.close("test over")
        other.close()
        zs.close()
    assert verify(out)[1] is None
    kinds = [e.kind for e in SessionReader(out).events()]
    assert kinds.count("DemonstrationRecorded") == 1 and "JoystickSampled" not in kinds
    assert "7 malformed messages dropped" in list(SessionReader(out).events())[-1].reason


def test_keys_are_under_one_prefix() -> None:
    k = Keys("abc")
    assert {k.joystick, k.robot_state, k.robot_command, k.robot_demo, k.event("ModelFitted"), k.state, k.alive("robot")} == {
        "lfd/abc/joystick", "lfd/abc/robot/state", "lfd/abc/robot/command", "lfd/abc/robot/demo",
        "lfd/abc/event/ModelFitted", "lfd/abc/state", "lfd/abc/alive/robot",
    }
