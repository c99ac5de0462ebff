"""The one codec between events and bytes, for disk (MCAP) and wire (Zenoh) alike.

An event is stored as compact JSON with sorted keys (its *canonical encoding*). Its
``hash`` is the sha256 hex digest of the canonical encoding of the event without the
``hash`` field; the chain links each event to the previous one by ``prev_hash``.

Old stored data keeps decoding: each kind has a ``SCHEMA_VERSION``, and ``UPCASTERS``
holds the steps ``(kind, n) -> function(dict) -> dict`` that turn a version-n payload into
version n + 1 before the model is built. Hashes are always checked on the stored form.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from .errors import CorruptEventError, NewerVersionError, UnknownKindError
from .events import EVENT_TYPES, GENESIS_HASH, Envelope

Upcaster = Callable[[dict[str, Any]], dict[str, Any]]
UPCASTERS: dict[tuple[str, int], Upcaster] = {}


def register_upcaster(kind: str, from_version: int) -> Callable[[Upcaster], Upcaster]:
    """Decorator: ``fn`` upcasts a ``kind`` payload from ``from_version`` to the next."""

    def deco(fn: Upcaster) -> Upcaster:
        UPCASTERS[(kind, from_version)] = fn
        return fn

    return deco


def _check_floats(value: Any) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("events cannot hold NaN or inf")
    if isinstance(value, dict):
        for v in value.values():
            _check_floats(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            _check_floats(v)


def canonical(data: dict[str, Any]) -> bytes:
    """Compact, key-sorted JSON (floats as their shortest round-trip repr)."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")


def digest(data: dict[str, Any]) -> str:
    """The sha256 of ``data`` without its ``hash`` field."""
    body = {k: v for k, v in data.items() if k != "hash"}
    return hashlib.sha256(canonical(body)).hexdigest()


def seal(event: Envelope, seq: int, session_id: str, time_ns: int, prev_hash: str) -> Envelope:
    """The event with its envelope filled in and its hash computed."""
    data = event.model_dump(mode="json")
    _check_floats(data)
    data.update(
        seq=seq,
        session_id=session_id,
        time_ns=time_ns,
        schema_version=type(event).SCHEMA_VERSION,
        prev_hash=prev_hash,
    )
    data["hash"] = digest(data)
    return type(event).model_validate(data)


def encode(event: Envelope) -> bytes:
    """The stored bytes of a sealed event."""
    return canonical(event.model_dump(mode="json"))


def raw(data: bytes) -> dict[str, Any]:
    """The stored dict of an encoded event (no upcasting, no validation)."""
    try:
        out = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CorruptEventError(f"not a JSON event: {exc}") from None
    if not isinstance(out, dict):
        raise CorruptEventError(f"an event must be a JSON object, got {type(out).__name__}")
    return out


def upcast(data: dict[str, Any]) -> dict[str, Any]:
    """Apply the upcasters of the event's kind until it has the current schema version."""
    kind = data.get("kind")
    cls = EVENT_TYPES.get(kind)  # type: ignore[arg-type]
    if cls is None:
        raise UnknownKindError(
            f"unknown event kind {kind!r}: this file was written by another or a newer tool; "
            "upgrade lfdlog to read it"
        )
    version = int(data.get("schema_version", 1))
    if version > cls.SCHEMA_VERSION:
        raise NewerVersionError(
            f"{kind} schema version {version} is newer than this lfdlog reads ({cls.SCHEMA_VERSION}): upgrade lfdlog"
        )
    while version < cls.SCHEMA_VERSION:
        step = UPCASTERS.get((kind, version))
        if step is None:
            raise CorruptEventError(f"no upcaster for {kind} from schema version {version}")
        data = step(dict(data))
        version += 1
        data["schema_version"] = version
    return data


def decode(data: bytes | dict[str, Any]) -> Envelope:
    """Bytes (or a stored dict) to the current event model, upcasting old versions."""
    stored = raw(data) if isinstance(data, (bytes, bytearray, memoryview)) else data
    current = upcast(stored)
    try:
        return EVENT_TYPES[current["kind"]].model_validate(current)
    except ValidationError as exc:
        raise CorruptEventError(f"invalid {current['kind']} event (seq {stored.get('seq')}): {exc}") from None


def trajectories_digest(traj: Any) -> str:
    """The sha256 of reproduced trajectories (G, T, D) as C-ordered float64: what
    ``PolicyEvaluated`` records instead of the trajectories themselves."""
    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(traj, dtype=np.float64).tobytes()).hexdigest()


def check_chain(stored: dict[str, Any], expected_seq: int, prev_hash: str) -> str | None:
    """What is wrong with one stored event in the chain, or None."""
    if stored.get("seq") != expected_seq:
        return f"expected seq {expected_seq}, found seq {stored.get('seq')}"
    if stored.get("prev_hash") != prev_hash:
        return f"seq {expected_seq}: prev_hash does not match the hash of seq {expected_seq - 1}"
    if stored.get("hash") != digest(stored):
        return f"seq {expected_seq}: hash does not match its content (the event was altered)"
    return None


__all__ = [
    "GENESIS_HASH",
    "UPCASTERS",
    "canonical",
    "check_chain",
    "decode",
    "digest",
    "encode",
    "raw",
    "register_upcaster",
    "seal",
    "trajectories_digest",
    "upcast",
]
