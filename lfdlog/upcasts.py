"""The upcasters: old stored payloads turned into the current schema's form.

Each is registered with ``register_upcaster`` (the registry is here, so the codec imports
this module and nothing here imports the codec) and applied on decoding only:
the stored bytes, and so every hash, stay as written (``codec.check_chain`` hashes the
stored dict, never an upcast one).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Upcaster = Callable[[dict[str, Any]], dict[str, Any]]
UPCASTERS: dict[tuple[str, int], Upcaster] = {}  # (kind, from_version) -> the step to the next


def register_upcaster(kind: str, from_version: int) -> Callable[[Upcaster], Upcaster]:
    """Decorator: ``fn`` upcasts a ``kind`` payload from ``from_version`` to the next."""

    def deco(fn: Upcaster) -> Upcaster:
        UPCASTERS[(kind, from_version)] = fn
        return fn

    return deco

# What a version 1 header's learner and guidance settings meant where a field was absent:
# the defaults of version 1's own settings types, written out once here so that a change
# of today's defaults can never change the meaning of an old file.
#   k_grow 0: sessions before 0.2 never grew the K range.
#   search "scratch": sessions before the warm start fitted every demo set from scratch.
#   warm_at_cap "scratch": the rule before "merge".
#   reproduction "time", bandwidth_scale 1: before the situation-weighted GMR.
#   formula "paper", normalisation "grid_max", heuristic "radius", proxy "planner": what
#   0.1 did (the paper's formula, the grid maximum, "within 4 cm" as a radius, the
#   planner library of the session's seed as the lookahead proxy).
V1_LEARNER: dict[str, Any] = {
    "k_range": [1, 8], "k_grow": 0, "k_cap": 40, "reg": 1e-6, "tol": 1e-5, "max_iter": 99, "init": "time_bins",
    "method": "gmr_then_product", "engine": "fast", "search": "scratch", "warm_new": [0, 3, 6], "warm_probe": 5,
    "warm_max_iter": 30, "warm_predict": "quick", "warm_at_cap": "scratch", "reproduction": "time", "bandwidth_scale": 1.0,
}
V1_GUIDANCE: dict[str, Any] = {
    "weights": [1.0, 1.0, 1.0], "formula": "paper", "rule": "entropy", "display": "heatmap",
    "normalisation": "grid_max", "heuristic": "radius", "proxy": "planner",
}


@register_upcaster("SessionStarted", 1)
def session_started_v1(data: dict[str, Any]) -> dict[str, Any]:
    """A version 1 header with its settings' old meanings written out (a field it holds
    is kept as held; one that is not a table is left for validation to name)."""
    for name, old in (("learner", V1_LEARNER), ("guidance", V1_GUIDANCE)):
        held = data.get(name, {})
        if isinstance(held, dict):
            data[name] = {**old, **held}
    return data


# What a version 2 header's new fields meant by their absence: a TP-GMM learner (its
# ProMP fields unused), no arm, not imported. Written out so that a later change of the
# defaults cannot change an old file's meaning.
V2_LEARNER: dict[str, Any] = {"family": "tpgmm", "promp_basis": [5, 25], "promp_prior_scale": 1.0, "promp_prior_weight": 1.0}


@register_upcaster("SessionStarted", 2)
def session_started_v2(data: dict[str, Any]) -> dict[str, Any]:
    """A version 2 header: the learner's family written out (version 3 added it; the
    optional ``robot`` and ``imported_from`` some version 2 headers hold pass as held)."""
    held = data.get("learner", {})
    if isinstance(held, dict):
        data["learner"] = {**V2_LEARNER, **held}
    return data


@register_upcaster("SessionEnded", 1)
def session_ended_v1(data: dict[str, Any]) -> dict[str, Any]:
    """Version 2 added no field: it marks those version 1 gained without a bump (the
    last, ``failure``); a version 1 payload holds them or means their defaults."""
    return data


@register_upcaster("GuidanceShown", 1)
@register_upcaster("HeadsetDrew", 1)
def how_it_was_drawn_v1(data: dict[str, Any]) -> dict[str, Any]:
    """Version 2 added optional fields only (heat_range, marked_index, instruction; a
    drawing's report_version): a version 1 payload means them absent, the defaults."""
    return data
