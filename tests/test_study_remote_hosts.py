"""A study run live with its robot and joystick hosts on machines of their own
(``lfdlog study run --hosts remote``; ``python -m bridges.run robot|joystick --study``):
real processes over real Zenoh on 127.0.0.1. The hosts are started once, follow the
study's cursor from session to session, and stop when the run does."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bridges.study.hosts import StudyHostFollower
from lfdlog.events import SessionEnded
from lfdlog.store.reader import SessionReader
from lfdlog.store.verdict import check_session

from .test_bridges import free_port
from .test_study_live import PLAN, lfdlog_cmd
from .waiting import GENEROUS_S, linked, wait_until

# One demo as a gamepad would send it: idle, start, 120 samples to the right, stop, idle.
ROWS = [([0.0, 0.0], [0, 0, 0, 0])] * 30 + [([0.0, 0.0], [1, 0, 0, 0])] + [([1.0, 0.2], [0, 0, 0, 0])] * 120
ROWS += [([0.0, 0.0], [0, 1, 0, 0])] + [([0.0, 0.0], [0, 0, 0, 0])] * 80


def host(role: str, study: str, endpoint: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bridges.run", role, "--study", study, "--connect", endpoint, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_remote_hosts_follow_the_study_from_session_to_session(tmp_path):
    script = tmp_path / "teacher.jsonl"
    script.write_text("".join(json.dumps({"axes": a, "buttons": b}) + "\n" for a, b in ROWS))
    plan = tmp_path / "p.toml"
    plan.write_text(PLAN.replace("max_demos = 2", "max_demos = 5"))
    out, port, robot_port = tmp_path / "study", free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run = subprocess.Popen(lfdlog_cmd("study", "run", str(plan), "--out", str(out), "--go", "auto", "--hosts", "remote", "--listen", endpoint,
                                      "--stop-after", "2", "--unsigned", "--quiet"),
                           stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hosts = []
    try:
        assert endpoint in run.stdout.readline()  # type: ignore[union-attr]  # "study zenoh: ..." : listening
        hosts.append(host("robot", "live2", endpoint, "--listen", f"tcp/127.0.0.1:{robot_port}"))
        hosts.append(host("joystick", "live2", endpoint, "--connect", f"tcp/127.0.0.1:{robot_port}", "--script", str(script),
                          "--time-scale", "0.2", "--wait", "0.3"))
        stdout, stderr = run.communicate(timeout=600)
        assert run.returncode == 0, stderr[-3000:]
        logs = []
        for p in hosts:  # the run's last cursor says done: the hosts stop by themselves
            _, err = p.communicate(timeout=GENEROUS_S)
            assert p.returncode == 0, err[-2000:]
            logs.append(err)
    finally:
        for p in [run, *hosts]:
            if p.poll() is None:
                p.kill()
    names = ["P1.baseline.1", "P1.training.1"]
    ids = []
    for name in names:
        path = out / "sessions" / f"{name}.mcap"
        assert check_session(path).status == "intact", name
        events = list(SessionReader(path).events())
        end = events[-1]
        assert isinstance(end, SessionEnded) and end.reason.startswith("the teacher said done") and end.n_demos == 1, (name, end.reason)
        assert "hosts on their own machines" in events[0].notes
        assert any(e.kind == "RobotStateSampled" for e in events) and any(e.kind == "JoystickSampled" for e in events)
        ids.append(events[0].session_id)
    robot_log, joystick_log = logs
    for sid in ids:  # each host joined each session once, in order, and left it
        assert robot_log.count(f"robot: joined session {sid}") == 1 and joystick_log.count(f"joystick: joined session {sid}") == 1
        assert f"robot: left session {sid}" in robot_log
    assert robot_log.index(ids[0]) < robot_log.index(ids[1])


def test_a_run_with_remote_hosts_that_never_come_leaves_the_session_unfinished(tmp_path):
    plan = tmp_path / "p.toml"
    plan.write_text(PLAN)
    out = tmp_path / "study"
    run = subprocess.run(lfdlog_cmd("study", "run", str(plan), "--out", str(out), "--go", "auto", "--hosts", "remote", "--host-timeout", "2",
                                    "--unsigned"), stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=600)
    assert run.returncode == 2 and "no joystick and no robot host joined P1.baseline.1.mcap within 2 s" in run.stderr, run.stderr[-2000:]
    v = check_session(out / "sessions" / "P1.baseline.1.mcap")
    assert v.status == "cut off" and not v.ended  # finalized, never ended: set aside when the run resumes
    refused = subprocess.run(lfdlog_cmd("study", "run", str(plan), "--out", str(out), "--go", "auto", "--hosts", "remote", "--teacher", "simulated"),
                             stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and "the joystick host decides who teaches" in refused.stderr, refused.stderr[-2000:]


def test_a_host_follower_joins_running_sessions_and_refuses_hostile_cursors():
    from bridges.keys import StudyKeys
    from bridges.net import open_session
    from bridges.study.wire import CursorPublisher, StudyCursor
    from lfdlog.wire import encode_message

    port = free_port()
    runner, other = open_session([f"tcp/127.0.0.1:{port}"], []), open_session([], [f"tcp/127.0.0.1:{port}"])
    opened: list[str] = []
    closed: list[str] = []
    logs: list[str] = []

    class Host:
        def __init__(self, keys) -> None:
            if keys.session == "sess0bad":
                raise ValueError("unknown task 'custom' on this machine")
            self.session = keys.session
            opened.append(keys.session)

        def close(self) -> None:
            closed.append(self.session)

    pub = CursorPublisher(runner, StudyKeys("s1"))
    where = dict(participant="P1", phase="baseline", trial=1, display="heatmap", task="maze")
    try:
        linked(runner, other)  # else the late joiner's query reaches nobody
        pub.publish(session_id="sess0001", state="running", **where)
        # The queryable's declaration reaches the other peer after the link is up: on a loaded
        # machine (seen once under -n 2) the follower's one query went to nobody before it did.
        wait_until(lambda: any(r.ok is not None for r in other.get(pub.keys.current, timeout=5.0)),
                   "the publisher's queryable, seen from the late joiner's peer")
        follower = StudyHostFollower(other, "s1", lambda keys, cursor: Host(keys), log=logs.append, name="robot")
        try:
            assert opened == ["sess0001"] and follower.current()[1] == "sess0001"  # joined late: asked the queryable
            good = StudyCursor(study_id="s1", n=7, session_id="sess0666", state="running", **where)
            for data in (b"{" * 50, encode_message(good.model_copy(update={"study_id": "s2"})),
                         encode_message(good.model_copy(update={"n": 1})),  # older than the last
                         encode_message(good)[:-1] + b', "x": 1}'):
                other.put(StudyKeys("s1").current, data)
            # Puts from one session arrive in order: once the last is refused, all were handled.
            wait_until(lambda: sum("refused" in m for m in logs) >= 3, "the hostile cursors' refusals")
            assert opened == ["sess0001"] and sum("refused" in m for m in logs) == 3
            pub.publish(session_id="sess0001", state="ended", **where)
            pub.publish(session_id="sess0002", state="running", **where)
            wait_until(lambda: opened == ["sess0001", "sess0002"], "the follower to join the next session")
            assert opened == ["sess0001", "sess0002"] and closed == ["sess0001"]
            pub.publish(session_id="sess0bad", state="running", **where)  # a host that cannot join says why and waits
            wait_until(lambda: any("cannot join session sess0bad" in m for m in logs), "the follower to say it cannot join")
            assert any("cannot join session sess0bad: ValueError: unknown task" in m for m in logs)
            assert closed == ["sess0001", "sess0002"] and follower.current() == (None, None)
            pub.publish(session_id="sess0bad", state="done", **where)
            assert follower.done.wait(GENEROUS_S) and opened == ["sess0001", "sess0002"]
        finally:
            follower.close()
    finally:
        pub.close()
        other.close()
        runner.close()


def test_a_host_that_started_before_the_run_joins_its_running_session():
    """A host started before the run (its machine was up first): its first query reaches
    nobody, and the run's first cursor is put as the run starts, before the host's retry
    has linked the two (Zenoh retries a connect endpoint about every half second), so that
    put is lost too. The run's liveliness token arriving with the link makes the host ask
    again, and it joins the running session without waiting for the next cursor."""
    from bridges.keys import StudyKeys
    from bridges.net import open_session
    from bridges.study.wire import CursorPublisher

    port = free_port()
    opened: list[str] = []

    class Host:
        def __init__(self, keys) -> None:
            opened.append(keys.session)

        def close(self) -> None:
            pass

    hostside = open_session([], [f"tcp/127.0.0.1:{port}"])  # the run is not there yet
    follower = StudyHostFollower(hostside, "s3", lambda keys, cursor: Host(keys), log=lambda _m: None, name="robot")
    runner = pub = None
    try:
        assert opened == [] and follower.current() == (None, None)  # nobody to ask yet
        runner = open_session([f"tcp/127.0.0.1:{port}"], [])
        pub = CursorPublisher(runner, StudyKeys("s3"))
        pub.publish(session_id="sess0301", state="running", participant="P1", phase="baseline", trial=1, display="heatmap", task="maze")
        wait_until(lambda: opened == ["sess0301"], "the host to join the running session once linked to the run")
        assert follower.current()[1] == "sess0301"
    finally:
        follower.close()
        if pub is not None:
            pub.close()
        for z in (hostside, runner):
            if z is not None:
                z.close()


def test_hosts_leave_a_killed_runs_session_and_follow_the_resumed_run():
    """A killed run's hosts leave its session when its liveliness token goes; the resumed
    run counts its cursors from 1 again and is followed (newer by its start time), while a
    replayed cursor of the killed run is not."""
    from bridges.keys import StudyKeys
    from bridges.net import open_session
    from bridges.study.wire import CursorPublisher

    port = free_port()
    runner, other = open_session([f"tcp/127.0.0.1:{port}"], []), open_session([], [f"tcp/127.0.0.1:{port}"])
    opened: list[str] = []
    closed: list[str] = []

    class Host:
        def __init__(self, keys) -> None:
            self.session = keys.session
            opened.append(keys.session)

        def close(self) -> None:
            closed.append(self.session)

    where = dict(participant="P1", phase="baseline", trial=1, display="heatmap", task="maze")
    first = CursorPublisher(runner, StudyKeys("s1"))
    logs: list[str] = []
    linked(runner, other)
    follower = StudyHostFollower(other, "s1", lambda keys, cursor: Host(keys), log=logs.append)
    second = None
    try:
        first.publish(session_id="sess0001", state="running", **where)
        old = first.last
        wait_until(lambda: opened == ["sess0001"], "the follower to join the first session")
        first.close()  # the run is killed: its token goes
        wait_until(lambda: closed == ["sess0001"], "the follower to leave the killed run's session")
        assert closed == ["sess0001"] and follower.current() == (None, None)
        second = CursorPublisher(runner, StudyKeys("s1"))  # the resumed run: n counts from 1 again
        second.publish(session_id="sess0002", state="running", **where)
        wait_until(lambda: opened == ["sess0001", "sess0002"], "the follower to join the resumed run's session")
        runner.put(StudyKeys("s1").current, old)  # the killed run's cursor, replayed
        runner.put(StudyKeys("s1").current, b"{")  # refused with a log line: after it, the replay was handled too
        wait_until(lambda: any("refused" in m for m in logs), "the malformed cursor's refusal")
        assert opened == ["sess0001", "sess0002"] and follower.current()[1] == "sess0002"
    finally:
        follower.close()
        if second is not None:
            second.close()
        other.close()
        runner.close()


def test_two_robot_hosts_in_one_session_are_refused(tmp_path):
    """Two robot hosts following one study (one forgotten on another machine) would record
    every demo twice: the run names them and leaves the session unfinished."""
    script = tmp_path / "teacher.jsonl"
    script.write_text("".join(json.dumps({"axes": a, "buttons": b}) + "\n" for a, b in ROWS))
    plan = tmp_path / "p.toml"
    plan.write_text(PLAN)
    out, port, robot_port = tmp_path / "study", free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run = subprocess.Popen(lfdlog_cmd("study", "run", str(plan), "--out", str(out), "--go", "auto", "--hosts", "remote", "--listen", endpoint,
                                      "--host-timeout", "300", "--unsigned"),
                           stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hosts = []
    try:
        assert endpoint in run.stdout.readline()  # type: ignore[union-attr]
        hosts.append(host("robot", "live2", endpoint, "--listen", f"tcp/127.0.0.1:{robot_port}"))
        hosts.append(host("robot", "live2", endpoint))
        hosts.append(host("joystick", "live2", endpoint, "--connect", f"tcp/127.0.0.1:{robot_port}", "--script", str(script), "--wait", "2"))
        _, stderr = run.communicate(timeout=600)
    finally:
        for p in [run, *hosts]:
            if p.poll() is None:
                p.kill()
    assert run.returncode == 2 and "2 robot hosts joined P1.baseline.1.mcap (robot-" in stderr, stderr[-2000:]
    v = check_session(out / "sessions" / "P1.baseline.1.mcap")
    assert v.status == "cut off" and not v.ended


@pytest.mark.parametrize("listen, said", [
    ("bogus", "is no Zenoh endpoint"),
    ("tcp/0.0.0.0:7447", "reaches beyond this machine: any peer that reaches it could put demonstrations"),
    ("tcp/192.168.7.7:7447", "reaches beyond this machine"),
    ("tcp/127.0.0.1:99999", "cannot open Zenoh"),
])
def test_a_listen_endpoint_that_is_wrong_or_open_to_the_network_is_refused(tmp_path, listen, said):
    plan = tmp_path / "p.toml"
    plan.write_text(PLAN)
    run = subprocess.run(lfdlog_cmd("study", "run", str(plan), "--out", str(tmp_path / "study"), "--go", "auto", "--hosts", "remote",
                                    "--listen", listen, "--unsigned"), stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)
    assert run.returncode == 2 and said in run.stderr and "Traceback" not in run.stderr, run.stderr[-2000:]
    assert not (tmp_path / "study" / "sessions").exists() or not any((tmp_path / "study" / "sessions").iterdir())


@pytest.mark.parametrize("text, said", [
    ('{"axes": [0, 0]}\nnot json\n', "line 2: not JSON"),
    ('{"axes": [0, NaN]}\n', "axes must be two numbers in [-1, 1]"),
    ('{"axes": [0, 5]}\n', "axes must be two numbers"),
    ('{"axes": [0, 0], "buttons": [2]}\n', "buttons must be up to 8 of 0/1"),
    ("\n\n", "holds no samples"),
])
def test_a_bad_joystick_script_is_refused_before_any_session(tmp_path, text, said):
    script = tmp_path / "s.jsonl"
    script.write_text(text)
    joystick = subprocess.run([sys.executable, "-m", "bridges.run", "joystick", "--study", "live2", "--script", str(script)],
                              capture_output=True, text=True, timeout=300)
    assert joystick.returncode == 2 and said in joystick.stderr and "Traceback" not in joystick.stderr, joystick.stderr[-2000:]
    plan = tmp_path / "p.toml"
    plan.write_text(PLAN)
    run = subprocess.run(lfdlog_cmd("study", "run", str(plan), "--out", str(tmp_path / "study"), "--go", "auto", "--teacher", "script",
                                    "--teacher-script", str(script), "--unsigned"), stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)
    assert run.returncode == 2 and said in run.stderr, run.stderr[-2000:]
