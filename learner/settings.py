"""The learner's and the guidance's settings, defined once: what the loop runs with and
what a session header (``lfdlog.events.SessionStarted``) stores, field by field.

Frozen pydantic models. Building one (``LearnerSettings(k_cap=50)``, ``.replace(...)``)
checks every value and raises ``SettingsError`` (a ``ValueError``) with a sentence that
names the field. A *stored* header is read for its types only (validation context
``{"stored": True}``, as ``lfdlog.codec.decode`` reads): a file whose header holds a value
this version refuses still opens, and ``checked`` (or building the settings anew) says
why it cannot be re-run.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer, PlainValidator, ValidationError, ValidationInfo, WithJsonSchema, model_validator

from .entropy import FORMULAS, NORMALISATIONS, EntropyWeights
from .guidance import HEURISTIC_READINGS, check_rule
from .promp import MAX_BASIS
from .tpgmm import REPRO_METHODS, REPRODUCTIONS

SEARCHES: tuple[str, ...] = ("warm", "scratch")
AT_CAP: tuple[str, ...] = ("merge", "scratch", "stay")
WARM_PREDICTS: tuple[str, ...] = ("quick", "probe", "full")
# The learner families (issue 24): the paper's TP-GMM + GMR, and probabilistic movement
# primitives conditioned on the situation's start and goal (``learner.promp``).
FAMILIES: tuple[str, ...] = ("tpgmm", "promp")


K_MAX = 200  # components: beyond any K BIC picks here (11-18 at 5 demos, k_cap 40)
MAX_ITER = 1000  # EM steps of one fit



class SettingsError(ValueError):
    """Settings refused: the message names the field and what it must be."""


def describe(exc: ValidationError) -> str:
    """A pydantic error as sentences naming each field (no pydantic boilerplate)."""
    parts = []
    for e in exc.errors():
        where = ".".join(str(p) for p in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        parts.append(msg if not where or msg.startswith(where) else f"{where}: {msg}")
    return "; ".join(parts)


def _whole(v: Any) -> Any:
    # A count is a whole number: not a bool (True is 1 to Python), not 4.0, not "4".
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"must be a whole number, got {v!r}")
    return int(v)


def _real(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"must be a number, got {v!r}")
    return float(v)


def _weights(v: Any) -> EntropyWeights:
    if isinstance(v, EntropyWeights):
        return v
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"must be three numbers [alpha, beta, gamma], got {v!r}")
    return EntropyWeights(*(_real(x) for x in v))


Whole = Annotated[int, BeforeValidator(_whole)]
Real = Annotated[float, BeforeValidator(_real)]
# Stored as the list [alpha, beta, gamma] (what every header has held), used as EntropyWeights.
Weights = Annotated[
    EntropyWeights,
    PlainValidator(_weights),
    PlainSerializer(lambda w: w.as_tuple(), return_type=tuple[float, float, float]),
    WithJsonSchema({"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}),
]


class _Settings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise SettingsError(describe(exc)) from None

    # Validation (``model_validate``, a header's nested settings) must not come through
    # this ``__init__``, or it would check values again without the stored context:
    # pydantic calls a model's own ``__init__`` unless it is marked as the base one.
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    @model_validator(mode="after")
    def _values(self, info: ValidationInfo) -> Any:
        if not (info.context or {}).get("stored"):
            self._check()
        return self

    def _check(self) -> None:
        raise NotImplementedError

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes``, checked as a new one is (``SettingsError``)."""
        return type(self)(**{**self.model_dump(), **changes})


def checked(settings: Any) -> Any:
    """``settings`` checked as new ones are (a stored header's are read for types only):
    the same settings, or ``SettingsError`` naming what this version refuses."""
    return type(settings)(**settings.model_dump())


class LearnerSettings(_Settings):
    """The learner's settings: its family, then the TP-GMM's, then the ProMP's.

    family : "tpgmm" (default, the paper's) or "promp" (``learner.promp``); a header
        without the field was written by a TP-GMM session. The TP-GMM fields below
        (K, EM, warm start, reproduction) are ignored by a ProMP but ``reg``; the
        ``promp_*`` fields by a TP-GMM.

    k_range : (first, last) K tried by BIC, inclusive.
    k_grow : while BIC picks the last K tried, try the next ``k_grow`` values too (up
        to ``k_cap``), so the data and not the range chooses K; 0 keeps the range fixed
        (what 0.1 did: there BIC picked K = 8, the top of 1..8, in nearly every fit after
        the first, and efficacy fell more often when a demo was added).
    reg : covariance regularisation in m^2 (1e-6 m^2 = a 1 mm standard deviation);
        much larger values smooth the path through the maze away.
    search : "warm" (default) or "scratch"; see ``learner.assessment``'s docstring. Sessions recorded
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
        docs/learner.md, "Efficacy drops and the situation-weighted GMR"); absent in a header means 1.
    promp_basis : with ``family="promp"``, the basis functions per dimension tried by BIC,
        (first, last) inclusive (default 5..25: at most one basis per 4 samples of the
        default 100-sample time base; BIC on these demos keeps falling towards
        interpolation, so the last value is often the pick: docs/learner.md).
    promp_prior_scale : with ``family="promp"``, the weight prior's standard deviation in
        units of the task's largest grid spacing (``scoring.situation_bandwidth``; default 1).
    promp_prior_weight : with ``family="promp"``, the prior's worth in demonstrations
        (default 1): the weight covariance is (scatter + weight * sd^2 I) / (N + weight).
    """

    k_range: tuple[Whole, Whole] = (1, 8)
    k_grow: Whole = 4
    k_cap: Whole = 40
    reg: Real = 1e-6
    tol: Real = 1e-5
    max_iter: Whole = 99
    init: str = "time_bins"
    method: str = "gmr_then_product"
    engine: str = "fast"  # collision.Engine
    search: str = "warm"
    warm_new: tuple[Whole, ...] = (0, 3, 6)
    warm_probe: Whole = 5
    warm_max_iter: Whole = 30
    warm_predict: str = "quick"
    warm_at_cap: str = "merge"
    reproduction: str = "time"
    bandwidth_scale: Real = 1.0
    family: str = "tpgmm"
    promp_basis: tuple[Whole, Whole] = (5, 25)
    promp_prior_scale: Real = 1.0
    promp_prior_weight: Real = 1.0

    @property
    def warm_start(self) -> bool:
        """Whether each fit starts from the previous one (a TP-GMM with ``search="warm"``;
        a ProMP's fit is closed form and depends on the set of demos alone)."""
        return self.family == "tpgmm" and self.search == "warm"

    def _check(self) -> None:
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
        if self.family not in FAMILIES:
            raise ValueError(f"family must be one of {FAMILIES}, got {self.family!r}")
        lo_n, hi_n = self.promp_basis
        if not 1 <= lo_n <= hi_n <= MAX_BASIS:
            raise ValueError(f"promp_basis must be (first, last) with 1 <= first <= last <= {MAX_BASIS}, got {self.promp_basis}")
        for name in ("promp_prior_scale", "promp_prior_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 1e-3 <= v <= 1e3):
                raise ValueError(f"{name} must be a number in 0.001..1000, got {v!r}")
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



class GuidanceSettings(_Settings):
    """Entropy and guidance settings: weights, formula and normalisation of eq. 1-2, the
    rule (and its reading and proxy), the display.

    normalisation : "task" (fixed task scales, default) or "grid_max" (the paper's
        per-fit maximum); see ``learner.entropy``.
    heuristic : the heuristic rule's reading, "ring" (default) or "radius"; see
        ``learner.guidance``.
    proxy : the lookahead rule's proxy teacher, "independent" (default) or "planner".
    """

    # (the schema's default in the stored form, a list, as the serialiser writes it)
    weights: Weights = Field(default=EntropyWeights(), json_schema_extra={"default": [1.0, 1.0, 1.0]})
    formula: str = "monotone"  # entropy.Formula
    rule: str = "entropy"
    display: str = "heatmap"  # what the headset shows: "heatmap", "single" point, or "none"
    normalisation: str = "task"  # entropy.Normalisation
    heuristic: str = "ring"
    proxy: str = "independent"

    def _check(self) -> None:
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
