"""A study run live: each planned session recorded over Zenoh (``lfdlog study run``
without ``--simulated``).

``lfdlog.study.run.run_live_study`` walks the plan (resume rules, the coordinator's go,
nothing overwritten); for each session it asks ``LiveRecorder.record``, which
* starts the session service (``SessionService``) in this process, on this process's
  Zenoh session, with the plan's header (participant, phase, group, notes,
  ``shown_events``) and the plan's file name in the study folder;
* says on the wire which session runs now: a ``StudyCursor`` put on
  ``lfd/study/<study>/current`` and answered by a queryable there (late joiners);
* starts the robot host and the joystick host (the simulated teacher of ``lfdlog live
  --simulated``, or a gamepad) as processes linked to this one on 127.0.0.1; they die
  with this process (``PR_SET_PDEATHSIG``); or, with ``hosts="remote"``, waits for hosts
  on machines of their own that follow the cursor (``bridges.study.hosts``) to join the
  session, and leaves the session unfinished if one of them leaves during it;
* ends the session when the service is done (stop rule, or the plan's ``max_demos``),
  the teacher's host finished (the simulated teacher stops), the teacher pressed the
  joystick's fourth button (done), or the coordinator typed ``done``; an interruption (Ctrl-C, SIGTERM) finalizes the file *without* ending the
  session, so the resumed run sets it aside and records it again.

The cursor and the headset gateway that follows it are in ``bridges.study.wire``.

Why a hook and not a second command: ``lfdlog study run`` keeps one set of options and
one implementation of the resume rules for simulated and live runs; bridges only knows
how to record one session over Zenoh. It registers in the entry point group
``lfdlog.study_recorders`` (``make_recorder``); lfdlog never imports bridges.
"""

from __future__ import annotations

import ctypes
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import zenoh

from lfdlog.errors import InvalidInputError, LfdlogError

from lfdlog.wire import JoystickSample, WireError, decode_message

from ..checks import check_port, check_script
from ..keys import Keys, StudyKeys
from ..launcher import _free_port, stop_process
from .wire import CursorPublisher, StudyCursor, study_gateway

__all__ = ["HostFailed", "LiveRecorder", "StudyCursor", "make_recorder", "study_gateway"]

TEACHERS = ("simulated", "gamepad", "script")
HOSTS = ("local", "remote")  # robot and joystick hosts started here per session, or on their own machines following the cursor
DONE_BUTTON = 3  # the joystick's fourth button (after start, stop, discard): the teacher ends the session


class HostFailed(LfdlogError):
    """A host of the live system died during a session (the session is left unfinished)."""


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class LiveRecorder:
    """Records planned sessions over Zenoh on 127.0.0.1 (see the module docstring).

    ``teacher``: ``simulated`` (the live simulated teacher on the expert library of the
    plan's seed), ``gamepad`` (a joystick host with a gamepad on this machine) or
    ``script`` (the joystick host replays ``script``, JSON lines as ``lfdlog live
    --script``). The joystick's fourth button (``DONE_BUTTON``) ends the session.
    ``time_scale`` < 1 runs the simulated joystick faster than real time. ``done_input``:
    a stream whose line ``done`` ends the running session (the coordinator's terminal);
    ``headset_port`` serves the headset page for the whole study (0: any free port).
    """

    def __init__(
        self,
        study_id: str,
        *,
        teacher: str = "simulated",
        script: str | None = None,
        signer=None,
        time_scale: float = 1.0,
        cache: str | None = None,
        headset_port: int | None = None,
        done_input: TextIO | None = None,
        session_timeout_s: float = 3600.0,
        hosts: str = "local",
        listen: list[str] | None = None,
        host_timeout_s: float = 120.0,
        config: str | None = None,
        log: Callable[[str], None] = lambda m: print(m, file=sys.stderr, flush=True),
    ) -> None:
        from ..endpoints import endpoint_host, is_loopback
        from ..net import open_session

        if headset_port is not None:  # before Zenoh opens: a port the page cannot bind is a sentence, not a run without it
            check_port(headset_port, "--headset")
        for endpoint in listen or []:
            try:
                host = endpoint_host(endpoint)
            except ValueError as exc:
                raise InvalidInputError(f"--listen: {exc}") from None
            if not is_loopback(host) and config is None:
                raise InvalidInputError(
                    f"--listen {endpoint} reaches beyond this machine: any peer that reaches it could put demonstrations into the "
                    "participant's session; give --config FILE, a Zenoh config with an access-control list and TLS "
                    "(bridges/examples/service-acl.json5, lfdlog tls init), or listen on 127.0.0.1 behind a router that has them")
        if config is not None and not Path(config).is_file():
            raise InvalidInputError(f"--config: no Zenoh config file at {config}")

        if hosts not in HOSTS:
            raise InvalidInputError(f"the hosts must be one of {', '.join(HOSTS)}, got {hosts!r}")
        if hosts == "remote" and teacher != "gamepad":
            raise InvalidInputError("with remote hosts the joystick host decides who teaches (a gamepad, or its own --script): "
                                    f"--teacher {teacher} runs only with --hosts local")
        if not 0 < host_timeout_s <= 3600:
            raise InvalidInputError(f"the host timeout must be in (0, 3600] s, got {host_timeout_s}")
        self.hosts, self.host_timeout_s = hosts, host_timeout_s
        self.instances: set[str] | None = None  # the remote hosts of the running session, once they joined
        if teacher not in TEACHERS:
            raise InvalidInputError(f"the teacher must be one of {', '.join(TEACHERS)}, got {teacher!r}")
        if (teacher == "script") != (script is not None):
            raise InvalidInputError("a joystick script goes with the script teacher (--teacher-script FILE), and only with it")
        if script is not None:
            check_script(script)  # every line now, not when a participant waits
        self.script = None if script is None else Path(script).resolve()
        if not 0 < time_scale <= 10:
            raise InvalidInputError(f"the time scale must be in (0, 10], got {time_scale}")
        if not 0 < session_timeout_s <= 86400:
            raise InvalidInputError(f"the session timeout must be in (0, 86400] s, got {session_timeout_s}")
        self.study_keys = StudyKeys(study_id)
        self.teacher, self.signer, self.time_scale, self.cache = teacher, signer, time_scale, cache
        self.done_input, self.session_timeout_s, self.log = done_input, session_timeout_s, log
        self.port = _free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"  # the local hosts connect here
        self.listen = [self.endpoint, *(listen or [])]
        try:
            self.zs = open_session(self.listen, [], config)
        except (zenoh.ZError, ValueError, OSError) as exc:
            raise InvalidInputError(f"the study run cannot open Zenoh on {' '.join(self.listen)}: {exc}") from None
        self.cursor = CursorPublisher(self.zs, self.study_keys)
        # Where another headset gateway (lfdlog headset --study) or a remote host joins.
        print(f"study zenoh: {' '.join(self.listen)}", flush=True)
        if hosts == "remote":
            print(f"hosts: start on their machines 'python -m bridges.run robot --study {study_id} --connect ENDPOINT' and "
                  f"'python -m bridges.run joystick --study {study_id} --connect ENDPOINT' (ENDPOINT: one of the above others reach)", flush=True)
        self.headset = None
        self.headset_key: str | None = None  # the public key whose headset reports the sessions record
        self.procs: dict[str, subprocess.Popen] = {}
        if headset_port is not None:
            from lfdlog.signing import HostKey

            key = HostKey.generate()  # this run's headset: it signs what the pages report they drew
            self.headset_key = key.public_key
            try:
                self.headset = study_gateway(self.zs, study_id, port=headset_port, log=log, key=key)
            except BaseException:
                self.cursor.close()
                self.zs.close()
                raise
            print(f"headset page: {self.headset.url}", flush=True)
            print(f"headset page for the headset itself (it reports what it draws; keep this link to the headset): {self.headset.headset_url}", flush=True)

    # ------------------------------------------------------------------ processes

    def _start_hosts(self, planned, session_id: str) -> None:
        if self.hosts == "remote":
            self._wait_for_remote_hosts(Keys(session_id, self.study_keys.prefix), planned.name)
            return
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        py = [sys.executable, "-m", "bridges.run"]
        robot_port = _free_port()
        common = ["--session", session_id, "--task", planned.task]
        robot = common + ["--listen", f"tcp/127.0.0.1:{robot_port}", "--connect", self.endpoint]
        joystick = common + ["--listen", f"tcp/127.0.0.1:{_free_port()}", "--connect", self.endpoint, "--connect", f"tcp/127.0.0.1:{robot_port}",
                             "--time-scale", str(self.time_scale), "--wait", "0.3"]
        if self.teacher == "script":
            joystick += ["--script", str(self.script)]
        elif self.teacher == "simulated":
            joystick += ["--simulated", "--demos", str(planned.max_demos), "--start", str(self.first_point(planned)), "--seed", str(planned.seed)]
            joystick += ["--cache", self.cache] if self.cache else []
        for host, args in (("robot", robot), ("joystick", joystick)):
            self.procs[host] = subprocess.Popen(py + [host] + args, env=env, cwd=root, preexec_fn=_die_with_parent)
            time.sleep(0.3)

    def _wait_for_remote_hosts(self, keys: Keys, name: str) -> None:
        """Remote hosts join each session the cursor names (``bridges.study.hosts``): wait
        for the robot's and the joystick's liveliness tokens on this session's keys."""
        deadline, missing = time.time() + self.host_timeout_s, {"robot", "joystick"}
        while missing and time.time() < deadline:
            missing = {h for h in missing if not any(r.ok is not None for r in self.zs.liveliness().get(keys.alive(h), timeout=1.0))}
            if missing:
                time.sleep(0.2)
        if missing:
            raise HostFailed(f"no {' and no '.join(sorted(missing))} host joined {name} within {self.host_timeout_s:.0f} s: start them on "
                             f"their machines with --study {self.study_keys.study} (the session is left unfinished and recorded again "
                             "when the run resumes)")
        time.sleep(0.5)  # a second host of a role joins about as fast as the first
        instances = [str(r.ok.key_expr).rsplit("/", 1)[-1] for r in self.zs.liveliness().get(keys.alive_all, timeout=1.0) if r.ok is not None]
        self._check_one_per_role(instances, name)
        self.instances = set(instances)
        self.log(f"study: the robot and joystick hosts joined {name}")

    @staticmethod
    def _check_one_per_role(instances, name: str) -> None:
        """Two robot hosts in one session would record every demo twice (two joysticks:
        two teachers): refused, naming them."""
        for role in ("robot", "joystick"):
            two = sorted(i for i in instances if i.startswith(role + "-"))
            if len(two) > 1:
                raise HostFailed(f"{len(two)} {role} hosts joined {name} ({', '.join(two)}): one {role} host per session (each would "
                                 "record the demos); stop the others (the session is left unfinished and recorded again when the run resumes)")

    def _stop_hosts(self) -> None:
        for host in ("joystick", "robot"):
            stop_process(self.procs.pop(host, None))

    @staticmethod
    def first_point(planned) -> int:
        """The simulated teacher's first grid point: drawn from the plan's seed, the
        participant, phase and trial (the same study gives the same points)."""
        from lfdlog.study.participants import _rng
        from lfdlog.study.run import task_of

        return int(_rng(planned.seed, planned.participant, planned.phase, planned.trial).integers(task_of(planned.task).n_points))

    # ------------------------------------------------------------------ a session

    def _coordinator_said_done(self) -> bool:
        if self.done_input is None:
            return False
        try:
            ready, _, _ = select.select([self.done_input], [], [], 0)
        except (OSError, ValueError):
            return False
        if not ready:
            return False
        return self.done_input.readline().strip().lower() in ("done", "d")

    def record(self, planned, path: Path) -> str:
        from learner.demos import LibrarySettings
        from lfdlog.mapping import library_record
        from lfdlog.session import new_session_id
        from lfdlog.study.participants import SIMULATION_LABEL
        from lfdlog.study.run import task_of

        from ..service import SessionService

        session_id = new_session_id()
        keys = Keys(session_id, self.study_keys.prefix)
        if self.teacher == "simulated":
            how, source = f"live over Zenoh; simulated joystick teacher ({SIMULATION_LABEL})", "simulated"
            demo_source = library_record(LibrarySettings(source="expert", seed=planned.seed))
        elif self.teacher == "script":
            how, source, demo_source = f"live over Zenoh; a joystick script ({self.script.name})", "human", None  # type: ignore[union-attr]
        else:
            how, source, demo_source = "live over Zenoh; the participant at the joystick", "human", None
            if self.hosts == "remote":
                how += " (robot and joystick hosts on their own machines, following the study)"
        header = planned.header(how) | {"demo_source": demo_source}
        service = SessionService(self.zs, keys, path, task_of(planned.task), planned.learner, planned.guidance, max_demos=planned.max_demos,
                                 source=source, log=self.log, signer=self.signer, header=header, headset_key=self.headset_key)
        where = dict(session_id=session_id, participant=planned.participant, phase=planned.phase, trial=planned.trial,
                     display=planned.display, task=planned.task)
        self.cursor.publish(**where, state="running")
        self.log(f"study: recording {planned.name} (session {session_id}, {planned.phase}, "
                 f"{planned.display if planned.guided else 'outcomes only'})")
        runner = threading.Thread(target=service.run, name="session-service", daemon=True)
        reason = None
        done_button = threading.Event()

        def on_joystick(sample) -> None:
            try:
                msg = decode_message(sample.payload.to_bytes(), JoystickSample)
            except WireError:
                return  # the service counts refusals
            if len(msg.buttons) > DONE_BUTTON and msg.buttons[DONE_BUTTON]:
                done_button.set()

        done_sub = self.zs.declare_subscriber(keys.joystick, on_joystick)
        left: list[str] = []  # what went wrong with the remote hosts during the session
        self.instances = None

        def on_alive(sample) -> None:
            host = str(sample.key_expr).rsplit("/", 1)[-1]
            role = host.split("-", 1)[0]
            if role not in ("robot", "joystick"):
                return
            if sample.kind == zenoh.SampleKind.DELETE:
                left.append(f"the {role} host ({host}) left")
            elif self.instances is not None and host not in self.instances and host != role:
                left.append(f"a second {role} host ({host}) joined")

        alive_sub = self.zs.liveliness().declare_subscriber(keys.alive_all, on_alive) if self.hosts == "remote" else None
        try:
            self._start_hosts(planned, session_id)
            runner.start()
            deadline = time.time() + self.session_timeout_s
            teacher_done_at = None
            while runner.is_alive():
                for host, proc in self.procs.items():
                    if proc.poll() not in (None, 0):
                        raise HostFailed(f"the {host} host exited with code {proc.returncode} during {planned.name}; the session "
                                         "is left unfinished (set aside and recorded again when the run resumes)")
                if left:
                    raise HostFailed(f"{left[0]} during {planned.name}: the session is left unfinished "
                                     "(set aside and recorded again when the run resumes)")
                joystick = self.procs.get("joystick")
                if teacher_done_at is None and joystick is not None and joystick.poll() is not None:
                    teacher_done_at = time.time()  # the teacher's host finished: its last demo is answered
                if teacher_done_at is not None and time.time() - teacher_done_at > 2.0:
                    reason = "the teacher stopped"
                    break
                if self._coordinator_said_done():
                    reason = "the coordinator said done"
                    break
                if done_button.is_set():
                    reason = "the teacher said done"
                    break
                if time.time() > deadline:
                    reason = f"no end after {self.session_timeout_s:.0f} s"
                    break
                time.sleep(0.05)
            # Hosts first: what they sent (a last demo too) is then all in the service's
            # inbox, and the service handles it before it stops; nothing sent is lost.
            self._stop_hosts()
            drained = time.time() + 30.0
            while runner.is_alive() and not service.inbox.empty() and time.time() < drained:
                time.sleep(0.05)
            service.stop()
            runner.join(30.0)
            service.close(reason)
        except BaseException:
            # Interrupted: finalize the file without ending the session (set aside on resume).
            service.stop()
            if runner.ident is not None:  # (remote hosts that never joined: it never started)
                runner.join(10.0)
            service.abandon()
            self._stop_hosts()
            raise
        finally:
            done_sub.undeclare()
            if alive_sub is not None:
                alive_sub.undeclare()
        self.cursor.publish(**where, state="ended")
        ended = service.session.state.ended
        return ended.reason if ended is not None else "not ended"

    def close(self) -> None:
        # Each step even when one before failed: an open session keeps the process alive (issue 26).
        try:
            self._stop_hosts()
            if self.cursor.last_fields is not None:
                self.cursor.publish(**(self.cursor.last_fields | {"state": "done"}))  # the run stops here
        finally:
            try:
                if self.headset is not None:
                    self.headset.close()
                self.cursor.close()
            finally:
                self.zs.close()

    def __enter__(self) -> LiveRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_recorder(study_id: str, options: dict[str, Any]) -> LiveRecorder:
    """The ``lfdlog.study_recorders`` entry point ``live``: a ``LiveRecorder`` from the
    command line's options (``teacher``, ``signer``, ``time_scale``, ``cache``,
    ``headset_port``, ``done_input``)."""
    return LiveRecorder(study_id, **options)
