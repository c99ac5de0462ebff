"""How a teaching session asks the learner: one place for the fit, the rule's helpers,
the proxy teacher and the random stream of a rule.

A session hands the learner its active demonstrations (``ActiveDemo``: the demo's grid
index and source, its samples on the task's time base, its start and goal) through an
``Assess`` function: fit a TP-GMM, score the grid, compute the entropy map
(``learner.loop.assess``). ``assess_in_order`` is the plain one; the experiment passes
a memoised one (``lfdlog.experiment.MemoAssess``) because a fit depends only on the set
of demos. ``respond`` adds the guidance rule's next point; the ``lookahead`` rule's
predictions (with the proxy teacher, ``PROXY``) and the ``disagreement`` rule's committee
go through the same ``Assess``, so a memo serves them too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from learner.demos import DemoLibrary, LibrarySettings
from learner.guidance import GuidanceState, suggest
from learner.loop import GuidanceSettings, LearnerSettings, Update, assess, disagreement, proxy_seed
from learner.scoring import Evaluation
from learner.task import TaskSpec

if TYPE_CHECKING:
    from .demo_cache import DemoCache

PROXY = "planner"  # the lookahead rule's proxy teacher: a planner demo library (its seed: learner.loop.proxy_seed)


def proxy_key(guidance: GuidanceSettings) -> str:
    """The name of the lookahead proxy's library (in a ``libraries`` mapping and in the
    demos it predicts), e.g. ``proxy:independent``: never a source's own name, so that a
    memo never mistakes a predicted demo for one the teacher gave."""
    return f"proxy:{guidance.proxy}"


@dataclass(frozen=True)
class ActiveDemo:
    """One active demonstration as the learner sees it.

    data : (n_samples, 1 + D) on the task's time base; start, goal : (D,) metres.
    """

    demo_id: int
    source: str
    grid_index: int
    data: np.ndarray
    start: np.ndarray
    goal: np.ndarray


# Fit, evaluate over the grid and compute the entropy map of a set of demos (no suggestion).
Assess = Callable[[Sequence[ActiveDemo]], Update]


class ProxyTeacher(Protocol):
    """A demo library that predicts the demo a teacher would give at a grid point."""

    @property
    def source(self) -> str: ...

    def learning_data(self, index: int) -> np.ndarray: ...


def proxy_settings(guidance: GuidanceSettings, seed: int) -> LibrarySettings:
    """The settings of the lookahead proxy's library: the ``PROXY`` source at the seed
    ``learner.loop.proxy_seed`` gives (by default not the session's own seed)."""
    return LibrarySettings(source=PROXY, seed=proxy_seed(guidance, seed))  # type: ignore[arg-type]


def proxy_loader(
    task: TaskSpec,
    seed: int,
    guidance: GuidanceSettings,
    libraries: Mapping[str, DemoLibrary] | None = None,
    cache: DemoCache | None = None,
) -> Callable[[], DemoLibrary]:
    """The lookahead rule's proxy teacher: ``libraries[proxy_key(guidance)]`` when there,
    else the library of ``proxy_settings`` made (through ``cache`` if given) on first use."""

    def load() -> DemoLibrary:
        if libraries and proxy_key(guidance) in libraries:
            return libraries[proxy_key(guidance)]
        from .demo_cache import load_library

        return load_library(task, proxy_settings(guidance, seed), cache)

    return load


def assess_in_order(task: TaskSpec, learner: LearnerSettings, guidance: GuidanceSettings) -> Assess:
    """``learner.loop.assess`` on the demos in the order given."""

    def run(demos: Sequence[ActiveDemo]) -> Update:
        starts = np.array([d.start for d in demos])
        goals = np.array([d.goal for d in demos])
        return assess(task, [d.data for d in demos], starts, goals, learner, guidance)

    return run


def proxy_demo(task: TaskSpec, proxy: ProxyTeacher, index: int, label: str) -> ActiveDemo:
    """The demo the proxy teacher predicts at grid point ``index``, named ``label`` (its
    library's name, ``proxy_key``)."""
    starts, goals = task.situations()
    return ActiveDemo(-1, label, index, proxy.learning_data(index), starts[index], goals[index])


def guidance_state(
    task: TaskSpec,
    run: Assess,
    demos: Sequence[ActiveDemo],
    current: Update,
    rng: np.random.Generator,
    proxy: ProxyTeacher | None,
    guidance: GuidanceSettings,
) -> GuidanceState:
    """What a rule may look at, with the rule's helpers built over ``run``:
    ``lookahead(i)`` (needs ``proxy``) and the leave-one-out committee; the heuristic
    rule's reading comes from ``guidance``."""
    demos = list(demos)

    def lookahead(i: int) -> Evaluation:
        return run([*demos, proxy_demo(task, proxy, i, proxy_key(guidance))]).evaluation  # type: ignore[arg-type]

    def committee() -> np.ndarray:
        members = [run(demos[:k] + demos[k + 1 :]).evaluation.trajectories for k in range(len(demos))]
        return disagreement(current.evaluation.trajectories, members)

    demonstrated = [d.grid_index for d in demos]
    return GuidanceState(
        task, current.evaluation, current.entropy, demonstrated, rng, lookahead if proxy is not None else None, committee,
        guidance.heuristic,
    )


def respond(
    task: TaskSpec,
    guidance: GuidanceSettings,
    run: Assess,
    demos: Sequence[ActiveDemo],
    guided: bool,
    rng: np.random.Generator,
    proxy: Callable[[], ProxyTeacher] | None,
) -> Update:
    """Assess ``demos``; when ``guided`` and the stop rule is not met, add the rule's next
    grid index (``Update.suggestion``). ``proxy`` gives the proxy teacher when the rule
    needs one (it may be built on first use)."""
    out = run(demos)
    if guided and not out.evaluation.reached:
        teacher = proxy() if proxy is not None and guidance.rule == "lookahead" else None
        out = _with_suggestion(out, suggest(guidance.rule, guidance_state(task, run, demos, out, rng, teacher, guidance)))
    return out


def _with_suggestion(update: Update, index: int) -> Update:
    # A memoised Update is shared between trials: never change it in place.
    return Update(update.model, update.bic, update.evaluation, update.failure, update.entropy, int(index), dict(update.timings))
