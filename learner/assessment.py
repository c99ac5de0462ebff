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

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .collision import make_checker
from .entropy import entropy_of, failure_probability
from .guidance import check_rule
from .scoring import Evaluation, frames_for, score_trajectories, situation_bandwidth, situation_frames
from .settings import PROXY_SEED_OFFSET, GuidanceSettings, LearnerSettings
from .task import TaskSpec
from .bic_search import select_by_bic_growing, select_by_bic_warm, select_by_bic_warm_many
from .promp import ProMP, fit_promp
from .tpgmm import MIN_BANDWIDTH, TPGMM

Policy = TPGMM | ProMP  # a fitted model of either learner family

# Experiment labels for a rule with one of its readings (the rule name alone means the
# settings' own reading): label -> (rule, GuidanceSettings fields to override).
RULE_VARIANTS: dict[str, tuple[str, dict[str, str]]] = {
    "heuristic-ring": ("heuristic", {"heuristic": "ring"}),
    "heuristic-radius": ("heuristic", {"heuristic": "radius"}),
    "lookahead-planner": ("lookahead", {"proxy": "planner"}),
    # The paper's own reading of eq. 1-2 beside the default (monotone, task): the
    # literal term -p ln p per point, and the Bernoulli reading, both with each feature
    # divided by its maximum over the grid ("normalized by its maximum value").
    "entropy-paper": ("entropy", {"formula": "paper", "normalisation": "grid_max"}),
    "entropy-binary": ("entropy", {"formula": "binary", "normalisation": "grid_max"}),
}


def rule_settings(label: str, guidance: GuidanceSettings) -> GuidanceSettings:
    """The guidance settings of a rule label: a rule name or a ``RULE_VARIANTS`` label."""
    rule, overrides = RULE_VARIANTS.get(label, (label, {}))
    return guidance.replace(rule=check_rule(rule), **overrides)


def proxy_seed(guidance: GuidanceSettings, seed: int) -> int:
    """The seed of the planner library the lookahead rule's proxy teacher draws from."""
    return seed + PROXY_SEED_OFFSET if guidance.proxy == "independent" else seed


@dataclass
class Update:
    """Everything one loop step computed."""

    model: Policy
    bic: dict[int, float]  # BIC per K tried (TP-GMM) or per basis count tried (ProMP)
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


def promp_prior_sd(task: TaskSpec, settings: LearnerSettings) -> float:
    """The ProMP weight prior's standard deviation (m): ``promp_prior_scale`` times the
    task's largest grid spacing (a scale of where situations are asked for)."""
    return settings.promp_prior_scale * situation_bandwidth(task)


def fit_policy(
    demos: Sequence[np.ndarray],
    starts: np.ndarray,
    goals: np.ndarray,
    settings: LearnerSettings,
    previous: Policy | None = None,
    predicted: bool = False,
    prior_sd: float | None = None,
) -> tuple[Policy, dict[int, float]]:
    """Fit on demos already on the time base, with frames at each demo's start and goal.

    previous : with ``settings.warm_start``, the fit of ``demos[:-1]`` to start
        from (None, or ``search="scratch"``: a fit from scratch).
    predicted : the last demo is a prediction (see ``LearnerSettings.warm_predict``).
    prior_sd : a ProMP's weight prior (``promp_prior_sd``); needed by that family only.
    """
    if settings.family == "promp":
        if prior_sd is None:
            raise ValueError("a ProMP fit needs the weight prior's standard deviation (promp_prior_sd(task, settings))")
        return fit_promp(demos, settings.promp_basis, prior_sd, settings.promp_prior_weight, settings.reg)
    frames = [frames_for(s, g) for s, g in zip(starts, goals)]
    em = _em_kwargs(settings)
    if isinstance(previous, TPGMM) and settings.warm_start and len(demos) > 1:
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
    previous: Policy | None,
    predicted: bool = True,
    prior_sd: float | None = None,
) -> list[tuple[Policy, dict[int, float]]]:
    """``fit_policy`` of several demo sets that extend the demos of ``previous`` by one
    demo each (the lookahead's predictions: ``starts[s]``, ``goals[s]`` (N_s, D) per set),
    warm fits in one batched EM (``select_by_bic_warm_many``); where ``fit_policy``
    would fit from scratch, one by one as it does."""
    if not len(demo_sets) == len(starts) == len(goals):
        raise ValueError(f"got {len(demo_sets)} demo sets, {len(starts)} start sets and {len(goals)} goal sets: give one of each per set")
    plan = None
    if isinstance(previous, TPGMM) and settings.warm_start and all(len(d) > 1 for d in demo_sets):
        plan = _warm_plan(settings, previous, predicted)
    if plan is None or len(demo_sets) < 2:
        return [fit_policy(d, np.asarray(s), np.asarray(g), settings, previous, predicted, prior_sd)
                for d, s, g in zip(demo_sets, starts, goals)]
    new, probe, steps, k_cap = plan
    frame_sets = [[frames_for(a, b) for a, b in zip(s, g)] for s, g in zip(starts, goals)]
    em = {**_em_kwargs(settings), "max_iter": steps}
    return select_by_bic_warm_many(demo_sets, frame_sets, previous, new, probe, k_cap, **em)


def check_for_task(settings: LearnerSettings, task: TaskSpec) -> None:
    """``ValueError`` when ``settings`` cannot run on ``task`` (what the settings alone
    cannot know: the situation reproduction's bandwidth in metres, a ProMP's basis
    count against the task's time base)."""
    if settings.family == "promp" and settings.promp_basis[0] > task.n_samples:
        raise ValueError(f"promp_basis starts at {settings.promp_basis[0]} basis functions, more than the task's "
                         f"{task.n_samples} samples per demonstration")
    if settings.reproduction == "situation":
        h = settings.bandwidth_scale * situation_bandwidth(task)
        if not h >= MIN_BANDWIDTH:
            raise ValueError(f"bandwidth_scale {settings.bandwidth_scale:g} times this task's grid spacing is {h:.3g} m, "
                             f"below the smallest bandwidth {MIN_BANDWIDTH:g} m")


def reproduce_grid(
    model: Policy, task: TaskSpec, settings: LearnerSettings, frames: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """The mean reproductions (G, T, D) from every grid situation (``frames``:
    ``situation_frames(task)`` if already at hand): a TP-GMM's GMR in the start and goal
    frames, a ProMP conditioned on the start and the goal (the frames' origins)."""
    A, b = situation_frames(task) if frames is None else frames
    if isinstance(model, ProMP):
        mean, _ = model.reproduce_batch(task.time_base(), b[:, 0], b[:, 1])
        return mean
    mean, _ = model.reproduce_batch(
        task.time_base(), A, b, method=settings.method, reproduction=settings.reproduction,  # type: ignore[arg-type]
        bandwidth=settings.bandwidth_scale * situation_bandwidth(task),
    )
    return mean


def evaluate_policy(
    model: Policy, task: TaskSpec, settings: LearnerSettings, frames: tuple[np.ndarray, np.ndarray] | None = None
) -> Evaluation:
    """Reproduce from every grid point and score (``frames``: ``situation_frames(task)``
    if already at hand)."""
    return score_trajectories(task, reproduce_grid(model, task, settings, frames), make_checker(task, settings.engine))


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
    previous: Policy | None = None,
    predicted: bool = False,
) -> Update:
    """Fit, evaluate over the grid and compute the entropy map (no suggestion).

    demos : demos on the task's time base (n_samples, 1 + D), one per demonstration.
    starts, goals : (N, D) start and goal of each demo's situation (its frames).
    previous : the fit of ``demos[:-1]`` (used with ``learner.warm_start``).
    predicted : the last demo is a prediction (``LearnerSettings.warm_predict``).
    """
    t0 = time.perf_counter()
    model, bic = fit_policy(demos, np.asarray(starts), np.asarray(goals), learner, previous, predicted, promp_prior_sd(task, learner))
    return _scored(task, model, bic, learner, guidance, time.perf_counter() - t0)


def assess_many(
    task: TaskSpec,
    demo_sets: Sequence[Sequence[np.ndarray]],
    starts: Sequence[np.ndarray],
    goals: Sequence[np.ndarray],
    learner: LearnerSettings,
    guidance: GuidanceSettings,
    previous: Policy | None,
    predicted: bool = True,
) -> list[Update]:
    """``assess`` of several demo sets that extend the demos of ``previous`` by one
    (predicted) demo each, the fits in one batch (``fit_policy_many``). Each Update's
    ``fit_s`` is its share of the batch's fit time."""
    t0 = time.perf_counter()
    fits = fit_policy_many(demo_sets, starts, goals, learner, previous, predicted, promp_prior_sd(task, learner))
    share = (time.perf_counter() - t0) / max(len(fits), 1)
    frames = situation_frames(task)
    for arr in frames:
        arr.setflags(write=False)  # shared by every evaluation of the batch
    return [_scored(task, model, bic, learner, guidance, share, frames) for model, bic in fits]


def entropy_key(guidance: GuidanceSettings) -> tuple[tuple[float, float, float], str, str]:
    """What an Update's failure and entropy maps depend on beyond the fit: the weights,
    formula and normalisation (a memo of Updates must be keyed by it, or re-score)."""
    return (guidance.weights.as_tuple(), guidance.formula, guidance.normalisation)


def rescored(task: TaskSpec, update: Update, guidance: GuidanceSettings) -> Update:
    """``update`` with its failure and entropy maps recomputed under ``guidance``'s
    entropy settings (the fit and its evaluation do not depend on them)."""
    failure = failure_probability(update.evaluation, guidance.weights, guidance.normalisation, task.entropy_scale())
    ent = entropy_of(failure, guidance.formula, task.grid_shape)
    return Update(update.model, update.bic, update.evaluation, failure, ent, update.suggestion, dict(update.timings))


def _scored(
    task: TaskSpec,
    model: Policy,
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
