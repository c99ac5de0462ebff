"""A simulated teacher runs a teaching session and records it.

The teacher gives its first demonstration at ``start_index`` and then follows the
session's suggestion each time; where the session shows no suggestion (a phase without
guidance) it follows the rule's choice all the same. Its demos come from a demo library
(``planner`` or ``expert``), as in the paper's simulation.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from learner.demos import DemoLibrary, LibrarySettings
from learner.loop import GuidanceSettings, LearnerSettings
from learner.task import TaskSpec

from .errors import InvalidInputError
from .events import Envelope
from .session import TeachingSession, new_session_id
from .store import SessionWriter


def _own_choice(session: TeachingSession) -> int:
    """Where the simulated teacher goes when the session shows no suggestion (a phase or
    display without guidance): the entropy rule's point, as a trained teacher would."""
    from learner.guidance import GuidanceState, suggest

    last = session.last
    assert last is not None
    state = GuidanceState(session.task, last.evaluation, last.entropy, session.demonstrated)
    return suggest("entropy", state)


def simulate(
    path: str | Path,
    task: TaskSpec,
    source: str = "expert",
    learner: LearnerSettings = LearnerSettings(),
    guidance: GuidanceSettings = GuidanceSettings(),
    *,
    seed: int = 0,
    max_demos: int = 20,
    start_index: int = 0,
    session_id: str | None = None,
    participant: str = "simulated",
    cache_dir: str | Path | None = None,
    on_events: Callable[[list[Envelope]], None] | None = None,
) -> TeachingSession:
    """Teach ``task`` into a new session file at ``path``; returns the ended session."""
    if not 0 <= start_index < task.n_points:
        raise InvalidInputError(f"start index must be a grid index 0..{task.n_points - 1}, got {start_index}")
    if max_demos < 1:
        raise InvalidInputError(f"max_demos must be at least 1, got {max_demos}")
    library = DemoLibrary.build(task, LibrarySettings(source=source, seed=seed), cache_dir=cache_dir)  # type: ignore[arg-type]
    proxy = None
    if guidance.rule == "lookahead":
        proxy = library if source == "planner" else DemoLibrary.build(task, LibrarySettings(source="planner", seed=seed), cache_dir=cache_dir)
    with SessionWriter(path, session_id or new_session_id()) as writer:
        session = TeachingSession.start(writer, task, learner, guidance, participant=participant, seed=seed, condition=f"simulated {source}")
        session.set_proxy(proxy)
        if on_events:
            on_events([session.header])
        index, suggested = start_index, None
        while True:
            events = session.record_demonstration(library.demo(index), source=source, suggested_index=suggested)
            if on_events:
                on_events(events)
            if session.reached or session.n_active >= max_demos:
                break
            suggested = session.last_suggestion
            index = suggested if suggested is not None else _own_choice(session)
        reason = "reached 90 % of the grid" if session.reached else f"stopped at {max_demos} demonstrations"
        ended = session.end(reason)
        if on_events:
            on_events([ended])
    return session
