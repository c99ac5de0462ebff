"""The hosts' entry points, one function a role (``python -m bridges.run ROLE``; their
command line is ``bridges.run``): the session service, the robot host, the joystick host
(a script, the simulated teacher or a gamepad), the AR client, the headset gateway and a
Zenoh router. Each opens its Zenoh session from its command line and closes it on every
way out.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from .checks import check_port, check_script, check_seconds, check_time_scale
from .launcher import CONNECT_TIMEOUT_S, HEARTBEAT_S


def _task(name: str):
    from lfdlog.task_files import task_by_name

    return task_by_name(name)


# The sessions the running role opened (see _closes_its_sessions).
_OPENED: list = []
# Its heartbeats (see _ready): each thread owns its pipe's end, and closes it when told.
_BEATING: list[tuple[threading.Event, threading.Thread]] = []


def _open(args: argparse.Namespace, role: str, mode: str | None = None):
    """This host's Zenoh session from its command line (TLS when ``--tls`` is given)."""
    from .net import open_session
    from .tls import check_host_files

    tls = None
    if getattr(args, "tls", None):  # its own certificate first: a sentence naming the file, not a silent failed link
        import zenoh

        try:  # Zenoh's own line for a handshake a peer refused (the alert; Zenoh gives no peer address there)
            zenoh.init_log_from_env_or("error,zenoh_link_tls=warn")
        except Exception:  # noqa: BLE001 - a logger set up already (RUST_LOG) stays as it is
            pass
        tls = check_host_files(args.tls, getattr(args, "tls_name", None) or role, listen=args.listen, connect=bool(args.connect),
                               page_host=(getattr(args, "host", None) or None) if role == "headset" else None)
    zs = open_session(args.listen, args.connect, args.config, mode or args.mode, tls)
    _OPENED.append(zs)
    timeout = getattr(args, "connect_timeout", None)
    if args.connect and (mode or args.mode) != "router":
        from .tls import LinkError, wait_for_peers

        if timeout is not None:
            try:
                wait_for_peers(zs, args.connect, tls, timeout, role)
            except Exception:
                zs.close()
                raise
        elif tls is not None:  # no deadline: keep trying, but say once why there is no link yet
            def warn() -> None:
                try:
                    wait_for_peers(zs, args.connect, tls, CONNECT_TIMEOUT_S, role)
                except LinkError as exc:
                    print(f"{role}: warning: {exc} (still trying)", file=sys.stderr, flush=True)
                except Exception:  # noqa: BLE001 - the session closed meanwhile: nothing to say
                    pass

            threading.Thread(target=warn, name="tls-link-check", daemon=True).start()
    return zs


def _closes_its_sessions(role):
    """A role that closes the Zenoh sessions it opened on every way out, errors included:
    each callback of an open session runs on a non-daemon thread, so a role that failed
    after its first subscriber would otherwise never exit (issue 26)."""

    @functools.wraps(role)
    def run(args: argparse.Namespace) -> int:
        mark = len(_OPENED)
        try:
            return role(args)
        finally:
            while len(_OPENED) > mark:
                zs = _OPENED.pop()
                try:
                    zs.close()  # a no-op for one the role closed itself
                except Exception as exc:  # noqa: BLE001 - the others must still close
                    print(f"{role.__name__}: closing Zenoh failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            # Done: the pipe closes now (the launcher sees an end, not a host gone silent in its exit).
            while _BEATING:
                stop, beat = _BEATING.pop()
                stop.set()
                beat.join(timeout=5 * HEARTBEAT_S)

    return run


def _stop_on_signals(stop) -> None:
    def handler(*_: object) -> None:
        stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _ready(args: argparse.Namespace, word: str = "ready") -> None:
    """Tell the launcher this host is up (``--ready-fd``: a line on a pipe it reads;
    lfdlog live starts the next host only then, and a host that ends first failed at start).
    From then on a thread says "alive" there every ``HEARTBEAT_S``: a host that stops
    saying it is hung or stopped, and the launcher ends the session."""
    fd = getattr(args, "ready_fd", None)
    if fd is not None:
        os.write(fd, f"{word}\n".encode())
        if word == "ready":
            args.ready_fd = None
            stop = threading.Event()
            beat = threading.Thread(target=_beat, args=(fd, stop), name="heartbeat", daemon=True)
            beat.start()
            _BEATING.append((stop, beat))


def _beat(fd: int, stop: threading.Event) -> None:
    """Say "alive" on ``fd`` every ``HEARTBEAT_S`` until ``stop``, then close it (only
    this thread writes or closes it: no write can reach a file that took its number)."""
    try:
        while not stop.wait(HEARTBEAT_S):
            os.write(fd, b"alive\n")
    except OSError:  # the launcher is gone (EPIPE): nobody listens
        pass
    finally:
        os.close(fd)


def _await_go(args: argparse.Namespace):
    """With ``--control-fd`` (lfdlog live), wait for the launcher's "go" (every other host
    up) before the session starts, so a launch that fails at start records nothing; the
    control pipe as a file then (None without one, or when the launch stopped instead)."""
    if getattr(args, "control_fd", None) is None:
        return None
    _ready(args, "linked")
    control = os.fdopen(args.control_fd, "r", encoding="utf-8")
    if control.readline().strip() != "go":  # closed: the launch stopped before the session
        control.close()
        return False
    return control


def _stop_on_failure(control, service) -> None:
    """A line "stop REASON" on the control pipe ends the session as stopped for REASON
    (a host lfdlog live started failed); the pipe closing says nothing."""
    def read() -> None:
        with control:
            line = control.readline()
        if line.startswith("stop "):
            service.fail(line[5:].strip())

    threading.Thread(target=read, name="control", daemon=True).start()


def _service_header(args: argparse.Namespace):
    """The header the service records: ``--header`` as given (what ``lfdlog live`` built
    with ``lfdlog.mapping.session_header`` from its options), else a plain live session
    of ``--task`` with the learner's default settings."""
    from pydantic import ValidationError

    from learner.settings import describe
    from lfdlog.errors import InvalidInputError
    from lfdlog.events import SessionStarted
    from lfdlog.mapping import session_header

    if args.header is None:
        return session_header(_task(args.task), participant="live", condition=f"live {args.source}")
    try:
        return SessionStarted.model_validate_json(args.header)
    except ValidationError as exc:
        raise InvalidInputError(f"--header is not a session header this version records: {describe(exc)}") from None


@_closes_its_sessions
def run_service(args: argparse.Namespace) -> int:
    from .keys import Keys
    from .service import SessionService

    header = _service_header(args)  # refused before Zenoh opens
    zs = _open(args, "service")
    signer = None
    if args.key:
        from lfdlog.signing import load_key_file

        signer = load_key_file(args.key)
    if args.headset_key:
        from lfdlog.signing import public_key_from

        header = header.model_copy(update={"headset_key": public_key_from(args.headset_key), "shown_events": True})
    elif args.shown_events:
        header = header.model_copy(update={"shown_events": True})
    control = _await_go(args)
    if control is False:
        print("service: the launch stopped before the session started: nothing recorded", file=sys.stderr, flush=True)
        zs.close()
        return 0
    service = SessionService(zs, Keys(args.session), args.out, None, max_demos=args.demos,
                             source=args.source, log=lambda m: print(m, file=sys.stderr, flush=True), signer=signer, header=header,
                             end_on_done=True)
    _stop_on_signals(service.stop)
    if control is not None:
        _stop_on_failure(control, service)
    print(f"service: recording session {args.session} to {args.out}", file=sys.stderr, flush=True)
    _ready(args)
    try:
        service.run()
    finally:
        service.close()
        time.sleep(0.3)  # let the last events reach the subscribers
        zs.close()
    print(f"service: {service.published} events published and on disk; {service.drops_text()}", file=sys.stderr, flush=True)
    return 0


@_closes_its_sessions
def run_robot(args: argparse.Namespace) -> int:
    from .hosts import RobotHost
    from .keys import Keys
    from .robots import make_effector

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    def robot(keys: Keys, task_name: str) -> RobotHost:
        task = _task(task_name)
        return RobotHost(zs, keys, make_effector(args.robot, task, args.max_speed), log=log)

    zs = _open(args, "robot")
    stop = {"now": False}
    _stop_on_signals(lambda: stop.update(now=True))
    if args.study:
        from .study.hosts import StudyHostFollower

        host = StudyHostFollower(zs, args.study, lambda keys, cursor: robot(keys, cursor.task), log=log, name="robot")
    else:
        host = robot(Keys(args.session), args.task)
    _ready(args)
    while not stop["now"] and not (args.study and host.done.is_set()):
        time.sleep(0.05)
    host.close()
    zs.close()
    return 0


@_closes_its_sessions
def run_joystick(args: argparse.Namespace) -> int:
    from .hosts import JoystickHost, SimulatedTeacher
    from .keys import Keys

    check_time_scale(args.time_scale)
    check_seconds(args.wait, "--wait")
    if args.study:
        return _joystick_for_study(args)
    if args.script:
        check_script(args.script)
    zs = _open(args, "joystick")
    keys = Keys(args.session)
    js = JoystickHost(zs, keys, time_scale=args.time_scale)
    _ready(args)
    time.sleep(args.wait)  # let the other hosts come up
    if args.script:
        n = js.play_script(args.script)
        js.send((0.0, 0.0), (0, 0, 0, 1))  # the teacher is done: the session ends (the launcher with it)
        print(f"joystick: replayed {n} samples from {args.script}, then done", file=sys.stderr, flush=True)
    elif args.simulated:
        from learner.demos import LibrarySettings
        from lfdlog.demo_cache import DemoCache, default_folder, load_library

        task = _task(args.task)
        library = load_library(task, LibrarySettings(source="expert", seed=args.seed), DemoCache(args.cache or default_folder()))
        teacher = SimulatedTeacher(js, zs, keys, task, library, log=lambda m: print(m, file=sys.stderr, flush=True))
        n = teacher.teach(args.start, args.demos)
        print(f"joystick: simulated teacher gave {n} demonstrations", file=sys.stderr, flush=True)
        teacher.close()
    else:
        return _gamepad(js)
    js.close()
    zs.close()
    return 0


def _joystick_for_study(args: argparse.Namespace) -> int:
    """The joystick host of a study run live with ``--hosts remote``: it joins each session
    the study's cursor names. With ``--script`` it replays the script into each session
    once the robot host is there, then presses the done button (the teacher finished);
    else the gamepad drives whichever session runs."""
    from .hosts import JoystickHost
    from .study.hosts import StudyHostFollower

    if args.simulated:
        print("joystick: a study's simulated teacher runs on the coordinator's machine (lfdlog study run --teacher simulated); "
              "a host of its own takes --script FILE or a gamepad", file=sys.stderr)
        return 2
    if args.script:
        check_script(args.script)  # every line, before any session: a bad one would stop the teacher mid-session

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    def play(js: JoystickHost, keys, cursor) -> None:
        try:
            deadline = time.time() + 30
            while time.time() < deadline and not any(r.ok is not None for r in zs.liveliness().get(keys.alive("robot"), timeout=1.0)):
                time.sleep(0.1)  # the robot host joins the session too
            time.sleep(args.wait)
            n = js.play_script(args.script)
            js.send((0.0, 0.0), (0, 0, 0, 1))  # the teacher is done with this session
            log(f"joystick: replayed {n} samples into session {keys.session}, then done")
        except Exception as exc:  # noqa: BLE001 - the script changed under us, or Zenoh closed: leave the session
            log(f"joystick: stopped teaching session {keys.session}: {type(exc).__name__}: {exc}")
            follower.leave(keys.session)

    zs = _open(args, "joystick")
    follower = StudyHostFollower(zs, args.study, lambda keys, cursor: JoystickHost(zs, keys, time_scale=args.time_scale), log=log,
                                 on_session=play if args.script else None, name="joystick")
    code = 0
    try:
        if args.script:
            stop = {"now": False}
            _stop_on_signals(lambda: stop.update(now=True))
            while not stop["now"] and not follower.done.is_set():
                time.sleep(0.05)
        else:
            code = _gamepad(lambda: follower.current()[0], until=follower.done.is_set)
    finally:
        follower.close()
        zs.close()
    return code


def _gamepad(js, until=lambda: False) -> int:
    """Read the gamepad into ``js`` (a ``JoystickHost``, or a function giving the current
    one: None between a study's sessions) until stopped or ``until()``."""
    try:
        import pygame  # optional: SDL gamepads
    except ImportError:
        print("joystick: no gamepad support (pip install pygame), use --simulated or --script FILE", file=sys.stderr)
        return 2
    pygame.init()
    pygame.joystick.init()
    if pygame.joystick.get_count() == 0:
        print("joystick: no gamepad found, use --simulated or --script FILE", file=sys.stderr)
        return 2
    pad = pygame.joystick.Joystick(0)
    stop = {"now": False}
    _stop_on_signals(lambda: stop.update(now=True))
    current = js if callable(js) else (lambda: js)
    while not stop["now"] and not until():
        pygame.event.pump()
        axes = (pad.get_axis(0), -pad.get_axis(1))
        buttons = tuple(pad.get_button(i) for i in range(min(4, pad.get_numbuttons())))  # start, stop, discard, done (a study session)
        host = current()
        if host is None:
            time.sleep(0.01)  # between sessions
            continue
        host.send(axes, buttons)
    return 0


@_closes_its_sessions
def run_ar(args: argparse.Namespace) -> int:
    from .ar_client import ARClient
    from .keys import Keys

    zs = _open(args, "ar")
    logger = None
    on_event = None
    if args.rrd:
        from lfdlog.viewer import SessionLogger, default_blueprint, recording_for

        rec = recording_for(args.session)
        rec.save(args.rrd, default_blueprint=default_blueprint())
        logger = SessionLogger(rec, send_blueprint=True)  # the layout fitted to the task once its header arrives
        on_event = logger.log_event
    client = ARClient(zs, Keys(args.session), on_event=on_event, log=lambda m: print(m, file=sys.stderr, flush=True))
    stop = {"now": False}
    _stop_on_signals(lambda: stop.update(now=True))  # before "caught up": a stop right after it is not lost
    _ready(args)  # subscribed: the events from now on reach it, the earlier ones come with the history
    time.sleep(0.5)  # let the links come up before asking for the history
    n = client.catch_up()
    print(f"ar: caught up on {n} earlier events", file=sys.stderr, flush=True)
    while not stop["now"] and not client.ended.is_set():
        time.sleep(0.05)
    if logger is not None:
        logger.flush()
        logger.rec.flush()
    if args.state_out:
        with client.lock:
            out = {"state": client.state.summary(), "received": client.received, "suggestions": client.suggestions, "dropped": client.dropped}
        Path(args.state_out).write_text(json.dumps(out))
    client.close()
    zs.close()
    return 0


@_closes_its_sessions
def run_headset(args: argparse.Namespace) -> int:
    """The headset gateway: serves the page and forwards the session's events to it;
    with ``--exit-after-end S`` it stops S seconds after the session ended."""
    from .headset.gateway import HeadsetGateway
    from .keys import Keys

    check_port(args.port, "--port")  # before Zenoh opens: a sentence, not an OverflowError from the page's thread
    if args.exit_after_end is not None:
        check_seconds(args.exit_after_end, "--exit-after-end")
    key = None
    if args.key:
        from lfdlog.signing import load_key_file

        key = load_key_file(args.key)  # signs the page's reports; the service holds its public key
    zs = _open(args, "headset")
    ssl = None
    if args.tls:
        from .tls import TlsFiles

        ssl = TlsFiles(args.tls, args.tls_name or "headset").check().ssl_server_context()  # https/wss with the headset's certificate
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    if getattr(args, "study", None):
        from .study.wire import study_gateway  # follows the study's cursor from session to session

        gateway = study_gateway(zs, args.study, host=args.host, port=args.port, ssl=ssl, log=log, key=key)
    else:
        gateway = HeadsetGateway(zs, Keys(args.session), host=args.host, port=args.port, ssl=ssl, log=log, key=key)
        gateway.start()
    from .endpoints import is_loopback

    if not is_loopback(args.host) and not args.tls:
        print(f"headset: listening beyond this machine on {args.host} without TLS: anyone on the network can watch", file=sys.stderr, flush=True)
    stop = {"now": False}
    _stop_on_signals(lambda: stop.update(now=True))  # before the address: a stop right after it is not lost
    # The address goes to stdout (a line a script or a person can take).
    print(f"headset page: {gateway.url}", flush=True)
    if key is not None:
        print(f"headset page for the headset itself (it reports what it draws; keep this link to the headset): {gateway.headset_url}", flush=True)
    _ready(args)
    ended_at = None
    while not stop["now"]:
        if ended_at is None and gateway.ended.is_set():
            ended_at = time.time()
        if ended_at is not None and args.exit_after_end is not None and time.time() - ended_at >= args.exit_after_end:
            break
        time.sleep(0.05)
    gateway.close()
    zs.close()
    return 0


@_closes_its_sessions
def run_router(args: argparse.Namespace) -> int:
    """A Zenoh router for a multi-host lab (there is no zenohd on the package registries)."""

    if not args.listen:
        args.listen = ["tls/0.0.0.0:7447" if args.tls else "tcp/0.0.0.0:7447"]
    zs = _open(args, "router", mode="router")
    stop = {"now": False}
    _stop_on_signals(lambda: stop.update(now=True))  # before the line: a stop right after it is not lost
    print(f"router: listening on {', '.join(args.listen)} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    while not stop["now"]:
        time.sleep(0.1)
    zs.close()
    return 0
