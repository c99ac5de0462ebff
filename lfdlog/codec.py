r"""The one codec between events and bytes, for disk (MCAP) and wire (Zenoh) alike.

An event is stored as its *canonical encoding*. Its ``hash`` is the sha256 hex digest of
the canonical encoding of the event without the ``hash`` field; the chain links each
event to the previous one by ``prev_hash``.

Canonical rules (``SessionStarted.canonical_rule`` and the file's metadata say which
one hashed a session; a header without the field is rule 1):

* **Rule 2** (``CANONICAL_RULE``, every new session): RFC 8785, the JSON Canonicalization
  Scheme, with one amendment for integers. Objects have their keys sorted by UTF-16 code
  units, no whitespace; strings are escaped as ECMAScript ``JSON.stringify`` does
  (``\" \\ \b \f \n \r \t``, other code points below U+0020 as ``\u00xx``,
  everything else as UTF-8); numbers are written as ECMAScript ``Number.prototype.toString``
  writes the double (``1.0`` -> ``1``, ``8.08e-05`` -> ``0.0000808``, ``1e21`` -> ``1e+21``);
  NaN and infinities are refused. *Amendment*: an integer outside the exactly
  representable range ``|n| <= 2**53 - 1`` (a ``time_ns`` is about 1.8e18) is written as a
  JSON string of its decimal digits, ``"1765700000000000000"``, because RFC 8785 refuses such
  integers and JSON readers outside Python round them. The stored bytes *are* this
  form, so a verifier in any language parses them with its own JSON parser (big integers
  arrive as exact strings), drops ``hash``, re-serialises with ``JSON.stringify`` and
  sorted keys, and compares the sha256 (``tests/jcs_hash.mjs`` does it in Node.js).
  Decoding turns such strings back into the integers of the typed fields.
* **Rule 1** (files written before rule 2): Python ``json.dumps(sort_keys=True,
  separators=(",", ":"), ensure_ascii=False)``; kept so old files keep verifying.

Old stored data keeps decoding: each kind has a ``SCHEMA_VERSION``, and ``UPCASTERS``
holds the steps ``(kind, n) -> function(dict) -> dict`` that turn a version-n payload into
version n + 1 before the model is built. Hashes are always checked on the stored form.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

from pydantic import ValidationError

from .errors import CorruptEventError, NewerVersionError, UnknownKindError
from .events import EVENT_TYPES, GENESIS_HASH, Envelope, Event
from .jcs import CANONICAL_RULE, MAX_EXACT_INT, jcs, jcs_with
from .upcasts import UPCASTERS, Upcaster, register_upcaster  # noqa: F401 (the registry lives with the upcasters)

STORED = {"stored": True}  # the validation context of stored events


def _check_floats(value: Any) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("events cannot hold NaN or inf")
    if isinstance(value, dict):
        for v in value.values():
            _check_floats(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            _check_floats(v)


def _canonical_v1(data: Any) -> bytes:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")


def canonical(data: Any, rule: int = CANONICAL_RULE) -> bytes:
    """The canonical encoding of a JSON-ready value under ``rule`` (see the module docstring).

    Raises ``InvalidInputError`` (rule 2) or ``ValueError`` (rule 1) for NaN, infinities, keys that are not strings, unpaired
    surrogates or a rule this lfdlog does not know.
    """
    if rule == 2:
        return jcs(data)
    if rule == 1:
        return _canonical_v1(data)
    raise NewerVersionError(f"canonical rule {rule} is unknown to this lfdlog (it knows 1 and 2): upgrade lfdlog")


def digest(data: dict[str, Any], rule: int = CANONICAL_RULE) -> str:
    """The sha256 (hex) of the canonical encoding of ``data`` without its ``hash`` field."""
    body = {k: v for k, v in data.items() if k != "hash"}
    return hashlib.sha256(canonical(body, rule)).hexdigest()


def rule_of(header: dict[str, Any]) -> int:
    """The canonical rule a session's stored ``SessionStarted`` dict declares (1 if none)."""
    rule = header.get("canonical_rule", 1)
    if isinstance(rule, bool) or not isinstance(rule, int):
        raise CorruptEventError(f"canonical_rule must be an integer, got {rule!r}")
    return rule


def seal(event: Envelope, seq: int, session_id: str, time_ns: int, prev_hash: str, rule: int = CANONICAL_RULE) -> Envelope:
    """The event with its envelope filled in and its hash computed under ``rule``
    (a ``SessionStarted`` records the rule it was sealed with)."""
    return seal_encoded(event, seq, session_id, time_ns, prev_hash, rule)[0]


def seal_encoded(
    event: Envelope, seq: int, session_id: str, time_ns: int, prev_hash: str, rule: int = CANONICAL_RULE
) -> tuple[Envelope, bytes]:
    """``seal`` and the sealed event's stored bytes (``encode``), serialising it once."""
    data = event.model_dump(mode="json")
    data.update(
        seq=seq,
        session_id=session_id,
        time_ns=time_ns,
        schema_version=type(event).SCHEMA_VERSION,
        prev_hash=prev_hash,
    )
    if event.kind == "SessionStarted":
        data["canonical_rule"] = rule
    data.pop("hash", None)
    if rule == 2:
        body, with_hash = jcs_with(data, "hash")  # refuses NaN and infinities
        data["hash"] = hashlib.sha256(body).hexdigest()
        stored = with_hash(data["hash"])
    else:
        _check_floats(data)
        data["hash"] = digest(data, rule)
        stored = canonical(data, rule)
    return type(event).model_validate(data), stored


def encode(event: Envelope, rule: int = CANONICAL_RULE) -> bytes:
    """The stored bytes of a sealed event (its canonical encoding under ``rule``)."""
    return canonical(event.model_dump(mode="json"), rule)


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
        step = UPCASTERS.get((str(kind), version))
        if step is None:
            raise CorruptEventError(f"no upcaster for {kind} from schema version {version}")
        data = step(dict(data))
        version += 1
        data["schema_version"] = version
    return data


def decode(data: bytes | dict[str, Any]) -> Event:
    """Bytes (or a stored dict) to the current event model, upcasting old versions."""
    stored = raw(data) if isinstance(data, (bytes, bytearray, memoryview)) else data
    current = upcast(stored)
    try:
        # A stored header's settings are read for their types only (``learner.settings``):
        # one this version cannot re-run still opens, and ``header_problems`` says why.
        return EVENT_TYPES[current["kind"]].model_validate(current, context=STORED)  # type: ignore[return-value]
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'event'}: {e['msg']}" for e in exc.errors()[:5])
        more = f" (and {exc.error_count() - 5} more)" if exc.error_count() > 5 else ""
        raise CorruptEventError(f"invalid {current['kind']} event (seq {stored.get('seq')}): {problems}{more}") from None


def trajectories_digest(traj: Any) -> str:
    """The sha256 of reproduced trajectories (G, T, D) as C-ordered float64: what
    ``PolicyEvaluated`` records instead of the trajectories themselves."""
    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(traj, dtype=np.float64).tobytes()).hexdigest()


JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
STORED_FORM = "x-lfdlog-stored-form"  # marks schemas that describe the stored form (below)


def _greater_than(n: str) -> str:
    """A regular expression of the decimal numerals (no sign, no leading zero) above ``n``."""
    alts = [f"[1-9][0-9]{{{len(n)},}}"]  # more digits
    for i, d in enumerate(n):
        if d != "9":
            low = str(int(d) + 1)
            alts.append(n[:i] + (f"[{low}-9]" if low != "9" else "9") + (f"[0-9]{{{len(n) - i - 1}}}" if i < len(n) - 1 else ""))
    return "|".join(alts)


_BIG = _greater_than(str(2**53 - 1))  # rule 2 writes exactly these magnitudes as strings


def _stored_integers(node: Any, rule: int) -> Any:
    """``node`` (a JSON Schema) with each ``integer`` as ``rule`` stores it (see ``stored_schema``)."""
    if isinstance(node, list):
        return [_stored_integers(x, rule) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: _stored_integers(v, rule) for k, v in node.items()}
    if rule < 2 or out.get("type") != "integer":
        return out
    low, high = out.get("minimum"), out.get("maximum")
    if (high is not None and high <= MAX_EXACT_INT) and (low is None or low >= -MAX_EXACT_INT):
        return out  # never beyond the exact range: always a JSON integer
    exact = {k: v for k, v in out.items() if k not in ("title", "description", "default")}
    exact["minimum"] = max(-MAX_EXACT_INT, low) if low is not None else -MAX_EXACT_INT
    exact["maximum"] = min(MAX_EXACT_INT, high) if high is not None else MAX_EXACT_INT
    big = {"$ref": "#/$defs/StoredBigNatural" if low is not None and low >= 0 else "#/$defs/StoredBigInteger"}
    # Bounds beyond the exact range (none today: time stamps are bounded by the store) stay unchecked in the string form.
    kept = {k: out[k] for k in ("title", "description", "default") if k in out}
    return {**kept, "anyOf": [exact, big]}


def stored_form_of(schema: dict[str, Any], rule: int) -> dict[str, Any]:
    """A model's JSON Schema with its integers as ``rule`` stores them (see ``stored_schema``)."""
    out = _stored_integers(schema, rule)
    if rule >= 2:
        out.setdefault("$defs", {}).update(
            StoredBigNatural={"type": "string", "pattern": f"^(?:{_BIG})$", "description": "an integer above 2**53 - 1, in decimal"},
            StoredBigInteger={"type": "string", "pattern": f"^-?(?:{_BIG})$", "description": "an integer beyond +-(2**53 - 1), in decimal"},
        )
    return out


def stored_schema(cls: type[Envelope], rule: int = CANONICAL_RULE) -> dict[str, Any]:
    """The JSON Schema (2020-12) of ``cls``'s events *as stored* under ``rule``: the
    pydantic model's schema, with every integer in the form the rule writes. Under rule
    2 an integer is a JSON integer within ``|n| <= 2**53 - 1`` and a string of the
    decimal digits beyond it (``"1765700000000000000"``), nothing else; under rule 1 a
    JSON integer. It accepts what decoding accepts (fields with defaults may be absent)."""
    schema = stored_form_of(cls.model_json_schema(), rule)
    schema["type"] = "object"
    schema["$schema"] = JSON_SCHEMA_DIALECT
    schema[STORED_FORM] = f"canonical rule {rule}" + (": integers beyond 2**53 - 1 as decimal strings" if rule >= 2 else "")
    return schema


def check_chain(stored: dict[str, Any], expected_seq: int, prev_hash: str, rule: int = CANONICAL_RULE) -> str | None:
    """What is wrong with one stored event in the chain (hashed under ``rule``), or None."""
    if stored.get("seq") != expected_seq:
        return f"expected seq {expected_seq}, found seq {stored.get('seq')}"
    if stored.get("prev_hash") != prev_hash:
        return f"seq {expected_seq}: prev_hash does not match the hash of seq {expected_seq - 1}"
    if stored.get("hash") != digest(stored, rule):
        return f"seq {expected_seq}: hash does not match its content (the event was altered)"
    return None


__all__ = [
    "CANONICAL_RULE",
    "GENESIS_HASH",
    "UPCASTERS",
    "canonical",
    "check_chain",
    "decode",
    "digest",
    "encode",
    "raw",
    "register_upcaster",
    "rule_of",
    "seal",
    "seal_encoded",
    "stored_form_of",
    "stored_schema",
    "trajectories_digest",
    "upcast",
]
