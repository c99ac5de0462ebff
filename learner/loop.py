"""One step of the teaching loop: fit the policy, score the grid, entropy map.

``assess`` is what happens after every demonstration (paper Fig. 1): fit a TP-GMM with
K chosen by BIC, reproduce from every grid point, score and compute the entropy map.
The guidance rule's next point is asked by the caller (``lfdlog.learning.respond``),
so a recorded session, a re-scored one and a simulated trial follow the same numbers.

Two ways to fit (``LearnerSettings.search``):

* ``scratch``: every fit starts afresh (time-bin init) over the K range, grown while
  BIC picks its top (``select_by_bic_growing``); the fit depends only on the demo set.
* ``warm``: the first fit as ``scratch``; every later fit starts from ``previous``, the
  fit of the same demos without the last one, with ``warm_new`` new components made
  from the last demo (``select_by_bic_warm``); where ``k_cap`` leaves no room for them,
  the closest old components are merged to make room (``warm_at_cap="merge"``; or
  "scratch": from scratch again; "stay": no new components). The fit of a demo sequence
  is thus defined by its prefixes: deterministic given the order of the demos.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .collision import Engine, make_checker
from .entropy import FORMULAS, NORMALISATIONS, EntropyWeights, Formula, Normalisation, entropy_of, failure_probability
from .guidance import HEURISTIC_READINGS, check_rule
from .scoring import Evaluation, frames_for, score_trajectories, situation_bandwidth, situation_frames
from .task import TaskSpec
from .tpgmm import MIN_BANDWIDTH, REPRO_METHODS, REPRODUCTIONS, TPGMM, select_by_bic_growing, select_by_bic_warm, select_by_bic_warm_many

SEARCHES: tuple[str, ...] = ("warm", "scratch")
AT_CAP: tuple[str, ...] = ("merge", "scratch", "stay")
WARM_PREDICTS: tuple[str, ...] = ("quick", "probe", "full")


K_MAX = 200  # components: beyond any K BIC picks here (11-18 at 5 demos, k_cap 40)
MAX_ITER = 1000  # EM steps of one fit

@dataclass(frozen=True)
class LearnerSettings:
    """TP-GMM settings of the loop.

    k_range : (first, last) K tried by BIC, inclusive.
    k_grow : while BIC picks the last K tried, try the next ``k_grow`` values too (up
        to ``k_cap``), so the data and not the range chooses K; 0 keeps the range fixed
        (what 0.1 did: there BIC picked K = 8, the top of 1..8, in nearly every fit after
        the first, and efficacy fell more often when a demo was added).
    reg : covariance regularisation in m^2 (1e-6 m^2 = a 1 mm standard deviation);
        much larger values smooth the path through the maze away.
    search : "warm" (default) or "scratch"; see the module docstring. Sessions recorded
        before the option existed fitted from scratch (their headers lack the field).
    warm_new : with ``search="warm"``, the numbers of new components tried for each new
        demo (BIC picks one; K never exceeds ``k_cap``: see ``warm_at_cap``).
    warm_probe : with ``search="warm"``, EM steps every candidate gets before BIC picks
        one; only that one runs on to convergence (0: all run to convergence).
    warm_max_iter : with ``search="warm"``, the EM steps of a warm-started fit, probe
        included (``max_iter`` is the first fit's, from scratch).
    warm_predict : with ``search="warm"``, the fit of a predicted demo (the lookahead
        rule's proxy teacher's, ``fit_policy(..., predicted=True)``): "quick" (default)
        fits one candidate, the most new components ``warm_new`` allows, for the probe's
        ``warm_probe`` steps; "probe" probes every candidate and stops there, with BIC's
        pick; "full" fits it as a taught demo.
    warm_at_cap : with ``search="warm"``, when ``k_cap`` leaves less room than the most
        new components ``warm_new`` asks for: "merge" (default) tries every ``warm_new``
        all the same, each candidate's old components merged pair by pair (the closest
        pair first, ``learner.merge``) until it fits within the cap, so the chain stays
        warm and K at the cap; "scratch" (the default before "merge", and what a header
        without the field means) fits that demo set from scratch (the next fits start
        from it); "stay" warm-starts with the room left (at the cap, the old components
        alone: they cannot take a new demo's shape, and efficacy fell over long sessions).
    reproduction : how GMR weighs the components (``TPGMM.reproduce_batch``): "time"
        (default, the paper's TP-GMM + GMR: h_k(t) from the priors and time),
        "situation" (h_k(t, s): priors pi_k w_k(s), a Gaussian kernel on the distance
        between the query's start and the start component k was fitted on, bandwidth
        ``scoring.situation_bandwidth(task)``) or "density" (priors pi_k Z_k(s), the
        product of the frames' Gaussians' own normaliser); see ``learner.situation``.
        Sessions recorded before the option existed reproduced by time (their headers
        lack the field).
    bandwidth_scale : with ``reproduction="situation"``, the bandwidth in units of
        ``situation_bandwidth(task)`` (default 1; the result depends on it, see the
        README's "Efficacy drops"); absent in a header means 1.
    """

    k_range: tuple[int, int] = (1, 8)
    k_grow: int = 4
    k_cap: int = 40
    reg: float = 1e-6
    tol: float = 1e-5
    max_iter: int = 99
    init: str = "time_bins"
    method: str = "gmr_then_product"
    engine: Engine = "fast"
    search: str = "warm"
    warm_new: tuple[int, ...] = (0, 3, 6)
    warm_probe: int = 5
    warm_max_iter: int = 30
    warm_predict: str = "quick"
    warm_at_cap: str = "merge"
    reproduction: str = "time"
    bandwidth_scale: float = 1.0

    def __post_init__(self) -> None:
        # Bounds a forged or mistyped header cannot get past (K = 10**9 would allocate
        # without end, max_iter = 10**9 would never return).
        for name in ("k_grow", "k_cap", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be a whole number, got {v!r}")
        lo, hi = self.k_range
        if not (1 <= lo <= hi):
            raise ValueError(f"k_range must be (first, last) with 1 <= first <= last, got {self.k_range}")
        if self.k_grow < 0 or self.k_cap < hi:
            raise ValueError(f"k_grow must be >= 0 and k_cap >= the last K of k_range, got {self.k_grow}, {self.k_cap}")
        if self.k_cap > K_MAX:
            raise ValueError(f"k_cap must be at most {K_MAX} components, got {self.k_cap}")
        if not 1 <= self.max_iter <= MAX_ITER:
            raise ValueError(f"max_iter must be 1..{MAX_ITER} EM steps, got {self.max_iter}")
        if not (np.isfinite(self.tol) and 0 <= self.tol < 1):
            raise ValueError(f"tol must be a finite relative change in [0, 1), got {self.tol}")
        if not (np.isfinite(self.reg) and 0 < self.reg <= 1):
            raise ValueError(f"reg must be a positive number of m^2 (at most 1), got {self.reg}")
        if self.init not in ("time_bins", "kmeans"):
            raise ValueError(f"init must be 'time_bins' or 'kmeans', got {self.init!r}")
        if self.method not in REPRO_METHODS:
            raise ValueError(f"method must be one of {REPRO_METHODS}, got {self.method!r}")
        if self.reproduction not in REPRODUCTIONS:
            raise ValueError(f"reproduction must be one of {REPRODUCTIONS}, got {self.reproduction!r}")
        scale = self.bandwidth_scale
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and 1e-3 <= scale <= 1e3):
            raise ValueError(f"bandwidth_scale must be a number in 0.001..1000 (times the task's grid spacing), got {scale!r}")
        if self.engine not in ("fast", "fcl"):
            raise ValueError(f"engine must be 'fast' or 'fcl', got {self.engine!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {self.search!r}")
        new = self.warm_new
        if (
            not isinstance(new, tuple) or not new
            or any(isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < self.k_cap for j in new)
            or list(new) != sorted(set(new))
        ):
            # (k_cap new components would leave no room for any old one: never a candidate)
            raise ValueError(
                f"warm_new must be a non-empty increasing tuple of whole numbers in 0..k_cap - 1 ({self.k_cap - 1}), got {new!r}"
            )
        if self.warm_at_cap not in AT_CAP:
            raise ValueError(f"warm_at_cap must be one of {AT_CAP}, got {self.warm_at_cap!r}")
        if self.warm_predict not in WARM_PREDICTS:
            raise ValueError(f"warm_predict must be one of {WARM_PREDICTS}, got {self.warm_predict!r}")
        if isinstance(self.warm_max_iter, bool) or not isinstance(self.warm_max_iter, int) or not 1 <= self.warm_max_iter <= 1000:
            raise ValueError(f"warm_max_iter must be a whole number of EM steps in 1..1000, got {self.warm_max_iter!r}")
        if isinstance(self.warm_probe, bool) or not isinstance(self.warm_probe, int) or not 0 <= self.warm_probe <= self.warm_max_iter:
            raise ValueError(
                f"warm_probe must be a whole number of EM steps in 0..warm_max_iter ({self.warm_max_iter}), got {self.warm_probe!r}"
            )


# The lookahead rule's proxy teacher: what it assumes the teacher gives at a point.
#   independent: an RRT-Connect library of its own seed (seed + PROXY_SEED_OFFSET), never
#                the library a simulated teacher draws from: a model of the teacher.
#   planner:     the RRT-Connect library of the session's seed (0.1's proxy). When the
#                teacher is that same library, the proxy is an oracle.
PROXIES: tuple[str, ...] = ("independent", "planner")
PROXY_SEED_OFFSET = 1_000_003
DISPLAYS: tuple[str, ...] = ("heatmap", "single", "none")


@dataclass(frozen=True)
class GuidanceSettings:
    """Entropy and guidance settings: weights, formula and normalisation of eq. 1-2, the
    rule (and its reading and proxy), the display.

    normalisation : "task" (fixed task scales, default) or "grid_max" (the paper's
        per-fit maximum); see ``learner.entropy``.
    heuristic : the heuristic rule's reading, "ring" (default) or "radius"; see
        ``learner.guidance``.
    proxy : the lookahead rule's proxy teacher, "independent" (default) or "planner".
    """

    weights: EntropyWeights = EntropyWeights()
    formula: Formula = "monotone"
    rule: str = "entropy"
    display: str = "heatmap"  # what the headset shows: "heatmap", "single" point, or "none"
    normalisation: Normalisation = "task"
    heuristic: str = "ring"
    proxy: str = "independent"

    def __post_init__(self) -> None:
        if self.formula not in FORMULAS:
            raise ValueError(f"entropy formula must be one of {FORMULAS}, got {self.formula!r}")
        check_rule(self.rule)
        if self.display not in DISPLAYS:
            raise ValueError(f"display must be one of {DISPLAYS}, got {self.display!r}")
        if self.normalisation not in NORMALISATIONS:
            raise ValueError(f"entropy normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}")
        if self.heuristic not in HEURISTIC_READINGS:
            raise ValueError(f"heuristic reading must be one of {HEURISTIC_READINGS}, got {self.heuristic!r}")
        if self.proxy not in PROXIES:
            raise ValueError(f"lookahead proxy must be one of {PROXIES}, got {self.proxy!r}")


# Experiment labels for a rule with one of its readings (the rule name alone means the
# settings' own reading): label -> (rule, GuidanceSettings fields to override).
RULE_VARIANTS: dict[str, tuple[str, dict[str, str]]] = {
    "heuristic-ring": ("heuristic", {"heuristic": "ring"}),
    "heuristic-radius": ("heuristic", {"heuristic": "radius"}),
    "lookahead-planner": ("lookahead", {"proxy": "planner"}),
}


def rule_settings(label: str, guidance: GuidanceSettings) -> GuidanceSettings:
    """The guidance settings of a rule label: a rule name or a ``RULE_VARIANTS`` label."""
    from dataclasses import replace

    rule, overrides = RULE_VARIANTS.get(label, (label, {}))
    return replace(guidance, rule=check_rule(rule), **overrides)


def proxy_seed(guidance: GuidanceSettings, seed: int) -> int:
    """The seed of the planner library the lookahead rule's proxy teacher draws from."""
    return seed + PROXY_SEED_OFFSET if guidance.proxy == "independent" else seed


@dataclass
class Update:
    """Everything one loop step computed."""

    model: TPGMM
    bic: dict[int, float]
    evaluation: Evaluation
    failure: np.ndarray  # (G,) p of eq. 2
    entropy: np.ndarray  # (G,)
    suggestion: int | None = None
    timings: dict[str, float] = field(default_factory=dict)


def _warm_plan(
    settings: LearnerSettings, previous: TPGMM, predicted: bool
) -> tuple[list[int], int, int, int | None] | None:
    """How a warm fit from ``previous`` goes: (new components tried, probe steps, EM steps
    in all, the cap a merge keeps to or None); None: this fit is from scratch."""
    room = settings.k_cap - previous.n_components
    if settings.warm_at_cap == "merge":
        new, k_cap = list(settings.warm_new), settings.k_cap
    else:
        new, k_cap = [j for j in settings.warm_new if j <= room] or [0], None
        if settings.warm_at_cap == "scratch" and new[-1] < settings.warm_new[-1] and not predicted:
            # The cap leaves no room for the new demo's components: re-choose K from
            # scratch (the chain goes on from that fit).
            return None
    probe, steps = settings.warm_probe, settings.warm_max_iter
    if predicted and settings.warm_predict != "full" and probe > 0:
        steps = probe
        if settings.warm_predict == "quick":
            new = new[-1:]
    return new, probe, steps, k_cap


def _em_kwargs(settings: LearnerSettings) -> dict:
    return {"reg": settings.reg, "tol": settings.tol, "max_iter": settings.max_iter}


def fit_policy(
    demos: Sequence[np.ndarray],
    starts: np.ndarray,
    goals: np.ndarray,
    settings: LearnerSettings,
    previous: TPGMM | None = None,
    predicted: bool = False,
) -> tuple[TPGMM, dict[int, float]]:
    """Fit on demos already on the time base, with frames at each demo's start and goal.

    previous : with ``settings.search == "warm"``, the fit of ``demos[:-1]`` to start
        from (None, or ``search="scratch"``: a fit from scratch).
    predicted : the last demo is a prediction (see ``LearnerSettings.warm_predict``).
    """
    frames = [frames_for(s, g) for s, g in zip(starts, goals)]
    em = _em_kwargs(settings)
    if previous is not None and settings.search == "warm" and len(demos) > 1:
        plan = _warm_plan(settings, previous, predicted)
        if plan is not None:
            new, probe, steps, k_cap = plan
            return select_by_bic_warm(demos, frames, previous, new, probe, k_cap, **{**em, "max_iter": steps})
    return select_by_bic_growing(demos, frames, settings.k_range, settings.k_grow, settings.k_cap, init=settings.init, **em)


def fit_policy_many(
    demo_sets: Sequence[Sequence[np.ndarray]],
    starts: Sequence[np.ndarray],
    goals: Sequence[np.ndarray],
    settings: LearnerSettings,
    previous: TPGMM | None,
    predicted: bool = True,
) -> list[tuple[TPGMM, dict[int, float]]]:
    """``fit_policy`` of several demo sets that extend the demos of ``previous`` by one
    demo each (the lookahead's predictions: ``starts[s]``, ``goals[s]`` (N_s, D) per set),
    warm fits in one batched EM (``select_by_bic_warm_many``); where ``fit_policy``
    would fit from scratch, one by one as it does."""
    if not len(demo_sets) == len(starts) == len(goals):
        raise ValueError(f"got {len(demo_sets)} demo sets, {len(starts)} start sets and {len(goals)} goal sets: give one of each per set")
    plan = None
    if previous is not None and settings.search == "warm" and all(len(d) > 1 for d in demo_sets):
        plan = _warm_plan(settings, previous, predicted)
    if plan is None or len(demo_sets) < 2:
        return [fit_policy(d, np.asarray(s), np.asarray(g), settings, previous, predicted) for d, s, g in zip(demo_sets, starts, goals)]
    new, probe, steps, k_cap = plan
    frame_sets = [[frames_for(a, b) for a, b in zip(s, g)] for s, g in zip(starts, goals)]
    em = {**_em_kwargs(settings), "max_iter": steps}
    return select_by_bic_warm_many(demo_sets, frame_sets, previous, new, probe, k_cap, **em)


def check_for_task(settings: LearnerSettings, task: TaskSpec) -> None:
    """``ValueError`` when ``settings`` cannot run on ``task`` (what the settings alone
    cannot know: the situation reproduction's bandwidth in metres)."""
    if settings.reproduction == "situation":
        h = settings.bandwidth_scale * situation_bandwidth(task)
        if not h >= MIN_BANDWIDTH:
            raise ValueError(f"bandwidth_scale {settings.bandwidth_scale:g} times this task's grid spacing is {h:.3g} m, "
                             f"below the smallest bandwidth {MIN_BANDWIDTH:g} m")


def evaluate_policy(
    model: TPGMM, task: TaskSpec, settings: LearnerSettings, frames: tuple[np.ndarray, np.ndarray] | None = None
) -> Evaluation:
    """Reproduce from every grid point and score (``frames``: ``situation_frames(task)``
    if already at hand)."""
    A, b = situation_frames(task) if frames is None else frames
    mean, _ = model.reproduce_batch(
        task.time_base(), A, b, method=settings.method, reproduction=settings.reproduction,  # type: ignore[arg-type]
        bandwidth=settings.bandwidth_scale * situation_bandwidth(task),
    )
    return score_trajectories(task, mean, make_checker(task, settings.engine))


def disagreement(full: np.ndarray, others: Sequence[np.ndarray]) -> np.ndarray:
    """Mean distance (m) per grid point between the full model's reproductions (G, T, D)
    and each committee member's, averaged over time and members."""
    return np.mean([np.linalg.norm(full - o, axis=-1).mean(axis=-1) for o in others], axis=0)


def assess(
    task: TaskSpec,
    demos: Sequence[np.ndarray],
    starts: np.ndarray,
    goals: np.ndarray,
    learner: LearnerSettings = LearnerSettings(),
    guidance: GuidanceSettings = GuidanceSettings(),
    previous: TPGMM | None = None,
    predicted: bool = False,
) -> Update:
    """Fit, evaluate over the grid and compute the entropy map (no suggestion).

    demos : demos on the task's time base (n_samples, 1 + D), one per demonstration.
    starts, goals : (N, D) start and goal of each demo's situation (its frames).
    previous : the fit of ``demos[:-1]`` (used with ``learner.search == "warm"``).
    predicted : the last demo is a prediction (``LearnerSettings.warm_predict``).
    """
    t0 = time.perf_counter()
    model, bic = fit_policy(demos, np.asarray(starts), np.asarray(goals), learner, previous, predicted)
    return _scored(task, model, bic, learner, guidance, time.perf_counter() - t0)


def assess_many(
    task: TaskSpec,
    demo_sets: Sequence[Sequence[np.ndarray]],
    starts: Sequence[np.ndarray],
    goals: Sequence[np.ndarray],
    learner: LearnerSettings,
    guidance: GuidanceSettings,
    previous: TPGMM | None,
    predicted: bool = True,
) -> list[Update]:
    """``assess`` of several demo sets that extend the demos of ``previous`` by one
    (predicted) demo each, the fits in one batch (``fit_policy_many``). Each Update's
    ``fit_s`` is its share of the batch's fit time."""
    t0 = time.perf_counter()
    fits = fit_policy_many(demo_sets, starts, goals, learner, previous, predicted)
    share = (time.perf_counter() - t0) / max(len(fits), 1)
    frames = situation_frames(task)
    for arr in frames:
        arr.setflags(write=False)  # shared by every evaluation of the batch
    return [_scored(task, model, bic, learner, guidance, share, frames) for model, bic in fits]


def _scored(
    task: TaskSpec,
    model: TPGMM,
    bic: dict[int, float],
    learner: LearnerSettings,
    guidance: GuidanceSettings,
    fit_s: float,
    frames: tuple[np.ndarray, np.ndarray] | None = None,
) -> Update:
    """The Update of a fitted model: evaluated over the grid, with its entropy map."""
    t1 = time.perf_counter()
    evaluation = evaluate_policy(model, task, learner, frames)
    failure = failure_probability(evaluation, guidance.weights, guidance.normalisation, task.entropy_scale())
    ent = entropy_of(failure, guidance.formula, task.grid_shape)
    t2 = time.perf_counter()
    return Update(model, bic, evaluation, failure, ent, timings={"fit_s": fit_s, "evaluate_s": t2 - t1})
