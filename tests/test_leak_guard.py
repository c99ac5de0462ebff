"""The suite ends when a test leaks or hangs (issue 26): each case runs pytest on a file in
tests/data/leaks (never collected by the main run) in a subprocess with a deadline."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LEAKS = Path(__file__).resolve().parent / "data" / "leaks"
DEADLINE_S = 120.0  # the bound: the run ends within two minutes


def _pytest(name: str, *extra: str, env: dict[str, str] | None = None, group: bool = False) -> subprocess.Popen:
    # Not the xdist worker's variables of the run that runs this test (when it runs under -n).
    mine = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    return subprocess.Popen(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra, str(LEAKS / name)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**mine, **(env or {})},
        start_new_session=group,  # a process group of its own, to be signalled as ``timeout`` does
    )


def _finish(proc: subprocess.Popen) -> str:
    try:
        out, _ = proc.communicate(timeout=DEADLINE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"pytest did not exit within {DEADLINE_S} s:\n{out}") from None
    return out


def test_a_failed_test_that_leaves_its_session_open_ends_the_run_red() -> None:
    proc = _pytest("leaked_session.py")
    out = _finish(proc)
    assert proc.returncode == 1, out
    assert "1 failed" in out, out
    assert "leaked_session.py:16" in out and "was left open; closed it" in out, out


# Also under pytest-xdist (-n 2, as the README runs the suite): the test runs in a worker,
# whose end-of-run findings the controller must say and fail the run on. (A session left
# open fails its own test, which xdist reports as any failure.)
@pytest.mark.parametrize("n", [[], ["-n", "2"]], ids=["one process", "xdist"])
def test_a_thread_that_never_ends_is_named_and_the_run_still_exits(n) -> None:
    proc = _pytest("leaked_thread.py", *n, env={"LFDLOG_LEAK_JOIN_S": "1"})  # the thread never ends: the run waits all of it
    out = _finish(proc)
    assert proc.returncode == 1, out
    assert "1 passed" in out, out
    assert "non-daemon thread 'forgotten-worker' still alive" in out and "leaked_thread.py::test_leaves_a_thread_behind" in out, out


def test_a_hung_test_fails_by_timeout_with_its_stack(tmp_path) -> None:
    marker = tmp_path / "running"
    proc = _pytest("hangs.py", "-o", "timeout=5", env={"LFDLOG_HANG_MARKER": str(marker)})
    out = _finish(proc)
    assert proc.returncode == 1, out
    assert "Timeout" in out and "1 failed" in out, out
    assert "hangs.py:22" in out, out  # the stack names the line it hung on
    assert "left open" not in out, out  # its finally block closed its session


def test_sigterm_names_the_running_test_and_the_run_ends(tmp_path) -> None:
    marker = tmp_path / "running"
    proc = _pytest("hangs.py", env={"LFDLOG_HANG_MARKER": str(marker)})
    deadline = time.monotonic() + DEADLINE_S
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.exists(), f"the hanging test never started:\n{proc.communicate()[0] if proc.poll() is not None else ''}"
    proc.send_signal(signal.SIGTERM)
    out = _finish(proc)
    assert proc.returncode != 0, out
    assert "terminated (signal 15) while running: tests/data/leaks/hangs.py::test_hangs_with_a_session_open" in out, out
    assert "left open" not in out, out


@pytest.mark.parametrize("to", ["the controller", "the process group"])
def test_under_xdist_sigterm_names_the_test_a_worker_runs_and_the_run_ends(tmp_path, to) -> None:
    # The README runs the suite with -n 2: the test runs in a worker, not in the process CI's
    # ``timeout`` started. A plain kill reaches only that controller (it passes it on);
    # ``timeout`` signals the whole group (each process then takes it once).
    marker = tmp_path / "running"
    proc = _pytest("hangs.py", "-n", "2", env={"LFDLOG_HANG_MARKER": str(marker)}, group=True)
    deadline = time.monotonic() + DEADLINE_S
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.exists(), f"the hanging test never started:\n{proc.communicate()[0] if proc.poll() is not None else ''}"
    if to == "the controller":
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGTERM)
    out = _finish(proc)
    assert proc.returncode != 0, out
    assert "terminated (signal 15) while running: tests/data/leaks/hangs.py::test_hangs_with_a_session_open" in out, out
    assert "left open" not in out, out
