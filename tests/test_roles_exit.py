"""Every role that opens Zenoh exits when it fails after opening it (issue 26): each runs
as a real process on loopback, given an input that fails only once its session is open
(and, where the role has them by then, its subscribers with Python callbacks), and must
end within a deadline with a sentence, not a traceback, its sessions closed."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DEADLINE_S = 60.0  # generous on a loaded 2-core machine; a role that hangs never ends


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _role(*args: str) -> list[str]:
    return [sys.executable, "-m", "bridges.run", *args, "--listen", f"tcp/127.0.0.1:{free_port()}"]


def _ends(proc: subprocess.Popen) -> str:
    """Its output once it ended; fails when it is still running after the deadline."""
    try:
        out, _ = proc.communicate(timeout=DEADLINE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"{' '.join(proc.args[2:5])} still ran {DEADLINE_S} s after it failed:\n{out}") from None
    return out


def _start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_line(proc: subprocess.Popen, text: str) -> list[str]:
    """Read its output until a line holds ``text`` (or it ended: then fail)."""
    seen = []
    for line in proc.stdout:  # type: ignore[union-attr]
        seen.append(line)
        if text in line:
            return seen
    raise AssertionError(f"it ended before printing {text!r}:\n{''.join(seen)}")


def test_the_ar_client_exits_when_it_cannot_write_its_state(tmp_path) -> None:
    # Subscribed (callbacks on Zenoh threads) when the write fails: the old code hung here forever.
    state = tmp_path / "no-such-folder" / "state.json"
    proc = _start(_role("ar", "--session", "exit-ar", "--state-out", str(state)))
    try:
        before = _wait_for_line(proc, "caught up")
        proc.send_signal(signal.SIGTERM)  # stop it: then it writes the state, and that fails
        out = "".join(before) + _ends(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out
    assert "error:" in out and str(state) in out and "Traceback" not in out, out


@pytest.mark.parametrize("command", ["bridges.run", "lfdlog"])
def test_the_headset_gateway_exits_when_its_port_is_taken(command) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        if command == "lfdlog":
            cmd = [sys.executable, "-m", "lfdlog.cli", "headset", "--session", "exit-hs", "--port", port,
                   "--listen", f"tcp/127.0.0.1:{free_port()}"]
        else:
            cmd = _role("headset", "--session", "exit-hs", "--port", port)
        proc = _start(cmd)
        out = _ends(proc)
    assert proc.returncode != 0, out
    assert f"127.0.0.1:{port}" in out and "Traceback" not in out, out


def test_the_service_exits_when_it_cannot_create_its_file(tmp_path) -> None:
    out_file = tmp_path / "no-such-folder" / "live.mcap"
    proc = _start(_role("service", "--session", "exit-svc", "--out", str(out_file), "--demos", "1"))
    out = _ends(proc)
    assert proc.returncode != 0, out
    assert str(out_file.parent) in out and "Traceback" not in out, out


def test_the_robot_host_exits_on_an_unknown_task() -> None:
    proc = _start(_role("robot", "--session", "exit-robot", "--task", "no-such-task"))
    out = _ends(proc)
    assert proc.returncode == 2 and "unknown task 'no-such-task'" in out, out


def test_the_joystick_host_exits_when_its_teacher_fails(maze_libraries) -> None:
    # --start beyond the grid fails in the simulated teacher, once it has subscribed.
    _, cache, _ = maze_libraries
    proc = _start(_role("joystick", "--session", "exit-js", "--simulated", "--start", "100000", "--wait", "0",
                        "--cache", str(cache.folder)))
    out = _ends(proc)
    assert proc.returncode != 0, out
