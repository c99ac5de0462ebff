"""The teaching session: the single writer of a session's events.

``TeachingSession`` takes what the teacher does (demonstrations, discards, phase changes)
and appends it, then what the learner makes of it: after every change of the active
demonstrations it fits the TP-GMM (``ModelFitted``), scores the grid
(``PolicyEvaluated``), computes the entropy map (``EntropyMapComputed``) and, in the
training phase, the guidance rule's next point (``GuidanceSuggested``). The simulator
and the live service drive the same class.

Bad input (NaN or too short a trajectory, a start outside the start zone, a demo id
that does not exist) raises ``InvalidInputError`` before anything is appended.
"""

from __future__ import annotations

import uuid
from dataclasses import asdict, dataclass

import numpy as np

from learner.demos import DemoLibrary, LibrarySettings, to_time_base
from learner.entropy import EntropyWeights
from learner.experiment import PROXY
from learner.loop import GuidanceSettings, LearnerSettings, Update, assess, proxy_seed, update
from learner.task import TaskSpec, task_from_dict

from . import __version__
from .codec import trajectories_digest
from .errors import InvalidInputError
from .events import (
    DEMO_SOURCES,
    PHASES,
    DemonstrationDiscarded,
    DemonstrationRecorded,
    DerivedFrom,
    EntropyMapComputed,
    Envelope,
    GuidanceConfig,
    GuidanceSuggested,
    LearnerConfig,
    ModelFitted,
    PhaseChanged,
    PolicyEvaluated,
    SessionEnded,
    SessionStarted,
)
from .store import SessionWriter

GUIDED_PHASES = ("training",)  # the paper shows guidance only while training


def new_session_id() -> str:
    return uuid.uuid4().hex[:16]


def learner_settings(cfg: LearnerConfig) -> LearnerSettings:
    # LearnerConfig is the stored (versioned) form of LearnerSettings: the same fields.
    return LearnerSettings(**cfg.model_dump())


def guidance_settings(cfg: GuidanceConfig) -> GuidanceSettings:
    fields = cfg.model_dump()
    return GuidanceSettings(**{**fields, "weights": EntropyWeights(*cfg.weights)})


@dataclass
class _Demo:
    demo_id: int
    data: np.ndarray  # on the time base
    start: np.ndarray
    goal: np.ndarray
    grid_index: int


class TeachingSession:
    """One teaching session, writing through ``writer`` (which it starts with the header).

    ``header`` is a ``SessionStarted`` event (payload only; the writer seals it). Use
    ``TeachingSession.start`` to build one from settings.
    """

    def __init__(self, writer: SessionWriter, header: SessionStarted, proxy: DemoLibrary | None = None) -> None:
        try:
            self.task: TaskSpec = task_from_dict(header.task)
            self.learner = learner_settings(header.learner)
            self.guidance = guidance_settings(header.guidance)
        except ValueError as exc:
            raise InvalidInputError(f"session settings refused: {exc}") from None
        if header.phase not in PHASES:
            raise InvalidInputError(f"phase must be one of {PHASES}, got {header.phase!r}")
        self.writer = writer
        self.seed = header.seed
        self.phase = header.phase
        self._proxy = proxy
        self._demos: list[_Demo] = []
        self._next_id = 0
        self._refits = 0
        self.last: Update | None = None
        self.last_suggestion: int | None = None
        self.ended = False
        self.header = writer.append(header)

    @classmethod
    def start(
        cls,
        writer: SessionWriter,
        task: TaskSpec,
        learner: LearnerSettings = LearnerSettings(),
        guidance: GuidanceSettings = GuidanceSettings(),
        *,
        phase: str = "training",
        participant: str = "",
        condition: str = "",
        seed: int = 0,
        derived_from: DerivedFrom | None = None,
        notes: str = "",
        time_ns: int | None = None,
    ) -> TeachingSession:
        header = SessionStarted(
            time_ns=time_ns or 0,
            tool_version=__version__,
            task=task.model_dump(mode="json"),
            learner=LearnerConfig(**asdict(learner)),
            guidance=GuidanceConfig(**{**asdict(guidance), "weights": guidance.weights.as_tuple()}),
            phase=phase,
            participant=participant,
            condition=condition,
            seed=seed,
            derived_from=derived_from,
            notes=notes,
        )
        return cls(writer, header)

    # ------------------------------------------------------------------ teacher actions

    def _check_open(self) -> None:
        if self.ended:
            raise InvalidInputError("the session has ended: start a new session")

    def _situation(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Start, goal and grid index of a demonstration, or InvalidInputError."""
        task = self.task
        start, end = samples[0, 1:], samples[-1, 1:]
        starts, goals = task.situations()
        pts = task.grid_points()
        if task.grid_varies == "start":
            zone = task.grid
            inside = all(lo - 1e-9 <= x <= hi + 1e-9 for x, lo, hi in zip(start[:2], zone.lower[:2], zone.upper[:2]))
            if not inside:
                raise InvalidInputError(
                    f"the demonstration starts at {np.round(start, 4).tolist()} m, outside the start zone "
                    f"{list(zone.lower)} .. {list(zone.upper)}"
                )
            idx = int(np.argmin(np.linalg.norm(pts - start, axis=1)))
            return start, goals[idx], idx
        fixed = starts[0]
        if np.linalg.norm(start - fixed) > 2 * task.goal_tolerance:
            raise InvalidInputError(
                f"the demonstration starts at {np.round(start, 4).tolist()} m, not at the task's start {np.round(fixed, 4).tolist()}"
            )
        idx = int(np.argmin(np.linalg.norm(pts - end, axis=1)))
        return start, goals[idx], idx

    def record_demonstration(
        self,
        samples: np.ndarray,
        source: str = "human",
        suggested_index: int | None = None,
        time_ns: int | None = None,
    ) -> list[Envelope]:
        """Append a demonstration (samples (N, 1 + D): t in s, x in m) and the learner's response.

        Returns the appended events: ``DemonstrationRecorded`` then the derived ones.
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
        demo_id = self._next_id
        event = self.writer.append(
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
        self._next_id += 1
        self._demos.append(_Demo(demo_id, data, start, goal, idx))
        return [event] + self._refit(time_ns)

    def discard(self, demo_id: int, reason: str = "", time_ns: int | None = None) -> list[Envelope]:
        """Withdraw a demonstration (it stays in the log) and refit without it."""
        self._check_open()
        if demo_id not in {d.demo_id for d in self._demos}:
            known = [d.demo_id for d in self._demos]
            raise InvalidInputError(f"no active demonstration {demo_id} (active: {known})")
        event = self.writer.append(DemonstrationDiscarded(demo_id=demo_id, reason=reason), time_ns)
        self._demos = [d for d in self._demos if d.demo_id != demo_id]
        return [event] + (self._refit(time_ns) if self._demos else [])

    def change_phase(self, phase: str, reason: str = "", time_ns: int | None = None) -> Envelope:
        self._check_open()
        if phase not in PHASES:
            raise InvalidInputError(f"phase must be one of {PHASES}, got {phase!r}")
        self.phase = phase
        return self.writer.append(PhaseChanged(phase=phase, reason=reason), time_ns)

    def end(
        self,
        reason: str = "finished",
        time_ns: int | None = None,
        missed_samples: dict[str, int] | None = None,
        dropped_messages: int = 0,
    ) -> Envelope:
        self._check_open()
        ev = self.last.evaluation if self.last else None
        n = len(self._demos)
        event = self.writer.append(
            SessionEnded(
                reason=reason,
                n_demos=n,
                efficacy=None if ev is None else ev.efficacy,
                efficiency=None if ev is None or n == 0 else ev.efficiency(n),
                reached=bool(ev is not None and ev.reached),
                missed_samples=dict(missed_samples or {}),
                dropped_messages=dropped_messages,
            ),
            time_ns,
        )
        self.ended = True
        return event

    def set_proxy(self, proxy: DemoLibrary | None) -> None:
        """The lookahead rule's proxy teacher (default: the task's planner library, built on demand)."""
        self._proxy = proxy

    # ------------------------------------------------------------------ learner response

    @property
    def n_active(self) -> int:
        return len(self._demos)

    @property
    def demonstrated(self) -> list[int]:
        """Grid index of each active demonstration, in order."""
        return [d.grid_index for d in self._demos]

    @property
    def reached(self) -> bool:
        return bool(self.last is not None and self.last.evaluation.reached)

    def _proxy_teacher(self) -> DemoLibrary:
        if self._proxy is None:
            self._proxy = DemoLibrary.build(self.task, LibrarySettings(source=PROXY, seed=proxy_seed(self.guidance, self.seed)))
        return self._proxy

    def _refit(self, time_ns: int | None) -> list[Envelope]:
        demos = self._demos
        self._refits += 1
        rng = np.random.default_rng([self.seed, self._refits])
        guided = self.phase in GUIDED_PHASES and self.guidance.display != "none"
        proxy = self._proxy_teacher() if guided and self.guidance.rule == "lookahead" else None
        args = (
            self.task,
            [d.data for d in demos],
            np.array([d.start for d in demos]),
            np.array([d.goal for d in demos]),
        )
        if guided:
            u = update(*args, [d.grid_index for d in demos], self.learner, self.guidance, rng, proxy)
        else:
            u = assess(*args, self.learner, self.guidance)
        self.last = u
        m, ev = u.model, u.evaluation
        out: list[Envelope] = []
        fitted = self.writer.append(
            ModelFitted(
                demo_ids=tuple(d.demo_id for d in demos),
                n_components=m.n_components,
                bic={str(k): float(v) for k, v in u.bic.items() if np.isfinite(v)},
                priors=tuple(m.priors_.tolist()),
                means=tuple(tuple(tuple(r) for r in comp) for comp in m.means_.tolist()),
                covariances=tuple(tuple(tuple(tuple(r) for r in fr) for fr in comp) for comp in m.covariances_.tolist()),
                n_iter=m.n_iter_,
                converged=m.converged_,
                log_likelihood=float(m.log_likelihood_),
                reg=m.reg,
                fit_s=u.timings.get("fit_s", 0.0),
            ),
            time_ns,
        )
        out.append(fitted)
        evaluated = self.writer.append(
            PolicyEvaluated(
                model_seq=fitted.seq,
                d_goal=tuple(ev.d_goal.tolist()),
                n_collision=tuple(int(x) for x in ev.n_collision),
                n_outside=tuple(int(x) for x in ev.n_outside),
                success=tuple(bool(x) for x in ev.success),
                efficacy=ev.efficacy,
                efficiency=ev.efficiency(len(demos)),
                n_demos=len(demos),
                trajectories_sha256=trajectories_digest(ev.trajectories),
            ),
            time_ns,
        )
        out.append(evaluated)
        entropy = self.writer.append(
            EntropyMapComputed(
                evaluation_seq=evaluated.seq,
                weights=self.guidance.weights.as_tuple(),
                formula=self.guidance.formula,
                failure=tuple(u.failure.tolist()),
                entropy=tuple(u.entropy.tolist()),
            ),
            time_ns,
        )
        out.append(entropy)
        self.last_suggestion = None
        if guided and u.suggestion is not None and not ev.reached:
            point = self.task.grid_points()[u.suggestion]
            out.append(
                self.writer.append(
                    GuidanceSuggested(
                        entropy_seq=entropy.seq,
                        rule=self.guidance.rule,
                        display=self.guidance.display,
                        suggested_index=int(u.suggestion),
                        point=tuple(point.tolist()),
                    ),
                    time_ns,
                )
            )
            self.last_suggestion = int(u.suggestion)
        return out
