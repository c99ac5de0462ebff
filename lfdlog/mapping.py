"""The one mapping between the learner's objects and lfdlog's events, both ways.

* settings -> header: ``session_header``, the one builder of a ``SessionStarted``; the
  header holds the learner's own settings (``learner.settings``), so there is nothing to
  convert; ``header_problems`` says what in a stored header this version cannot re-run.
* a learner ``Update`` -> ``ModelFitted`` (a ProMP's: ``PrimitiveFitted``; ``fit_event``),
  ``PolicyEvaluated``, ``EntropyMapComputed``, ``GuidanceSuggested`` (payloads; the log
  seals them and fills in seqs).
* ``ModelFitted`` -> ``TPGMM`` (``tpgmm``), ``PrimitiveFitted`` -> ``ProMP`` (``promp``;
  either: ``policy``) and ``PolicyEvaluated`` -> ``Evaluation``
  (``evaluation``; the reproduced trajectories are stored only as a digest).

Used by the session, rescore and the viewer. Numbers: metres, seconds, m^2.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from learner.demos import MAX_SEED, LibrarySettings
from learner.assessment import Policy, Update, check_for_task
from learner.settings import GuidanceSettings, LearnerSettings, checked
from learner.scoring import Evaluation
from learner.task import TaskSpec, task_from_dict
from learner.promp import ProMP
from learner.tpgmm import TPGMM

from . import __version__
from .codec import STORED, trajectories_digest
from .errors import CorruptEventError, InvalidInputError
from .events import (
    PHASES,
    DerivedFrom,
    EntropyMapComputed,
    GuidanceSuggested,
    ImportedFrom,
    ModelFitted,
    PrimitiveFitted,
    PolicyEvaluated,
    RobotDescription,
    SessionStarted,
)

# ---------------------------------------------------------------------- settings -> header


def session_header(
    task: TaskSpec | dict[str, Any],
    learner: LearnerSettings = LearnerSettings(),
    guidance: GuidanceSettings = GuidanceSettings(),
    *,
    tool_version: str | None = None,
    phase: str = "training",
    participant: str = "",
    condition: str = "",
    seed: int = 0,
    derived_from: DerivedFrom | None = None,
    notes: str = "",
    time_ns: int | None = None,
    demo_source: dict[str, Any] | None = None,
    shown_events: bool = False,
    headset_key: str | None = None,
    study_identity: str | None = None,
    imported_from: ImportedFrom | None = None,
    stored: bool = False,
    robot: RobotDescription | dict[str, Any] | None = None,
) -> SessionStarted:
    """The one way a session header is made (the session, rescore, the study and the
    live service all come here): the task (a ``TaskSpec`` or its stored dict, as a
    re-scored header carries it on), the learner's and the guidance's settings as given,
    and who, when and how. ``tool_version`` defaults to this lfdlog's. ``stored``: the
    settings are a stored header's, checked for their types only (``header_problems``
    then says what cannot be re-run). ``robot``: the arm a live session drove
    (``bridges.robots.robot_description``); None for the point robot."""
    return SessionStarted.model_validate(dict(
        time_ns=time_ns or 0,
        tool_version=__version__ if tool_version is None else tool_version,
        task=task if isinstance(task, dict) else task.model_dump(mode="json"),
        learner=learner,
        guidance=guidance,
        phase=phase,
        participant=participant,
        condition=condition,
        seed=seed,
        derived_from=derived_from,
        notes=notes,
        demo_source=demo_source,
        shown_events=shown_events,
        headset_key=headset_key,
        study_identity=study_identity,
        imported_from=imported_from,
    ) | ({"robot": robot} if robot is not None else {}), context=STORED if stored else None)


def learner_settings(stored: LearnerSettings) -> LearnerSettings:
    """A stored header's learner settings checked as new ones are (a header is read for
    its types only); ``ValueError`` naming what the learner refuses."""
    return checked(stored)


def header_problems(header: Any) -> list[str]:
    """What in a session header (``SessionStarted``) this version could not re-run: its
    task, learner and guidance settings checked as the learner checks them (the header
    schema only checks their types, so a forged ``k_cap = 10**9`` or an unknown
    ``search`` is schema-valid). Empty when the session can be re-run."""
    problems = []
    loaded: dict[str, Any] = {}
    for what, check in (("task", lambda: task_from_dict(header.task)), ("learner settings", lambda: learner_settings(header.learner)),
                        ("guidance settings", lambda: guidance_settings(header.guidance))):
        try:
            loaded[what] = check()
        except (ValueError, TypeError) as exc:
            problems.append(f"the header's {what} cannot be re-run: {exc}")
    if "task" in loaded and "learner settings" in loaded:
        try:
            check_for_task(loaded["learner settings"], loaded["task"])
        except ValueError as exc:
            problems.append(f"the header's learner settings cannot be re-run on its task: {exc}")
    seed = header.seed
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        problems.append(f"the header's seed cannot be re-run: a whole number 0..{MAX_SEED} seeds the rules and demo libraries, got {seed!r}")
    if header.phase not in PHASES:
        problems.append(f"the header's phase cannot be re-run: one of {', '.join(PHASES)}, got {header.phase!r}")
    if header.demo_source is not None and _depth(header.demo_source) > MAX_RECORD_DEPTH:
        problems.append(f"the header's demo_source cannot be re-run: nested deeper than {MAX_RECORD_DEPTH} levels (demo-library settings are flat)")
    return problems


def header_task(header: Any) -> TaskSpec:
    """The task of a session header, or ``InvalidInputError`` saying why it does not load."""
    try:
        return task_from_dict(header.task)
    except (ValueError, TypeError) as exc:
        raise InvalidInputError(f"the header's task does not load: {exc}") from None


MAX_RECORD_DEPTH = 8  # a header's free-form records (demo_source): library settings are 2 levels deep


def _depth(x: Any, limit: int = MAX_RECORD_DEPTH + 1) -> int:
    """How deep ``x`` nests (dicts and lists), counted up to ``limit``."""
    if limit <= 0 or not isinstance(x, (dict, list, tuple)):
        return 0
    items = x.values() if isinstance(x, dict) else x
    return 1 + max((_depth(v, limit - 1) for v in items), default=0)


def library_record(settings: LibrarySettings) -> dict[str, Any]:
    """How a simulated teacher's demos were made (``SessionStarted.demo_source``): the
    demo-library settings as plain data (source, seed, timing, expert style, planner)."""
    return asdict(settings)


def guidance_settings(stored: GuidanceSettings) -> GuidanceSettings:
    """A stored header's guidance settings checked as new ones are (``learner_settings``)."""
    return checked(stored)


# ---------------------------------------------------------------------- learner -> events


def _nested(a: np.ndarray) -> Any:
    """An array as nested tuples (the events' frozen form)."""
    return tuple(_nested(x) for x in a) if a.ndim > 1 else tuple(a.tolist())


def fit_event(update: Update, demo_ids: tuple[int, ...]) -> ModelFitted | PrimitiveFitted:
    """The fit of ``update`` as its family's event (a TP-GMM's or a ProMP's)."""
    return primitive_fitted(update, demo_ids) if isinstance(update.model, ProMP) else model_fitted(update, demo_ids)


def _finite_bic(update: Update) -> dict[str, float]:
    """BIC per candidate tried (K, or a ProMP's basis count), non-finite scores left out."""
    return {str(k): float(v) for k, v in update.bic.items() if np.isfinite(v)}


def primitive_fitted(update: Update, demo_ids: tuple[int, ...]) -> PrimitiveFitted:
    """The fitted ProMP of ``update`` (BIC per basis count tried)."""
    m = update.model
    assert isinstance(m, ProMP)
    return PrimitiveFitted(
        demo_ids=demo_ids,
        n_basis=m.n_basis,
        bic=_finite_bic(update),
        weight_mean=tuple(m.weight_mean.tolist()),
        weight_cov=_nested(m.weight_cov),
        noise_var=m.noise_var,
        fit_s=update.timings.get("fit_s", 0.0),
    )


def model_fitted(update: Update, demo_ids: tuple[int, ...]) -> ModelFitted:
    """The fitted TP-GMM of ``update`` (BIC per K tried; non-finite scores left out)."""
    m = update.model
    assert isinstance(m, TPGMM)
    return ModelFitted(
        demo_ids=demo_ids,
        n_components=m.n_components,
        bic=_finite_bic(update),
        priors=tuple(m.priors_.tolist()),
        means=_nested(np.asarray(m.means_)),
        covariances=_nested(np.asarray(m.covariances_)),
        n_iter=m.n_iter_,
        converged=m.converged_,
        log_likelihood=float(m.log_likelihood_),
        reg=m.reg,
        fit_s=update.timings.get("fit_s", 0.0),
    )


def policy_evaluated(update: Update, model_seq: int, n_demos: int) -> PolicyEvaluated:
    """The grid scores of ``update`` (the fit at ``model_seq``, with ``n_demos`` demos)."""
    ev = update.evaluation
    return PolicyEvaluated(
        model_seq=model_seq,
        d_goal=tuple(ev.d_goal.tolist()),
        n_collision=tuple(int(x) for x in ev.n_collision),
        n_outside=tuple(int(x) for x in ev.n_outside),
        success=tuple(bool(x) for x in ev.success),
        efficacy=ev.efficacy,
        efficiency=ev.efficiency(n_demos),
        n_demos=n_demos,
        trajectories_sha256=trajectories_digest(ev.trajectories),
    )


def entropy_map_computed(update: Update, evaluation_seq: int, guidance: GuidanceSettings) -> EntropyMapComputed:
    return EntropyMapComputed(
        evaluation_seq=evaluation_seq,
        weights=guidance.weights.as_tuple(),
        formula=guidance.formula,
        failure=tuple(update.failure.tolist()),
        entropy=tuple(update.entropy.tolist()),
    )


def guidance_suggested(index: int, entropy_seq: int, guidance: GuidanceSettings, task: TaskSpec) -> GuidanceSuggested:
    """The rule's next grid point ``index``, as shown to the teacher."""
    return GuidanceSuggested(
        entropy_seq=entropy_seq,
        rule=guidance.rule,
        display=guidance.display,
        suggested_index=int(index),
        point=tuple(task.grid_points()[index].tolist()),
    )


# ---------------------------------------------------------------------- events -> learner


def tpgmm(event: ModelFitted) -> TPGMM:
    """The stored fit as a ``TPGMM`` (it reproduces what the live model reproduced);
    ``CorruptEventError`` naming the event for one no fit can have (a forged file)."""
    try:
        return TPGMM.from_parameters(np.array(event.priors), np.array(event.means), np.array(event.covariances), reg=event.reg)
    except ValueError as exc:
        raise CorruptEventError(f"the TP-GMM fit at seq {event.seq} is not a model: {exc}") from None


def promp(event: PrimitiveFitted) -> ProMP:
    """The stored fit as a ``ProMP``; ``CorruptEventError`` naming the event for one no
    fit can have (not positive definite, a weight count that is not D times the basis
    count, a basis count beyond any: a forged file)."""
    try:
        return ProMP(event.n_basis, np.array(event.weight_mean, dtype=float), np.array(event.weight_cov, dtype=float), event.noise_var)
    except ValueError as exc:
        raise CorruptEventError(f"the ProMP fit at seq {event.seq} is not a model: {exc}") from None


def policy(event: ModelFitted | PrimitiveFitted) -> Policy:
    """The stored fit of either family as the learner's model."""
    return promp(event) if isinstance(event, PrimitiveFitted) else tpgmm(event)


def evaluation(event: PolicyEvaluated, task: TaskSpec) -> Evaluation:
    """The stored grid scores as an ``Evaluation``; its ``trajectories`` are empty
    (G, 0, D): only their digest is stored (``lfdlog.reproductions.reproduce`` recomputes them)."""
    return Evaluation(
        d_goal=np.array(event.d_goal, dtype=float),
        n_collision=np.array(event.n_collision, dtype=int),
        n_outside=np.array(event.n_outside, dtype=int),
        success=np.array(event.success, dtype=bool),
        trajectories=np.empty((len(event.success), 0, task.dim)),
    )
