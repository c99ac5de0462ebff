"""The one teaching loop of a simulated teacher, and its choice of the next point.

``teach`` drives a ``TeachingSession`` with demos from a demo library: the first at
``start_index``, then at the point the session shows (``next_point``), until the stop
rule is met or ``max_demos`` demos are active (``finished``). ``lfdlog teach``,
``lfdlog simulate``, the experiment's trials and the live simulated teacher
(``bridges.hosts``, over the wire: it folds the events it receives and waits until
they have ``answered`` its demo) all use it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from learner.guidance import GuidanceState, suggest
from learner.scoring import STOP_EFFICACY
from learner.task import TaskSpec

from .errors import InvalidInputError
from .events import Envelope
from .mapping import evaluation
from .replay import SessionState
from .session import GUIDED_PHASES, TeachingSession


class DemoSource(Protocol):
    """What the simulated teacher demonstrates from (a ``learner.demos.DemoLibrary``)."""

    @property
    def source(self) -> str: ...

    def demo(self, index: int) -> np.ndarray: ...


def next_point(state: SessionState, task: TaskSpec) -> int:
    """Where the simulated teacher demonstrates next: the point the session shows, or,
    when it shows none (a phase or display without guidance), the entropy rule's point
    on the last evaluation, as a trained teacher would choose."""
    if state.suggestion is not None:
        return state.suggestion.suggested_index
    if state.evaluation is None or state.entropy is None:
        raise InvalidInputError("no evaluation yet: the first demonstration's point is the teacher's to choose")
    shown = GuidanceState(task, evaluation(state.evaluation, task), np.asarray(state.entropy.entropy), list(state.demonstrated))
    return suggest("entropy", shown)


def finished(state: SessionState, max_demos: int) -> bool:
    """The session ended, met the stop rule, or has ``max_demos`` active demos."""
    return state.ended is not None or state.reached or len(state.active_demos) >= max_demos


def check_plan(task: TaskSpec, start_index: int, max_demos: int) -> None:
    if not 0 <= start_index < task.n_points:
        raise InvalidInputError(f"the start must be a grid index 0..{task.n_points - 1}, got {start_index}")
    if max_demos < 1:
        raise InvalidInputError(f"max_demos must be at least 1, got {max_demos}")


def teach(
    session: TeachingSession,
    library: DemoSource,
    start_index: int,
    max_demos: int,
    *,
    source: str | None = None,
    on_events: Callable[[list[Envelope]], None] | None = None,
    guide_last: bool = True,
) -> SessionState:
    """Teach until ``finished``; returns the state after the last demo's response (the
    session stays open: the caller ends it). ``source`` is recorded on each demo
    (default: the library's). ``guide_last=False`` asks for no guidance after the
    ``max_demos``-th demo (nobody follows it; the experiment saves the rule's work)."""
    check_plan(session.task, start_index, max_demos)
    index, suggested = start_index, None
    while True:
        last = len(session.state.active_demos) + 1 >= max_demos
        events = session.record_demonstration(
            library.demo(index), source=source or library.source, suggested_index=suggested, guide=guide_last or not last
        )
        if on_events:
            on_events(events)
        state = session.state
        if finished(state, max_demos):
            return state
        suggested = state.suggested_index
        index = next_point(state, session.task)


def stop_rule_text() -> str:
    """The stop rule in words, e.g. ``90 % of the grid`` (``learner.scoring.STOP_EFFICACY``)."""
    return f"{STOP_EFFICACY * 100:.0f} % of the grid"


def end_reason(state: SessionState, max_demos: int) -> str:
    return f"reached {stop_rule_text()}" if state.reached else f"stopped at {max_demos} demonstrations"


def answered(state: SessionState, n_demos: int) -> bool:
    """The session has answered the ``n_demos``-th demonstration (its evaluation and
    entropy map are in, and the suggestion if one is due), or has ended."""
    if state.ended is not None:
        return True
    if len(state.demos) < n_demos or state.entropy is None or state.entropy.seq < state.demos[-1].seq:
        return False
    header = state.header
    guided = header is None or (state.phase in GUIDED_PHASES and header.guidance.display != "none")
    return state.suggestion is not None or not guided or state.reached
