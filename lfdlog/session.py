"""The teaching session: a command handler over its own events.

``TeachingSession`` takes what the teacher does (``record_demonstration``, ``discard``,
``change_phase``, ``end``), validates it, asks the learner (``lfdlog.learning``), builds
the events (``lfdlog.mapping``) and appends them through an ``EventLog`` (the MCAP
``SessionWriter`` or a ``MemoryLog``). After every change of the active demonstrations
it fits the learner (a TP-GMM's ``ModelFitted`` or a ProMP's ``PrimitiveFitted``), scores the grid (``PolicyEvaluated``), computes
the entropy map (``EntropyMapComputed``) and, in the training phase, the guidance
rule's next point (``GuidanceSuggested``); then what the teacher's display shows
(``GuidanceShown``, when the header asks for it: outcomes only outside training, the
session's display in training), so a study audit can prove its protocol. ``answer`` records a questionnaire.

Its state *is* ``replay.apply`` of what it appended (``session.state``, a
``SessionState``); beside it the session keeps only the demos' arrays by id (the events
hold the raw samples; the learner needs them on the time base). ``listeners`` are told
each appended event with the state after it. ``teach``, ``simulate``, the experiment,
rescore and the live service all drive this class.

Bad input (NaN or too short a trajectory, a start outside the start zone, a demo id
that does not exist) raises ``InvalidInputError`` before anything is appended.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from learner.demos import to_time_base
from learner.assessment import check_for_task
from learner.settings import GuidanceSettings, LearnerSettings
from learner.scoring import grid_indices
from learner.task import TaskSpec, task_from_dict

from .errors import InvalidInputError
from .events import (
    DEMO_SOURCES,
    CommandNotFollowed,
    PHASES,
    DemonstrationDiscarded,
    DemonstrationRecorded,
    DemonstrationRefused,
    Envelope,
    GuidanceShown,
    HeadsetCalibrated,
    HeadsetDrew,
    PhaseChanged,
    QuestionnaireAnswered,
    SessionEnded,
    SessionStarted,
)
from .learning import ActiveDemo, Assess, ProxyTeacher, assess_in_order, proxy_loader, respond
from .log import EventLog
from .mapping import (
    entropy_map_computed,
    fit_event,
    guidance_settings,
    guidance_suggested,
    learner_settings,
    policy_evaluated,
    session_header,
)
from .replay import SessionState, apply

GUIDED_PHASES = ("training",)  # the paper shows guidance only while training
# The line the headset shows above the grid with a suggestion (headset.js says the same).
GUIDANCE_INSTRUCTION = "Demonstrate from the ringed point {index}."

Listener = Callable[[Envelope, SessionState], None]


def new_session_id() -> str:
    return uuid.uuid4().hex[:16]


@dataclass(frozen=True)
class _Arrays:
    data: np.ndarray  # (n_samples, 1 + D) on the time base
    start: np.ndarray  # (D,) m
    goal: np.ndarray  # (D,) m


class TeachingSession:
    """One teaching session, appending to ``log`` (which it starts with ``header``).

    ``header`` is a ``SessionStarted`` event (payload only; the log seals it). Use
    ``TeachingSession.start`` to build one from settings.

    assess : fit + evaluate + entropy of a set of demos (default ``assess_in_order``; the
        experiment passes a memoised one).
    proxy : gives the ``lookahead`` rule's proxy teacher (default: the proxy library,
        ``lfdlog.learning.proxy_settings``, made on first use through the disk cache
        ``$LFDLOG_CACHE`` or ``~/.cache/lfdlog``, as the commands do).
    rng : the guidance rule's random stream for the whole session (default: a fresh
        ``default_rng([seed, n])`` for the n-th fit, so a re-scored session repeats it).
    """

    def __init__(
        self,
        log: EventLog,
        header: SessionStarted,
        *,
        assess: Assess | None = None,
        proxy: Callable[[], ProxyTeacher] | None = None,
        rng: np.random.Generator | None = None,
        listeners: tuple[Listener, ...] = (),
    ) -> None:
        try:
            self.task: TaskSpec = task_from_dict(header.task)
            self.learner: LearnerSettings = learner_settings(header.learner)
            self.guidance: GuidanceSettings = guidance_settings(header.guidance)
            check_for_task(self.learner, self.task)
        except ValueError as exc:
            raise InvalidInputError(f"session settings refused: {exc}") from None
        if header.phase not in PHASES:
            raise InvalidInputError(f"phase must be one of {PHASES}, got {header.phase!r}")
        self.log = log
        self.seed = header.seed
        self._assess = assess or assess_in_order(self.task, self.learner, self.guidance)
        self._proxy_source = proxy
        self._proxy: ProxyTeacher | None = None
        self._rng = rng
        self._arrays: dict[int, _Arrays] = {}
        self.listeners: list[Listener] = list(listeners)
        self.state = SessionState()
        # The header's own time, when given (a study's simulated clock), else now.
        self.header: SessionStarted = self._append(header, header.time_ns or None)  # type: ignore[assignment]
        self.log.sign_head()

    @classmethod
    def start(
        cls,
        log: EventLog,
        task: TaskSpec,
        learner: LearnerSettings = LearnerSettings(),
        guidance: GuidanceSettings = GuidanceSettings(),
        *,
        assess: Assess | None = None,
        proxy: Callable[[], ProxyTeacher] | None = None,
        rng: np.random.Generator | None = None,
        listeners: tuple[Listener, ...] = (),
        **header: Any,
    ) -> TeachingSession:
        """A new session with these settings; ``header``: the header's other fields, as
        ``lfdlog.mapping.session_header`` takes them (phase, participant, seed, notes...:
        listed there only); ``assess``, ``proxy``, ``rng`` and ``listeners`` as for the
        constructor. E.g. ``demo_source`` records how a simulated teacher's demos are made
        (``mapping.library_record``); ``shown_events`` records a ``GuidanceShown`` after each
        evaluation (a study's sessions do, so the audit can prove what the teacher saw);
        ``headset_key`` the headset host's public key whose reports it records."""
        return cls(log, session_header(task, learner, guidance, **header), assess=assess, proxy=proxy, rng=rng, listeners=listeners)

    def _append(self, event: Envelope, time_ns: int | None) -> Envelope:
        sealed = self.log.append(event, time_ns)
        self.state = apply(self.state, sealed)
        for listener in self.listeners:
            listener(sealed, self.state)
        return sealed

    # ------------------------------------------------------------------ what the fold says

    @property
    def phase(self) -> str:
        return self.state.phase

    @property
    def ended(self) -> bool:
        return self.state.ended is not None

    @property
    def n_active(self) -> int:
        return len(self.state.active_demos)

    @property
    def demonstrated(self) -> list[int]:
        """Grid index of each active demonstration, in order."""
        return list(self.state.demonstrated)

    @property
    def reached(self) -> bool:
        """The stop rule on the last evaluation."""
        return self.state.reached

    @property
    def last_suggestion(self) -> int | None:
        """The grid index shown to the teacher now (None: no guidance shown)."""
        return self.state.suggested_index

    # ------------------------------------------------------------------ teacher actions

    def _check_open(self) -> None:
        if self.ended:
            raise InvalidInputError("the session has ended: start a new session")

    def _situation(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Start, goal and grid index of a demonstration, or InvalidInputError."""
        task = self.task
        start, end = samples[0, 1:], samples[-1, 1:]
        starts, goals = task.situations()
        if task.grid_varies == "start":
            zone = task.grid
            n = zone.axes  # x and y, and z for a grid of layers (a flat zone's z is not a bound)
            inside = all(lo - 1e-9 <= x <= hi + 1e-9 for x, lo, hi in zip(start[:n], zone.lower[:n], zone.upper[:n]))
            if not inside:
                raise InvalidInputError(
                    f"the demonstration starts at {np.round(start, 4).tolist()} m, outside the start zone "
                    f"{list(zone.lower)} .. {list(zone.upper)}"
                )
            idx = int(grid_indices(task, start, tolerance=np.inf)[0])
            return start, goals[idx], idx
        fixed = starts[0]
        if np.linalg.norm(start - fixed) > 2 * task.goal_tolerance:
            raise InvalidInputError(
                f"the demonstration starts at {np.round(start, 4).tolist()} m, not at the task's start {np.round(fixed, 4).tolist()}"
            )
        idx = int(grid_indices(task, end, tolerance=np.inf)[0])
        return start, goals[idx], idx

    def record_demonstration(
        self,
        samples: np.ndarray,
        source: str = "human",
        suggested_index: int | None = None,
        time_ns: int | None = None,
        *,
        guide: bool = True,
    ) -> list[Envelope]:
        """Append a demonstration (samples (N, 1 + D): t in s, x in m) and the learner's response.

        ``guide=False`` leaves out the guidance for this once (a teacher that stops after
        this demo needs none). Returns the appended events: ``DemonstrationRecorded``
        then the derived ones.
        """
        self._check_open()
        if source not in DEMO_SOURCES:
            raise InvalidInputError(f"demo source must be one of {DEMO_SOURCES}, got {source!r}")
        try:
            arr = np.asarray(samples, dtype=float) if len(samples) else np.empty((0, 1 + self.task.dim))
        except (TypeError, ValueError):
            raise InvalidInputError(f"a demonstration must be an (N, {1 + self.task.dim}) array of numbers [t, x...]") from None
        if arr.ndim != 2 or arr.shape[1] != 1 + self.task.dim:
            raise InvalidInputError(f"a demonstration must have shape (N, {1 + self.task.dim}) [t, x...], got {arr.shape}")
        if arr.shape[0] < 2:
            raise InvalidInputError(f"a demonstration needs at least 2 samples, got {arr.shape[0]}")
        try:
            data = to_time_base(arr, self.task.n_samples)
        except ValueError as exc:
            raise InvalidInputError(f"demonstration refused: {exc}") from None
        start, goal, idx = self._situation(arr)
        if suggested_index is not None and not 0 <= suggested_index < self.task.n_points:
            raise InvalidInputError(f"suggested_index must be a grid index 0..{self.task.n_points - 1}, got {suggested_index}")
        demo_id = len(self.state.demos)
        event = self._append(
            DemonstrationRecorded(
                demo_id=demo_id,
                source=source,
                grid_index=idx,
                start=tuple(start.tolist()),
                goal=tuple(goal.tolist()),
                suggested_index=suggested_index,
                samples=tuple(tuple(row) for row in arr.tolist()),
                duration_s=float(arr[-1, 0] - arr[0, 0]),
            ),
            time_ns,
        )
        self._arrays[demo_id] = _Arrays(data, start, goal)
        out = [event] + self._refit(time_ns, guide)
        self.log.sign_head()  # the demo and the learner's answer to it
        return out

    def discard(self, demo_id: int, reason: str = "", time_ns: int | None = None) -> list[Envelope]:
        """Withdraw a demonstration (it stays in the log) and refit without it."""
        self._check_open()
        active = [d.demo_id for d in self.state.active_demos]
        if demo_id not in active:
            raise InvalidInputError(f"no active demonstration {demo_id} (active: {active})")
        event = self._append(DemonstrationDiscarded(demo_id=demo_id, reason=reason), time_ns)
        out = [event] + (self._refit(time_ns) if self.state.active_demos else [])
        self.log.sign_head()
        return out

    def change_phase(self, phase: str, reason: str = "", time_ns: int | None = None) -> Envelope:
        self._check_open()
        if phase not in PHASES:
            raise InvalidInputError(f"phase must be one of {PHASES}, got {phase!r}")
        event = self._append(PhaseChanged(phase=phase, reason=reason), time_ns)
        self.log.sign_head()
        return event

    def end(
        self,
        reason: str = "finished",
        time_ns: int | None = None,
        missed_samples: dict[str, int] | None = None,
        dropped_messages: int = 0,
        failure: str | None = None,
    ) -> Envelope:
        self._check_open()
        ev = self.state.evaluation
        n = self.n_active
        ended = self._append(
            SessionEnded(
                reason=reason,
                n_demos=n,
                efficacy=None if ev is None else ev.efficacy,
                efficiency=None if ev is None or n == 0 else ev.efficacy / n,
                reached=self.reached,
                missed_samples=dict(missed_samples or {}),
                dropped_messages=dropped_messages,
                failure=failure,
            ),
            time_ns,
        )
        self.log.sign_head()
        return ended

    # ------------------------------------------------------------------ learner response

    def _proxy_teacher(self) -> ProxyTeacher:
        if self._proxy is None:
            if self._proxy_source is None:  # rescore and the live service: the shared disk cache
                from .demo_cache import DemoCache, default_folder

                self._proxy_source = proxy_loader(self.task, self.seed, self.guidance, cache=DemoCache(default_folder()))
            self._proxy = self._proxy_source()
        return self._proxy

    def active(self) -> list[ActiveDemo]:
        """The active demonstrations with their arrays, in order."""
        out = []
        for d in self.state.active_demos:
            a = self._arrays[d.demo_id]
            out.append(ActiveDemo(d.demo_id, d.source, d.grid_index, a.data, a.start, a.goal))
        return out

    def _refit(self, time_ns: int | None, guide: bool = True) -> list[Envelope]:
        demos = self.active()
        guided = guide and self.phase in GUIDED_PHASES and self.guidance.display != "none"
        rng = self._rng if self._rng is not None else np.random.default_rng([self.seed, self.state.n_fits + 1])
        u = respond(self.task, self.guidance, self._assess, demos, guided, rng, self._proxy_teacher)
        fitted = self._append(fit_event(u, tuple(d.demo_id for d in demos)), time_ns)
        evaluated = self._append(policy_evaluated(u, fitted.seq, len(demos)), time_ns)
        entropy = self._append(entropy_map_computed(u, evaluated.seq, self.guidance), time_ns)
        out = [fitted, evaluated, entropy]
        suggestion = None
        if u.suggestion is not None:
            suggestion = self._append(guidance_suggested(u.suggestion, entropy.seq, self.guidance, self.task), time_ns)
            out.append(suggestion)
        if self.header.shown_events:
            out.append(self._append(self._shown(evaluated.seq, entropy, suggestion), time_ns))
        return out

    def _shown(self, evaluation_seq: int, entropy: Envelope, suggestion: Envelope | None) -> GuidanceShown:
        """What the display shows now: outcomes only, unless this is a guided phase with a
        suggestion (heatmap: the entropy map too, coloured over its own range; single: the
        suggested point). Both guided displays ring and number the point (the page's
        ``guidance()``; the browser test holds the two to the same values)."""
        display = self.guidance.display if suggestion is not None else "outcomes"
        if display not in ("heatmap", "single"):
            return GuidanceShown(display="outcomes", evaluation_seq=evaluation_seq)
        values = entropy.entropy  # type: ignore[attr-defined]
        index = suggestion.suggested_index  # type: ignore[union-attr]
        return GuidanceShown(
            display=display,  # type: ignore[arg-type]
            evaluation_seq=evaluation_seq,
            entropy_seq=entropy.seq if display == "heatmap" else None,
            suggestion_seq=suggestion.seq,  # type: ignore[union-attr]
            suggested_index=index,
            heat_range=(min(values), max(values)) if display == "heatmap" and values else None,
            marked_index=index,
            instruction=GUIDANCE_INSTRUCTION.format(index=index),
        )

    def answer(self, answered: QuestionnaireAnswered, time_ns: int | None = None) -> Envelope:
        """Record a questionnaire's answers (built and scored by ``lfdlog.study.questionnaires``)."""
        self._check_open()
        if answered.after_phase not in PHASES:
            raise InvalidInputError(f"a questionnaire comes after a phase {PHASES}, got {answered.after_phase!r}")
        return self._append(answered, time_ns)

    def record_refused_demonstration(self, refused: DemonstrationRefused, time_ns: int | None = None) -> Envelope:
        """Record a demonstration attempt that was refused before it could be recorded
        (the live service: too large for the wire, out of its contract), with its size."""
        self._check_open()
        return self._append(refused, time_ns)

    def record_robot_notice(self, notice: CommandNotFollowed, time_ns: int | None = None) -> Envelope:
        """Record a command the arm could not follow (the live service, from the robot host)."""
        self._check_open()
        if not isinstance(notice, CommandNotFollowed):
            raise InvalidInputError(f"a robot notice is a CommandNotFollowed, got {type(notice).__name__}")
        return self._append(notice, time_ns)

    def record_report(self, report: HeadsetCalibrated | HeadsetDrew, time_ns: int | None = None) -> Envelope:
        """Record what the headset reported (its calibration, what it drew), as given: the
        caller checked it (the service's ``ReportGate``: signed by the session's headset
        key, not replayed, naming this session's events; rescore: copied from the source,
        whose seqs and session its signature names)."""
        self._check_open()
        if not isinstance(report, (HeadsetCalibrated, HeadsetDrew)):
            raise InvalidInputError(f"a headset report is a HeadsetCalibrated or HeadsetDrew, got {type(report).__name__}")
        return self._append(report, time_ns)
