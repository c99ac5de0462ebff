"""The paper's preliminary simulation experiment (section IV-C), and more rules.

For each guidance rule x demo source x initial grid point, a trial is a teaching
session over an in-memory log (``MemoryLog``: nothing is recorded) driven by the one
teaching loop (``lfdlog.teaching.teach``): start with that point's demo, fit, score the
grid, follow the rule's next point with that point's demo from the source's library,
until the stop rule is met or ``max_demos`` is reached. ``learner.trials.Trial``
keeps the number of demos, the final efficacy and efficiency, whether the stop rule was
met, and the sequence of points, all read from the session's state.

A fit from scratch depends only on the set of demos, so ``MemoAssess`` fits every demo
set once per run (in grid order) and shares it between trials, the lookahead rule's
predictions and the committee; a warm-started fit (``LearnerSettings.search="warm"``)
depends on the order too, so then it fits every demo sequence once, each from the fit
of its prefix (``lfdlog.learning.ChainAssess``). The memo holds Updates scored under the
run's base entropy settings; a trial whose rule reads eq. 1-2 differently (a
``RULE_VARIANTS`` label such as ``entropy-paper``) gets them through
``MemoAssess.under``, re-scored under its own (the fits are shared, the maps are not).
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence

import numpy as np

from learner.demos import DemoLibrary, LibrarySettings
from learner.trials import Trial
from learner.assessment import Update, assess, entropy_key, rescored, rule_settings
from learner.settings import GuidanceSettings, LearnerSettings
from learner.task import TaskSpec

from .errors import InvalidInputError
from .events import FIT_KINDS
from .learning import ActiveDemo, ChainAssess, one_blas_thread, proxy_key, proxy_loader, proxy_settings
from .log import MemoryLog
from .session import TeachingSession
from .teaching import teach


class MemoAssess:
    """``learner.assessment.assess`` memoised by the set of (source, grid index) demos; each
    set is fitted in grid order with the library's demo data."""

    def __init__(self, task: TaskSpec, libraries: dict[str, DemoLibrary], learner: LearnerSettings, guidance: GuidanceSettings) -> None:
        self.task = task
        self.libraries = libraries
        self.learner = learner
        self.guidance = guidance
        self.memo: dict[tuple[tuple[str, int], ...], Update] = {}
        self._data: dict[tuple[str, int], np.ndarray] = {}
        self.starts, self.goals = task.situations()
        self.chain = ChainAssess(
            task, learner, guidance,
            key=lambda d: (d.source, d.grid_index),
            arrays=lambda d: (self._demo(d.source, d.grid_index), self.starts[d.grid_index], self.goals[d.grid_index]),
            memo_updates=True,
        )

    def _demo(self, source: str, i: int) -> np.ndarray:
        key = (source, i)
        if key not in self._data:
            self._data[key] = self.libraries[source].learning_data(i)
        return self._data[key]

    def many(self, seqs: Sequence[Sequence[ActiveDemo]]) -> list[Update]:
        """Several demo sets at once: the warm chain fits them in one batch (the
        lookahead's predictions); from scratch, one by one through the memo."""
        return self.chain.many(seqs) if self.chain.warm else [self(d) for d in seqs]

    def under(self, guidance: GuidanceSettings) -> MemoAssess | Rescored:
        """This memo for a trial under ``guidance``: itself when the entropy settings are
        the base's, else a view that re-scores every Update under ``guidance``'s."""
        return self if entropy_key(guidance) == entropy_key(self.guidance) else Rescored(self, guidance)

    def __call__(self, demos: Sequence[ActiveDemo]) -> Update:
        if self.chain.warm:
            return self.chain(demos)
        key = tuple(sorted({(d.source, d.grid_index) for d in demos}))
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        idx = np.array([i for _, i in key])
        with one_blas_thread():
            result = assess(
                self.task, [self._demo(s, i) for s, i in key], self.starts[idx], self.goals[idx], self.learner, self.guidance
            )
        self.memo[key] = result
        return result


class Rescored:
    """A ``MemoAssess`` seen under other entropy settings: the memo's fits, the failure
    and entropy maps recomputed (cheap: 56 points) on every call, so nothing scored under
    one setting is ever served under another."""

    def __init__(self, memo: MemoAssess, guidance: GuidanceSettings) -> None:
        self.memo, self.guidance = memo, guidance

    def __call__(self, demos: Sequence[ActiveDemo]) -> Update:
        return rescored(self.memo.task, self.memo(demos), self.guidance)

    def many(self, seqs: Sequence[Sequence[ActiveDemo]]) -> list[Update]:
        return [rescored(self.memo.task, u, self.guidance) for u in self.memo.many(seqs)]


def run_trial(memo: MemoAssess, rule: str, source: str, initial: int, max_demos: int, seed: int = 0) -> Trial:
    """One trial: teach from ``initial`` with ``rule`` (a rule name or a
    ``learner.assessment.RULE_VARIANTS`` label) and ``source`` demos."""
    rng = np.random.default_rng([seed, initial, sum(map(ord, rule)), sum(map(ord, source))])
    libraries = memo.libraries
    guidance = rule_settings(rule, memo.guidance)
    log = MemoryLog(f"trial-{rule}-{source}-{initial}")
    session = TeachingSession.start(
        log,
        memo.task,
        memo.learner,
        guidance,
        seed=seed,
        condition=f"experiment {source}",
        time_ns=1,
        assess=memo.under(guidance),
        proxy=proxy_loader(memo.task, seed, guidance, libraries),
        rng=rng,
    )
    state = teach(session, libraries[source], initial, max_demos, guide_last=False)
    points = list(state.demonstrated)
    curve = [efficacy for _, efficacy in state.efficacy_curve]
    # What BIC chose after each demo: K (a TP-GMM) or the basis count (a ProMP).
    ks = [e.n_components if e.kind == "ModelFitted" else e.n_basis for e in log.events if e.kind in FIT_KINDS]  # type: ignore[attr-defined]
    efficacy = curve[-1]
    # The proxy is an oracle when its library is the one the trial's demos come from.
    oracle = guidance.rule == "lookahead" and libraries.get(proxy_key(guidance)) is libraries[source]
    return Trial(
        rule, source, int(initial), len(points), efficacy, efficacy / len(points), state.reached, points, curve, seed, oracle, ks
    )


def libraries_for(
    task: TaskSpec,
    sources: Sequence[str],
    rules: Sequence[str],
    guidance: GuidanceSettings,
    seed: int,
    load: Callable[[TaskSpec, LibrarySettings], DemoLibrary],
    library_settings: Callable[[str, int], LibrarySettings] | None = None,
) -> dict[str, DemoLibrary]:
    """The demo libraries a run needs: one per source, and one per lookahead proxy (its
    name ``proxy_key``). Libraries with equal settings are one object, so a proxy whose
    settings equal a source's *is* that library: an oracle, and ``Trial.oracle`` says so.
    ``library_settings(source, seed)`` gives a source's settings (default: the defaults)."""
    settings_of = library_settings or (lambda source, s: LibrarySettings(source=source, seed=s))  # type: ignore[arg-type]
    built: dict[LibrarySettings, DemoLibrary] = {}

    def get(settings: LibrarySettings) -> DemoLibrary:
        if settings not in built:
            built[settings] = load(task, settings)
        return built[settings]

    out = {source: get(settings_of(source, seed)) for source in sources}
    for label in rules:
        g = rule_settings(label, guidance)
        if g.rule == "lookahead":
            # The proxy's settings are the ones a recorded session uses (learning.proxy_settings),
            # so a trial and a session with the same header have the same proxy.
            out[proxy_key(g)] = get(proxy_settings(g, seed))
    return out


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

    ``libraries`` has one per source, and each lookahead rule's proxy library under its
    ``proxy_key`` (``libraries_for`` makes them).
    ``jobs`` > 1 runs the initial points in that many worker processes (fork); the
    results do not depend on ``jobs``.
    """
    for s in sources:
        if s not in libraries:
            raise InvalidInputError(f"no demo library for source {s!r}")
    for r in rules:
        try:
            g = rule_settings(r, guidance)
        except ValueError as exc:
            raise InvalidInputError(str(exc)) from None
        if g.rule == "lookahead" and proxy_key(g) not in libraries:
            raise InvalidInputError(f"the {r} rule needs its proxy teacher's library {proxy_key(g)!r} (libraries_for makes it)")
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
        # The workers end on the pool's sentinel, not on the SIGTERM of the pool's exit
        # (terminate): a full test run hung once there, a worker left waiting on the
        # task queue's lock with its parent waiting on it (py-spy, 2026-12-21).
        pool.close()
        pool.join()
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
