"""The paper's preliminary simulation experiment (section IV-C), and more rules.

For each guidance rule x demo source x initial grid point: start with that point's
demo, fit, score the grid, ask the rule for the next point, add that point's demo (from
the source's library), until >= 90 % of the grid succeeds or ``max_demos`` is reached.
Each trial records the number of demos, the final efficacy and efficiency, whether the
stop criterion was reached, and the sequence of points.

A fit depends only on the set of demos (they are fitted in grid order), so every
(demo set -> evaluation) result is computed once per run and shared by all trials and
by the lookahead rule's predictions.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import stats

from .demos import DemoLibrary
from .guidance import GuidanceState, suggest
from .loop import GuidanceSettings, LearnerSettings, Update, assess, disagreement, rule_settings
from .task import TaskSpec

PROXY = "planner"  # the source of the lookahead rule's proxy teacher (seed: ``loop.proxy_seed``)


def proxy_key(guidance: GuidanceSettings) -> str:
    """The ``libraries`` key of the lookahead proxy library for these settings."""
    return f"proxy:{guidance.proxy}"


@dataclass
class Trial:
    rule: str
    source: str
    initial_point: int
    n_demos: int
    efficacy: float
    efficiency: float
    reached: bool
    points: list[int] = field(default_factory=list)
    efficacy_curve: list[float] = field(default_factory=list)
    seed: int = 0
    oracle: bool = False  # the rule's predictions came from the library it was scored on
    k_curve: list[int] = field(default_factory=list)  # K chosen by BIC after each demo


class Evaluator:
    """Memoised loop updates for sets of (library, grid index) demos."""

    def __init__(self, task: TaskSpec, libraries: dict[str, DemoLibrary], learner: LearnerSettings, guidance: GuidanceSettings) -> None:
        self.task = task
        self.libraries = libraries
        self.learner = learner
        self.guidance = guidance
        self.memo: dict[tuple[tuple[str, int], ...], Update] = {}
        self._data: dict[tuple[str, int], np.ndarray] = {}
        self.starts, self.goals = task.situations()
        self.hits = 0

    def _demo(self, source: str, i: int) -> np.ndarray:
        key = (source, i)
        if key not in self._data:
            self._data[key] = self.libraries[source].learning_data(i)
        return self._data[key]

    def __call__(self, demos: Iterable[tuple[str, int]]) -> Update:
        key = tuple(sorted(set(demos)))
        hit = self.memo.get(key)
        if hit is not None:
            self.hits += 1
            return hit
        idx = np.array([i for _, i in key])
        result = assess(
            self.task, [self._demo(s, i) for s, i in key], self.starts[idx], self.goals[idx], self.learner, self.guidance
        )
        self.memo[key] = result
        return result


def run_trial(
    evaluator: Evaluator,
    rule: str,
    source: str,
    initial: int,
    max_demos: int,
    seed: int = 0,
) -> Trial:
    """One trial: teach from ``initial`` with ``rule`` and ``source`` demos."""
    rng = np.random.default_rng([seed, initial, sum(map(ord, rule)), sum(map(ord, source))])
    guidance = rule_settings(rule, evaluator.guidance)
    points = [int(initial)]
    curve: list[float] = []
    ks: list[int] = []
    proxy_source = proxy_key(guidance)
    oracle = guidance.rule == "lookahead" and evaluator.libraries.get(proxy_source) is evaluator.libraries[source]
    while True:
        result = evaluator((source, i) for i in points)
        ev = result.evaluation
        curve.append(ev.efficacy)
        ks.append(result.model.n_components)
        if ev.reached or len(points) >= max_demos:
            break

        def lookahead(i: int, _points: Sequence[int] = tuple(points)) -> object:
            if proxy_source not in evaluator.libraries:
                raise ValueError(f"the lookahead rule needs the proxy library {proxy_source!r}")
            return evaluator([(source, j) for j in _points] + [(proxy_source, i)]).evaluation

        def committee(_points: Sequence[int] = tuple(points), _full: Update = result) -> np.ndarray:
            members = [evaluator([(source, j) for j in _points if j != k]).evaluation.trajectories for k in _points]
            return disagreement(_full.evaluation.trajectories, members)

        state = GuidanceState(
            evaluator.task, ev, result.entropy, list(points), rng, lookahead, committee, guidance.heuristic  # type: ignore[arg-type]
        )
        points.append(suggest(guidance.rule, state))
    efficacy = curve[-1]
    return Trial(
        rule, source, int(initial), len(points), efficacy, efficacy / len(points), ev.reached, points, curve, seed, oracle, ks
    )


def initial_points(task: TaskSpec, n: int | None) -> list[int]:
    """``n`` initial grid points spread evenly over the grid (all points when ``n`` is None)."""
    G = task.n_points
    if n is None or n >= G:
        return list(range(G))
    if n < 1:
        raise ValueError(f"--points must be at least 1, got {n}")
    return sorted({int(round(x)) for x in np.linspace(0, G - 1, n)})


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

    ``jobs`` > 1 runs the initial points in that many worker processes (fork); the
    results do not depend on ``jobs``.
    """
    for s in sources:
        if s not in libraries:
            raise ValueError(f"no demo library for source {s!r}")
    for r in rules:
        rule_settings(r, guidance)
    if max_demos < 1:
        raise ValueError(f"max_demos must be at least 1, got {max_demos}")
    work = [(rule, source, p) for rule in rules for source in sources for p in points]
    if jobs <= 1 or len(work) < 2:
        evaluator = Evaluator(task, libraries, learner, guidance)
        trials = []
        for rule, source, p in work:
            trials.append(run_trial(evaluator, rule, source, p, max_demos, seed))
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
_WORKER_EVALUATOR: Evaluator | None = None


def _run_chunk(chunk: list[tuple[str, str, int]]) -> list[Trial]:
    global _WORKER_EVALUATOR
    assert _JOB is not None
    task, libraries, learner, guidance, max_demos, seed = _JOB
    if _WORKER_EVALUATOR is None:
        _WORKER_EVALUATOR = Evaluator(task, libraries, learner, guidance)
    return [run_trial(_WORKER_EVALUATOR, rule, source, p, max_demos, seed) for rule, source, p in chunk]


# ---------------------------------------------------------------------- summary


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean and the two ends of its Student-t confidence interval."""
    x = np.asarray(values, dtype=float)
    m = float(x.mean())
    if x.size < 2 or np.all(x == x[0]):
        return m, m, m
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - half, m + half


def summarise(trials: Sequence[Trial]) -> dict:
    """Per rule x source: mean efficiency (95 % CI), mean demos, efficacy, share reached;
    and the entropy/heuristic efficiency ratio per source."""
    groups: dict[tuple[str, str], list[Trial]] = {}
    for t in trials:
        groups.setdefault((t.rule, t.source), []).append(t)
    rows = []
    for (rule, source), ts in groups.items():
        m, lo, hi = mean_ci([t.efficiency for t in ts])
        rows.append(
            {
                "rule": rule,
                "source": source,
                "trials": len(ts),
                "efficiency_mean": m,
                "efficiency_ci95": [lo, hi],
                "n_demos_mean": float(np.mean([t.n_demos for t in ts])),
                "efficacy_mean": float(np.mean([t.efficacy for t in ts])),
                "reached_share": float(np.mean([t.reached for t in ts])),
            }
        )
    eff = {(r["rule"], r["source"]): r["efficiency_mean"] for r in rows}
    ratios = {}
    for source in sorted({s for _, s in eff}):
        if ("entropy", source) in eff and ("heuristic", source) in eff and eff[("heuristic", source)] > 0:
            ratios[source] = eff[("entropy", source)] / eff[("heuristic", source)]
    drops = {}
    for rule in sorted({r for r, _ in eff}):
        if (rule, "planner") in eff and (rule, "expert") in eff and eff[(rule, "expert")] > 0:
            # The paper's "decrease by X %" from planner to expert: (planner - expert) / expert.
            drops[rule] = (eff[(rule, "planner")] - eff[(rule, "expert")]) / eff[(rule, "expert")] * 100.0
    return {"groups": rows, "entropy_over_heuristic": ratios, "planner_to_expert_drop_percent": drops}


def trials_as_dicts(trials: Sequence[Trial]) -> list[dict]:
    return [asdict(t) for t in trials]
