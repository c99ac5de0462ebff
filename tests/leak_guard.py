"""Nothing a test starts outlives it, and the run ends even when a test forgot (issue 26).

Zenoh runs each Python callback on a non-daemon thread that lives as long as its session,
so one session a failed test never closed kept the interpreter in ``threading._shutdown``
after pytest's summary, until CI's limit. Here (hooks re-exported by tests/conftest.py):

- ``zenoh.open`` is wrapped (it still opens a real session) to remember which test, and
  which fixture scope, opened each session;
- after a test's teardown, a session its body or its function-scoped fixtures opened and
  left open is closed and the test errors, naming where it was opened (module- and
  session-scoped fixtures are checked when their scope ends);
- at the end of the run whatever is still open is closed and named, non-daemon threads
  still alive are named with their stacks and the test in which they first appeared, the
  run fails, and the process exits even if such a thread never ends;
- SIGTERM (``timeout`` in .ci/run) says which test was running and interrupts it, so its
  finally blocks and fixtures still close what they opened. Under pytest-xdist (``-n 2``)
  each worker does so for its own test; the controller, which runs none, passes the signal
  on to its workers (``timeout`` signals the whole process group, a plain ``kill`` only the
  controller) and lets them end the run.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field

import pytest

try:  # the guard must not make zenoh a requirement of the suite
    import zenoh
except ImportError:  # pragma: no cover
    zenoh = None  # type: ignore[assignment]

# How long threads get to end after their sessions closed, in all; tests/test_leak_guard.py
# sets less for the run it starts with a thread that never ends (it waits all of it).
JOIN_S = float(os.environ.get("LFDLOG_LEAK_JOIN_S", "10"))


@dataclass
class Opened:
    session: object
    nodeid: str
    scope: str  # "function" (the test body or a function fixture) or the fixture's scope
    module: str | None
    where: str  # the test code that opened it

    def is_open(self) -> bool:
        try:
            return not self.session.is_closed()  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - a session in a bad state counts as closed
            return False


@dataclass
class _State:
    opened: list[Opened] = field(default_factory=list)
    item: pytest.Item | None = None
    scopes: list[str] = field(default_factory=list)  # fixtures being set up, innermost last
    thread_seen: dict[int, str] = field(default_factory=dict)  # thread ident -> first test seen in
    exitstatus: int = 0
    real_open: object = None


STATE = _State()


def _where() -> str:
    """The innermost frame of test code (tests/...) that led to the open."""
    here = os.path.dirname(os.path.abspath(__file__))
    frames = [f for f in traceback.extract_stack()[:-2] if os.path.abspath(f.filename).startswith(here) and not f.filename.endswith("leak_guard.py")]
    f = frames[-1] if frames else traceback.extract_stack()[-3]
    return f"{os.path.relpath(f.filename)}:{f.lineno} ({f.name})"


def _tracking_open(*args, **kwargs):
    zs = STATE.real_open(*args, **kwargs)  # type: ignore[operator]
    item = STATE.item
    STATE.opened.append(Opened(zs, item.nodeid if item else "(outside any test)", STATE.scopes[-1] if STATE.scopes else "function",
                               item.module.__name__ if item is not None and getattr(item, "module", None) else None, _where()))
    return zs


def _close(records: list[Opened]) -> list[str]:
    """Close the sessions still open among ``records``; a line naming each."""
    lines = []
    for r in records:
        if r.is_open():
            try:
                r.session.close()  # type: ignore[attr-defined]
                how = "closed it"
            except Exception as exc:  # noqa: BLE001
                how = f"closing it failed: {type(exc).__name__}: {exc}"
            lines.append(f"a Zenoh session opened at {r.where} by {r.nodeid} ({r.scope} scope) was left open; {how}")
    STATE.opened = [r for r in STATE.opened if r.is_open()]
    return lines


_MAIN_PID = os.getpid()


REPEAT_S = 5.0  # a second SIGTERM this soon is the same signal again (``timeout`` sends it to the pytest process, then to its group)
WORKERS: dict[str, int] = {}  # under pytest-xdist, in the controller: worker id -> pid
_TERMINATED: list[float] = []  # when this process took the run's SIGTERM


@pytest.hookimpl(optionalhook=True)
def pytest_testnodeready(node) -> None:
    """xdist's controller: remember each worker's pid, to pass SIGTERM on to it."""
    try:  # execnet's remote info, fetched (and kept) when xdist set the worker up
        WORKERS[str(node.gateway.id)] = int(node.gateway._rinfo().pid)
    except Exception:  # noqa: BLE001 - without it a plain kill of the controller ends the workers unnamed, as xdist does
        pass


def _on_sigterm(signum, frame) -> None:  # noqa: ARG001
    if os.getpid() != _MAIN_PID:
        # A forked child (a multiprocessing worker inherits this handler): a SIGTERM there
        # is its pool ending it, not the run's bound; die as the signal means.
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    now = time.monotonic()
    if _TERMINATED and now - _TERMINATED[-1] < REPEAT_S:
        return  # already ending: a second interrupt would break the teardowns the first lets run
    _TERMINATED.append(now)
    capman = STATE_CONFIG.pluginmanager.getplugin("capturemanager") if STATE_CONFIG else None
    if capman is not None:
        capman.suspend_global_capture(in_=True)
    if WORKERS:  # the xdist controller: the tests run in the workers, and they name them
        told = []
        for wid, pid in sorted(WORKERS.items()):
            try:
                os.kill(pid, signum)
                told.append(f"{wid} (pid {pid})")
            except ProcessLookupError:
                pass
        if told:
            sys.stderr.write(f"\n=== terminated (signal {signum}): passed on to the workers {', '.join(told)}; each names its running test\n")
            sys.stderr.flush()
            return  # the workers end their tests; xdist then ends the run as interrupted
    if STATE_CONFIG is not None and STATE_CONFIG.pluginmanager.hasplugin("dsession"):
        running = "no test (the xdist controller, before its workers were up)"  # its PYTEST_CURRENT_TEST is inherited, not its own
    else:
        running = os.environ.get("PYTEST_CURRENT_TEST", "no test (between tests)")
    sys.stderr.write(f"\n=== terminated (signal {signum}) while running: {running}\n")
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    sys.stderr.flush()
    # Interrupt as Ctrl-C does: teardowns run, the summary names what ran.
    raise KeyboardInterrupt(f"terminated while running {running}")


STATE_CONFIG: pytest.Config | None = None


def pytest_configure(config: pytest.Config) -> None:
    global STATE_CONFIG
    STATE_CONFIG = config
    if zenoh is not None and STATE.real_open is None:
        STATE.real_open = zenoh.open
        zenoh.open = _tracking_open
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
        os.register_at_fork(after_in_child=_default_sigterm)


def _default_sigterm() -> None:
    # A forked child (a multiprocessing worker) must not keep the run's Python handler: a
    # worker with threads of its own (BLAS) may take the SIGTERM of its pool's terminate on
    # one of them, while its main thread sleeps in a lock and never runs the handler: the
    # worker lived on and the run hung in Pool.__exit__ (py-spy, 2026-12-21). The default
    # action ends the whole process whichever thread takes the signal.
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except ValueError:  # forked from a thread other than the main one: not ours to change
        pass


@pytest.hookimpl(wrapper=True)
def pytest_fixture_setup(fixturedef, request):
    STATE.scopes.append(fixturedef.scope)
    try:
        return (yield)
    finally:
        STATE.scopes.pop()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    STATE.item = item
    try:
        return (yield)
    finally:
        STATE.item = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    failure: BaseException | None = None
    try:
        result = yield
    except BaseException as exc:  # noqa: BLE001 - re-raised below, after the check
        failure, result = exc, None
    for t in threading.enumerate():
        STATE.thread_seen.setdefault(t.ident or 0, item.nodeid)
    mine = [r for r in STATE.opened if r.nodeid == item.nodeid and r.scope == "function"]
    module_ends = nextitem is None or getattr(nextitem, "module", None) is not getattr(item, "module", None)
    if module_ends:  # module- and class-scoped fixtures of this module have been finalised
        modname = item.module.__name__ if getattr(item, "module", None) else None
        mine += [r for r in STATE.opened if r.module == modname and r.scope in ("module", "class", "package")]
    lines = _close(mine)
    if failure is not None:
        for line in lines:
            failure.add_note(line)
        raise failure
    if lines:
        pytest.fail("\n".join(lines), pytrace=False)
    return result


FROM_WORKERS: list[str] = []  # under pytest-xdist, in the controller: what the workers' end-of-run checks found


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:  # noqa: ARG001
    """xdist's controller: a worker's end-of-run findings, sent with its end (a worker's
    own terminal is not shown)."""
    for line in getattr(node, "workeroutput", {}).get("leak_guard", []):
        FROM_WORKERS.append(f"[worker {node.gateway.id}] {line}")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    lines = _close(list(STATE.opened))
    deadline = time.monotonic() + JOIN_S
    main = threading.main_thread()
    for t in threading.enumerate():
        if t is not main and not t.daemon:
            t.join(max(0.0, deadline - time.monotonic()))
    frames = sys._current_frames()
    for t in threading.enumerate():
        if t is not main and not t.daemon and t.is_alive():
            stack = "".join(traceback.format_stack(frames[t.ident])) if t.ident in frames else "(no Python frame)\n"
            lines.append(f"non-daemon thread {t.name!r} still alive (first seen after {STATE.thread_seen.get(t.ident or 0, 'the last test')}):\n{stack}")
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: sent to the controller with the worker's end
        workeroutput["leak_guard"] = lines
    lines = FROM_WORKERS + lines
    if lines:
        reporter = session.config.pluginmanager.getplugin("terminalreporter")
        text = "\n".join(lines)
        if reporter is not None:
            reporter.write_sep("=", "left running at the end of the run (issue 26)", red=True)
            reporter.write_line(text)
        else:
            sys.stderr.write(text + "\n")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    STATE.exitstatus = int(session.exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    main = threading.main_thread()
    if any(t is not main and not t.daemon and t.is_alive() for t in threading.enumerate()):
        # A thread that never ends would hold the interpreter in threading._shutdown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(STATE.exitstatus or int(pytest.ExitCode.TESTS_FAILED))
