"""What the headset page is sent: one small JSON object per accepted event.

Pure functions, no zenoh and no websockets: ``page_message`` turns an event that
``bridges.follow.EventFollower`` accepted into the message the gateway forwards (see
``PROTOCOL.md`` beside this file). Only the fields a display needs travel: grid
outcomes, the entropy map with its absolute scale (``learner.entropy.FORMULA_MAX``),
the suggestion, phase changes and the end; trajectories and models stay on the service.
Integers that may exceed 2**53 (``time_ns``) travel as decimal strings.
"""

from __future__ import annotations

import json
import re
from typing import Any

from learner.entropy import FORMULA_MAX
from lfdlog.wire import DropReason, HeadsetCalibration, HeadsetDrawReport, WireError, decode_message, parse_bounded
from lfdlog.events import (
    DemonstrationDiscarded,
    DemonstrationRecorded,
    EntropyMapComputed,
    Envelope,
    GuidanceSuggested,
    HeadsetCalibrated,
    ModelFitted,
    PrimitiveFitted,
    PhaseChanged,
    PolicyEvaluated,
    SessionEnded,
    SessionStarted,
)

PROTOCOL_VERSION = 1
RESUME_DEPTH = 1  # a resume request is one flat object
# Phases in which guidance (heatmap or point) may be shown; elsewhere only outcomes.
GUIDED_PHASES = frozenset({"training"})


def entropy_max(formula: str) -> float | None:
    """The absolute top of the heatmap's scale for ``formula`` (nats); None for a
    formula this lfdlog does not know (the page then scales by the map's maximum)."""
    return FORMULA_MAX.get(formula)


def _fields(event: Envelope) -> dict[str, Any] | None:
    if isinstance(event, SessionStarted):
        g = event.guidance
        return {"session_id": event.session_id, "task": event.task, "phase": event.phase, "display": g.display, "rule": g.rule, "formula": g.formula, "entropy_max": entropy_max(g.formula)}
    if isinstance(event, PhaseChanged):
        return {"phase": event.phase}
    if isinstance(event, DemonstrationRecorded):
        return {"demo_id": event.demo_id, "grid_index": event.grid_index, "source": event.source, "suggested_index": event.suggested_index}
    if isinstance(event, DemonstrationDiscarded):
        return {"demo_id": event.demo_id, "reason": event.reason}
    if isinstance(event, ModelFitted):
        return {"n_components": event.n_components, "demo_ids": list(event.demo_ids)}
    if isinstance(event, PrimitiveFitted):
        return {"n_basis": event.n_basis, "demo_ids": list(event.demo_ids)}
    if isinstance(event, PolicyEvaluated):
        return {"success": list(event.success), "efficacy": event.efficacy, "efficiency": event.efficiency, "n_demos": event.n_demos}
    if isinstance(event, EntropyMapComputed):
        return {"entropy": list(event.entropy), "formula": event.formula, "entropy_max": entropy_max(event.formula)}
    if isinstance(event, GuidanceSuggested):
        return {"suggested_index": event.suggested_index, "point": list(event.point), "display": event.display, "rule": event.rule}
    if isinstance(event, SessionEnded):
        return {"reason": event.reason, "n_demos": event.n_demos, "efficacy": event.efficacy, "reached": event.reached}
    if isinstance(event, HeadsetCalibrated):
        return {"method": event.method, "reference_space": event.reference_space, "position": list(event.position),
                "orientation": list(event.orientation), "points": [list(p) for p in event.points]}
    return None  # device sample batches are never published; the page needs no HeadsetDrew


def page_message(event: Envelope, n: int) -> str | None:
    """The JSON text forwarded for ``event``, the ``n``-th (from 0) the gateway accepted;
    None for kinds the page does not use."""
    fields = _fields(event)
    if fields is None:
        return None
    head = {"type": "event", "n": n, "seq": event.seq, "kind": event.kind, "hash": event.hash, "time_ns": str(event.time_ns)}  # type: ignore[attr-defined]
    return json.dumps(head | fields, separators=(",", ":"), allow_nan=False)


def hello_message(session_id: str, n_known: int) -> str:
    """The first message on every connection: the protocol version, the session, and how
    many events the gateway holds now."""
    return json.dumps({"type": "hello", "v": PROTOCOL_VERSION, "session_id": session_id, "n_known": n_known}, separators=(",", ":"))


def parse_resume(text: str | bytes) -> int:
    """The client's first message ``{"type": "resume", "after": n}`` (n = -1: from the
    start); ``ValueError`` for anything else."""
    return parse_resume_request(text)[0]


def parse_resume_request(text: str | bytes) -> tuple[int, str | None]:
    """``parse_resume``'s ``after`` and the optional ``"page"``: an id the page drew when
    it loaded (1-64 of A-Z a-z 0-9 _ -), the same across its reconnects, so the gateway
    can tell a reconnecting page from a newly opened one."""
    data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    try:
        msg = parse_bounded(data, MAX_REPORT_BYTES, RESUME_DEPTH)  # depth counted before parsing: no RecursionError
    except WireError as exc:
        raise ValueError(str(exc)) from None
    if msg.get("type") != "resume":
        raise ValueError('expected {"type": "resume", "after": n}')
    after = msg.get("after", -1)
    if not isinstance(after, int) or isinstance(after, bool) or not -1 <= after <= 10**9:
        raise ValueError(f"after must be an integer in [-1, 1e9], got {after!r}")
    page = msg.get("page")
    if page is not None and not (isinstance(page, str) and re.fullmatch(r"[A-Za-z0-9_-]{1,64}", page)):
        raise ValueError(f"page must be 1-64 characters of A-Z a-z 0-9 _ -, got {str(page)[:80]!r}")
    return after, page


# What a page may send after its resume request: ``type`` names the report.
REPORTS: dict[str, type[HeadsetCalibration] | type[HeadsetDrawReport]] = {"calibrated": HeadsetCalibration, "drew": HeadsetDrawReport}
MAX_REPORT_BYTES = 4096


def parse_report(text: str | bytes, t_ns: int) -> HeadsetCalibration | HeadsetDrawReport:
    """A page's report frame (``{"type": "calibrated" | "drew", ...}``, see
    ``PROTOCOL.md``) as its wire message stamped ``t_ns`` (unsigned); ``WireError``
    naming the broken contract otherwise (the contracts of ``lfdlog.wire``)."""
    data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    raw = parse_bounded(data, MAX_REPORT_BYTES)
    kind = raw.pop("type", None)
    model = REPORTS.get(kind) if isinstance(kind, str) else None
    if model is None:
        raise WireError(DropReason.INVALID, 'a report is {"type": "calibrated" or "drew", ...}')
    if "t_ns" in raw or "signature" in raw:
        raise WireError(DropReason.INVALID, "t_ns and signature are the gateway's to add")
    return decode_message(json.dumps({**raw, "t_ns": t_ns}).encode(), model)


def refused_message(what: str, reason: str, message: str) -> str:
    """The gateway's answer to a report it did not send on: what, why."""
    return json.dumps({"type": "refused", "what": what, "reason": reason, "message": message[:300]}, separators=(",", ":"))
