"""The paper's preliminary simulation experiment (section IV-C), and more rules.

For each guidance rule x demo source x initial grid point, a trial is a teaching
session over an in-memory log (``MemoryLog``: nothing is recorded) driven by the one
teaching loop (``lfdlog.teaching.teach``): start with that point's demo, fit, score the
grid, follow the rule's next point with that point's demo from the source's library,
until the stop rule is met or ``max_demos`` is reached. ``learner.experiment.Trial``
keeps the number of demos, the final efficacy and efficiency, whether the stop rule was
met, and the sequence of points, all read from the session's state.

A fit depends only on the set of demos, so ``MemoAssess`` fits every demo set once per
run (in grid order) and shares it between trials, the lookahead rule's predictions and
the committee.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from learner.demos import DemoLibrary, LibrarySettings
from learner.experiment import Trial
from learner.guidance import check_rule
from learner.loop import GuidanceSettings, LearnerSettings, Update, assess
from learner.task import TaskSpec

from .errors import InvalidInputError
from .learning import PROXY, ActiveDemo, proxy_loader
from .log import MemoryLog
from .session import TeachingSession
from .teaching import teach


class MemoAssess:
    """``learner.loop.assess`` memoised by the set of (source, grid index) demos; each
    set is fitted in grid order with the library's demo data."""

    def __init__(self, task: TaskSpec, libraries: dict[str, DemoLibrary], learner: LearnerSettings, guidance: GuidanceSettings) -> None:
        self.task = task
        self.libraries = libraries
        self.learner = learner
        self.guidance = guidance
        self.memo: dict[tuple[tuple[str, int], ...], Update] = {}
        self._data: dict[tuple[str, int], np.ndarray] = {}
        self.starts, self.goals = task.situations()

    def _demo(self, source: str, i: int) -> np.ndarray:
        key = (source, i)
        if key not in self._data:
            self._data[key] = self.libraries[source].learning_data(i)
        return self._data[key]

    def __call__(self, demos: Sequence[ActiveDemo]) -> Update:
        key = tuple(sorted({(d.source, d.grid_index) for d in demos}))
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        idx = np.array([i for _, i in key])
        result = assess(
            self.task, [self._demo(s, i) for s, i in key], self.starts[idx], self.goals[idx], self.learner, self.guidance
        )
        self.memo[key] = result
        return result


def run_trial(memo: MemoAssess, rule: str, source: str, initial: int, max_demos: int, seed: int = 0) -> Trial:
    """One trial: teach from ``initial`` with ``rule`` and ``source`` demos."""
    rng = np.random.default_rng([seed, initial, sum(map(ord, rule)), sum(map(ord, source))])
    libraries = memo.libraries
    session = TeachingSession.start(
        MemoryLog(f"trial-{rule}-{source}-{initial}"),
        memo.task,
        memo.learner,
        replace(memo.guidance, rule=rule),
        seed=seed,
        condition=f"experiment {source}",
        time_ns=1,
        assess=memo,
        proxy=proxy_loader(memo.task, seed, libraries),
        rng=rng,
    )
    state = teach(session, libraries[source], initial, max_demos, guide_last=False)
    points = list(state.demonstrated)
    curve = [efficacy for _, efficacy in state.efficacy_curve]
    efficacy = curve[-1]
    return Trial(rule, source, int(initial), len(points), efficacy, efficacy / len(points), state.reached, points, curve)


def libraries_for(
    task: TaskSpec, sources: Sequence[str], rules: Sequence[str], seed: int, load: Callable[[TaskSpec, LibrarySettings], DemoLibrary]
) -> dict[str, DemoLibrary]:
    """The demo libraries a run needs: one per source, and the proxy teacher's for ``lookahead``."""
    needed = list(dict.fromkeys([*sources, *([PROXY] if "lookahead" in rules else [])]))
    return {s: load(task, LibrarySettings(source=s, seed=seed)) for s in needed}  # type: ignore[arg-type]


def run_experiment(
    task: TaskSpec,
    libraries: dict[str, DemoLibrary],
    rules: Sequence[str],
    sources: Sequence[str],
    points: Sequence[int],
    learner: LearnerSettings = LearnerSettings(),
    guidance: GuidanceSettings = GuidanceSettings(),
    max_demos: int = 20,
    seed: int = 0,
    progress: Callable[[Trial], None] | None = None,
    jobs: int = 1,
) -> list[Trial]:
    """All trials, in the order rule x source x initial point.

    ``libraries`` has one per source, and the planner's (``PROXY``) for ``lookahead``.
    ``jobs`` > 1 runs the initial points in that many worker processes (fork); the
    results do not depend on ``jobs``.
    """
    for s in sources:
        if s not in libraries:
            raise InvalidInputError(f"no demo library for source {s!r}")
    for r in rules:
        try:
            check_rule(r)
        except ValueError as exc:
            raise InvalidInputError(str(exc)) from None
    if "lookahead" in rules and PROXY not in libraries:
        raise InvalidInputError(f"the lookahead rule needs the {PROXY} library (its proxy teacher)")
    if max_demos < 1:
        raise InvalidInputError(f"max_demos must be at least 1, got {max_demos}")
    work = [(rule, source, p) for rule in rules for source in sources for p in points]
    if jobs <= 1 or len(work) < 2:
        memo = MemoAssess(task, libraries, learner, guidance)
        trials = []
        for rule, source, p in work:
            trials.append(run_trial(memo, rule, source, p, max_demos, seed))
            if progress:
                progress(trials[-1])
        return trials
    # Workers share nothing but the inputs; chunk by initial point so that trials that
    # revisit the same demo sets land in the same worker's memo.
    global _JOB
    _JOB = (task, libraries, learner, guidance, max_demos, seed)
    chunks = [[w for w in work if w[2] == p] for p in points]
    results: dict[tuple[str, str, int], Trial] = {}
    ctx = mp.get_context("fork")
    with ctx.Pool(jobs, initializer=_one_blas_thread) as pool:
        for chunk in pool.imap_unordered(_run_chunk, chunks):
            for trial in chunk:
                results[(trial.rule, trial.source, trial.initial_point)] = trial
                if progress:
                    progress(trial)
    return [results[w] for w in work]


def _one_blas_thread() -> None:
    # Each worker process keeps BLAS to one thread: with the default (one thread per
    # core) in every worker, the threads oversubscribe the cores and spin; measured on 2
    # cores, the full experiment took 155 s instead of 26 s.
    from threadpoolctl import threadpool_limits

    global _LIMITS
    _LIMITS = threadpool_limits(limits=1)


_LIMITS: object | None = None
_JOB: tuple | None = None
_WORKER_MEMO: MemoAssess | None = None


def _run_chunk(chunk: list[tuple[str, str, int]]) -> list[Trial]:
    global _WORKER_MEMO
    if _JOB is None:  # pragma: no cover - set by run_experiment before the pool forks
        raise RuntimeError("run_experiment sets the job before its workers start")
    task, libraries, learner, guidance, max_demos, seed = _JOB
    if _WORKER_MEMO is None:
        _WORKER_MEMO = MemoAssess(task, libraries, learner, guidance)
    return [run_trial(_WORKER_MEMO, rule, source, p, max_demos, seed) for rule, source, p in chunk]
