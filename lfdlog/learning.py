"""How a teaching session asks the learner: one place for the fit, the rule's helpers,
the proxy teacher and the random stream of a rule.

A session hands the learner its active demonstrations (``ActiveDemo``: the demo's grid
index and source, its samples on the task's time base, its start and goal) through an
``Assess`` function: fit a TP-GMM, score the grid, compute the entropy map
(``learner.assessment.assess``). ``assess_in_order`` (a ``ChainAssess``) is the plain one;
the experiment passes a memoised one (``lfdlog.experiment.MemoAssess``). ``respond``
adds the guidance rule's next point; the ``lookahead`` rule's predictions (with the
proxy teacher, ``PROXY``) and the ``disagreement`` rule's committee go through the same
``Assess``, so a memo serves them too.

With ``LearnerSettings.search == "warm"`` the fit of demos d1..dn starts from the fit of
d1..dn-1 (``ChainAssess`` keeps the fits of the prefixes it has seen and fits the
missing ones in order), so a fit depends on the demos and their order, never on what
else the session asked before: a re-scored session, a trial and a live session with the
same demos in the same order get the same fits; a lookahead prediction starts from the
current fit.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from learner.demos import DemoLibrary, LibrarySettings
from learner.guidance import GuidanceState, suggest
from learner.assessment import Update, assess, assess_many, disagreement, fit_policy, proxy_seed
from learner.settings import GuidanceSettings, LearnerSettings
from learner.scoring import Evaluation
from learner.task import TaskSpec
from learner.tpgmm import TPGMM

if TYPE_CHECKING:
    from .demo_cache import DemoCache

PROXY = "planner"  # the lookahead rule's proxy teacher: a planner demo library (its seed: learner.assessment.proxy_seed)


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
    ``learner.assessment.proxy_seed`` gives (by default not the session's own seed)."""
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


_CONTROLLER = None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS limited to one thread: the fit's matrices (a few hundred rows) are too small
    for threads to pay; on 2 cores the default (2 threads) made a fit 1.5-2x slower."""
    global _CONTROLLER
    from threadpoolctl import ThreadpoolController

    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        yield


DemoKey = Callable[[ActiveDemo], Hashable]
DemoArrays = Callable[[ActiveDemo], tuple[np.ndarray, np.ndarray, np.ndarray]]


def is_prediction(demo: ActiveDemo) -> bool:
    """A demo the lookahead's proxy teacher predicts (its source is a ``proxy_key``)."""
    return demo.source.startswith("proxy:")


def session_key(demo: ActiveDemo) -> Hashable:
    """A demo within one session: its id, source and grid index (a proxy's prediction
    has id -1 and the proxy's source)."""
    return (demo.demo_id, demo.source, demo.grid_index)


def own_arrays(demo: ActiveDemo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return demo.data, demo.start, demo.goal


class ChainAssess:
    """``learner.assessment.assess`` on the demos in the order given; with a warm start, from
    the fit of the same demos without the last one (see the module docstring).

    key : names a demo (equal keys must mean equal data); arrays : a demo's (data,
    start, goal). memo_updates : also keep every ``Update`` (the experiment shares them
    between trials; a session does not, to keep its memory small: it keeps only the
    warm start's fits).
    """

    def __init__(
        self,
        task: TaskSpec,
        learner: LearnerSettings,
        guidance: GuidanceSettings,
        key: DemoKey = session_key,
        arrays: DemoArrays = own_arrays,
        memo_updates: bool = False,
    ) -> None:
        self.task, self.learner, self.guidance = task, learner, guidance
        self.key, self.arrays = key, arrays
        self.warm = learner.warm_start
        self.models: dict[tuple[Hashable, ...], TPGMM] = {}
        self.updates: dict[tuple[Hashable, ...], Update] | None = {} if memo_updates else None

    def _inputs(self, demos: Sequence[ActiveDemo]) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        parts = [self.arrays(d) for d in demos]
        return [p[0] for p in parts], np.array([p[1] for p in parts]), np.array([p[2] for p in parts])

    def previous(self, demos: Sequence[ActiveDemo]) -> TPGMM | None:
        """The fit a fit of ``demos`` starts from: that of ``demos[:-1]`` (fitted now, in
        order from the longest prefix already fitted, when missing); None from scratch."""
        if not self.warm or len(demos) < 2:
            return None
        keys = tuple(self.key(d) for d in demos)
        n = len(demos) - 1
        m = n
        while m > 0 and keys[:m] not in self.models:
            m -= 1
        model = self.models[keys[:m]] if m > 0 else None
        for j in range(m + 1, n + 1):
            data, starts, goals = self._inputs(demos[:j])
            with one_blas_thread():
                model, _ = fit_policy(data, starts, goals, self.learner, model)
            self.models[keys[:j]] = model
        return model

    def __call__(self, demos: Sequence[ActiveDemo]) -> Update:
        keys = tuple(self.key(d) for d in demos)
        if self.updates is not None and keys in self.updates:
            return self.updates[keys]
        previous = self.previous(demos)
        data, starts, goals = self._inputs(demos)
        # A predicted demo (the lookahead's proxy teacher's) may get a quicker fit.
        predicted = bool(demos) and is_prediction(demos[-1])
        with one_blas_thread():
            out = assess(self.task, data, starts, goals, self.learner, self.guidance, previous, predicted)
        if self.warm and not predicted:
            self.models[keys] = out.model
        if self.updates is not None:
            self.updates[keys] = out
        return out


    def many(self, seqs: Sequence[Sequence[ActiveDemo]]) -> list[Update]:
        """``[self(demos) for demos in seqs]``, except that the sets which end in a
        predicted demo after the same active demos (the lookahead's candidates) are
        fitted in one batched EM (``learner.assessment.assess_many``)."""
        out: list[Update | None] = [None] * len(seqs)
        groups: dict[tuple[Hashable, ...], list[int]] = {}
        for n, demos in enumerate(seqs):
            keys = tuple(self.key(d) for d in demos)
            if self.updates is not None and keys in self.updates:
                out[n] = self.updates[keys]
            elif self.warm and len(demos) > 1 and is_prediction(demos[-1]):
                groups.setdefault(keys[:-1], []).append(n)
            else:
                out[n] = self(demos)
        for ns in groups.values():
            previous = self.previous(seqs[ns[0]])
            parts = [self._inputs(seqs[n]) for n in ns]
            with one_blas_thread():
                ups = assess_many(
                    self.task, [p[0] for p in parts], [p[1] for p in parts], [p[2] for p in parts],
                    self.learner, self.guidance, previous,
                )
            for n, u in zip(ns, ups):
                out[n] = u
                if self.updates is not None:
                    self.updates[tuple(self.key(d) for d in seqs[n])] = u
        return out  # type: ignore[return-value]


def assess_in_order(task: TaskSpec, learner: LearnerSettings, guidance: GuidanceSettings) -> Assess:
    """``learner.assessment.assess`` on the demos in the order given (a ``ChainAssess``)."""
    return ChainAssess(task, learner, guidance)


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

    # An Assess with a ``many`` method (ChainAssess) fits all candidates in one batch.
    many = getattr(run, "many", None)

    def lookahead_many(indices: Sequence[int]) -> list[Evaluation]:
        label = proxy_key(guidance)
        return [u.evaluation for u in many([[*demos, proxy_demo(task, proxy, i, label)] for i in indices])]  # type: ignore[misc, arg-type]

    def committee() -> np.ndarray:
        members = [run(demos[:k] + demos[k + 1 :]).evaluation.trajectories for k in range(len(demos))]
        return disagreement(current.evaluation.trajectories, members)

    demonstrated = [d.grid_index for d in demos]
    return GuidanceState(
        task, current.evaluation, current.entropy, demonstrated, rng, lookahead if proxy is not None else None, committee,
        guidance.heuristic, lookahead_many if proxy is not None and many is not None else None,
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
