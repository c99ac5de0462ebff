"""Replay: the session state as a pure fold over its events.

``fold(events)`` starts from the empty state and applies each event with ``apply``; both
are pure (they return new frozen states and never touch their inputs), so
``fold(a + b) == fold(b, start=fold(a))``. The live ``TeachingSession`` keeps no other
state than ``apply`` of what it appended, so a replayed recording gives exactly the
state the live session had. ``fold(..., until_seq=N)`` or ``until_time_ns=T`` stops
there: "what did the participant see before demo 3".
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

from .events import (
    DemonstrationDiscarded,
    DemonstrationRecorded,
    EntropyMapComputed,
    Envelope,
    GuidanceShown,
    GuidanceSuggested,
    HeadsetCalibrated,
    HeadsetDrew,
    ModelFitted,
    PrimitiveFitted,
    PhaseChanged,
    PolicyEvaluated,
    QuestionnaireAnswered,
    SessionEnded,
    SessionStarted,
)


@dataclass(frozen=True)
class DemoSummary:
    demo_id: int
    seq: int
    source: str
    grid_index: int
    suggested_index: int | None
    n_samples: int
    duration_s: float
    active: bool = True
    discard_reason: str = ""


@dataclass(frozen=True)
class SessionState:
    """What a session amounts to after some of its events."""

    session_id: str = ""
    header: SessionStarted | None = None
    phase: str = ""
    last_seq: int = -1
    last_time_ns: int = 0
    counts: tuple[tuple[str, int], ...] = ()
    demos: tuple[DemoSummary, ...] = ()
    model: ModelFitted | PrimitiveFitted | None = None  # the last fit, of either learner family
    evaluation: PolicyEvaluated | None = None
    entropy: EntropyMapComputed | None = None
    suggestion: GuidanceSuggested | None = None
    ended: SessionEnded | None = None
    efficacy_curve: tuple[tuple[int, float], ...] = field(default=())  # (n_demos, efficacy) per evaluation
    shown: GuidanceShown | None = None  # what the teacher's display shows now (study events)
    displays: tuple[str, ...] = ()  # every display shown so far, in order
    answers: tuple[QuestionnaireAnswered, ...] = ()
    calibration: HeadsetCalibrated | None = None  # where the headset placed the grid (the latest)
    drawn: HeadsetDrew | None = None  # what the headset last reported it drew

    @property
    def active_demos(self) -> tuple[DemoSummary, ...]:
        return tuple(d for d in self.demos if d.active)

    @property
    def demonstrated(self) -> tuple[int, ...]:
        """Grid index of each active demonstration, in order."""
        return tuple(d.grid_index for d in self.demos if d.active)

    @property
    def n_fits(self) -> int:
        """How many fits (``ModelFitted`` or ``PrimitiveFitted`` events) so far."""
        counts = dict(self.counts)
        return counts.get("ModelFitted", 0) + counts.get("PrimitiveFitted", 0)

    @property
    def reached(self) -> bool:
        """The stop rule (``learner.scoring.STOP_EFFICACY``) on the last evaluation."""
        from learner.scoring import STOP_EFFICACY  # here: the fold itself needs no numerics

        return self.evaluation is not None and self.evaluation.efficacy >= STOP_EFFICACY

    @property
    def suggested_index(self) -> int | None:
        """The grid index the teacher is shown now, if any."""
        return None if self.suggestion is None else self.suggestion.suggested_index

    def summary(self) -> dict[str, Any]:
        """A JSON-ready digest (what ``lfdlog replay --json`` prints)."""
        ev, ent, sug = self.evaluation, self.entropy, self.suggestion
        return {
            "session_id": self.session_id,
            "last_seq": self.last_seq,
            "phase": self.phase,
            "counts": dict(self.counts),
            "demos": [vars(d) for d in self.demos],
            "n_active_demos": len(self.active_demos),
            "model": None
            if self.model is None
            else {"seq": self.model.seq, "demo_ids": list(self.model.demo_ids),
                  **({"n_basis": self.model.n_basis} if isinstance(self.model, PrimitiveFitted) else {"n_components": self.model.n_components})},
            "evaluation": None
            if ev is None
            else {"seq": ev.seq, "efficacy": ev.efficacy, "efficiency": ev.efficiency, "success": list(ev.success)},
            "entropy": None if ent is None else {"seq": ent.seq, "formula": ent.formula, "weights": list(ent.weights), "entropy": list(ent.entropy)},
            "suggestion": None
            if sug is None
            else {"seq": sug.seq, "rule": sug.rule, "display": sug.display, "index": sug.suggested_index, "point": list(sug.point)},
            "ended": None if self.ended is None else {"reason": self.ended.reason, "efficacy": self.ended.efficacy, "reached": self.ended.reached},
            "efficacy_curve": [list(x) for x in self.efficacy_curve],
        } | self._headset_summary()

    def _headset_summary(self) -> dict[str, Any]:
        # Only for sessions with headset events, so older sessions' digests stay as they were.
        if self.calibration is None and self.drawn is None:
            return {}
        c, d = self.calibration, self.drawn
        return {
            "headset": {
                "calibration": None if c is None else {"seq": c.seq, "method": c.method, "reference_space": c.reference_space,
                                                       "position": list(c.position), "orientation": list(c.orientation)},
                "drawn": None if d is None else {"seq": d.seq, "display": d.display, "drawn_seq": d.drawn_seq, "evaluation_seq": d.evaluation_seq},
            }
        }


def _bump(counts: tuple[tuple[str, int], ...], kind: str) -> tuple[tuple[str, int], ...]:
    d = dict(counts)
    d[kind] = d.get(kind, 0) + 1
    return tuple(sorted(d.items()))


def apply(state: SessionState, event: Envelope) -> SessionState:
    """The state after ``event``."""
    kind = event.kind  # type: ignore[attr-defined]
    s = replace(state, last_seq=event.seq, last_time_ns=event.time_ns, counts=_bump(state.counts, kind))
    if isinstance(event, SessionStarted):
        return replace(s, session_id=event.session_id, header=event, phase=event.phase)
    if isinstance(event, PhaseChanged):
        # A new phase shows no guidance from the previous one.
        return replace(s, phase=event.phase, suggestion=None)
    if isinstance(event, DemonstrationRecorded):
        demo = DemoSummary(
            event.demo_id, event.seq, event.source, event.grid_index, event.suggested_index, len(event.samples), event.duration_s
        )
        # A demonstration answers the suggestion shown before it (followed or not): from
        # here nothing is suggested until the fit it causes suggests anew (the headset page
        # clears its ring here too).
        return replace(s, demos=s.demos + (demo,), suggestion=None)
    if isinstance(event, DemonstrationDiscarded):
        demos = tuple(replace(d, active=False, discard_reason=event.reason) if d.demo_id == event.demo_id else d for d in s.demos)
        return replace(s, demos=demos)
    if isinstance(event, (ModelFitted, PrimitiveFitted)):
        # A new fit supersedes the guidance derived from the previous one.
        return replace(s, model=event, suggestion=None)
    if isinstance(event, PolicyEvaluated):
        return replace(s, evaluation=event, efficacy_curve=s.efficacy_curve + ((event.n_demos, event.efficacy),))
    if isinstance(event, EntropyMapComputed):
        return replace(s, entropy=event)
    if isinstance(event, GuidanceSuggested):
        return replace(s, suggestion=event)
    if isinstance(event, SessionEnded):
        return replace(s, ended=event, suggestion=None)
    if isinstance(event, GuidanceShown):
        return replace(s, shown=event, displays=s.displays + (event.display,))
    if isinstance(event, QuestionnaireAnswered):
        return replace(s, answers=s.answers + (event,))
    if isinstance(event, HeadsetCalibrated):
        return replace(s, calibration=event)
    if isinstance(event, HeadsetDrew):
        return replace(s, drawn=event)
    return s  # device samples only count


def fold(
    events: Iterable[Envelope],
    start: SessionState | None = None,
    until_seq: int | None = None,
    until_time_ns: int | None = None,
) -> SessionState:
    """Apply ``events`` in order from ``start`` (default: the empty state), stopping
    after ``until_seq`` or before the first event later than ``until_time_ns``."""
    state = start or SessionState()
    for event in events:
        if until_seq is not None and event.seq > until_seq:
            break
        if until_time_ns is not None and event.time_ns > until_time_ns:
            break
        state = apply(state, event)
    return state
