"""Typed, versioned wire messages of the live system, and their contracts.

Every message on a Zenoh key is one of these frozen pydantic models, encoded and
decoded through the one codec (``lfdlog.codec``: canonical rule 2, so integers beyond
2**53 travel as decimal strings and are read back exactly). This module imports no
zenoh; ``bridges/`` moves the bytes.

Contracts, checked by ``decode_message`` before anything is parsed or appended
(``WireError.reason`` names what failed; the service counts rejections by reason):

* size: at most ``MAX_MESSAGE_BYTES[kind]`` bytes (4 KiB for samples and commands,
  4 MiB for a demonstration) -> ``too_large``;
* nesting: at most ``MAX_DEPTH`` levels of arrays and objects -> ``too_deep``;
* JSON: UTF-8 JSON text of one object -> ``not_json`` / ``not_object``;
  ``NaN``, ``Infinity`` and numbers that overflow a double (``1e400``) -> ``non_finite``;
* version: ``v`` no newer than the model's ``VERSION`` -> ``newer_version``;
* fields: the model's types, ``extra`` fields refused -> ``invalid``; bounds (times,
  magnitudes, lengths) -> ``out_of_range``.

Bounds: ``t_ns`` (ns since the Unix epoch) in ``[0, MAX_T_NS]`` (2100-01-01), sample
numbers in ``[0, 2**53 - 1]``, joystick axes in [-1, 1], positions and velocities
within ``MAX_ABS_M`` (m, m/s), demonstration times in [0, ``MAX_DEMO_S``] s with at
most ``MAX_DEMO_SAMPLES`` samples, demo ids and grid indices in [0, 10**6], reasons at
most 200 characters.
"""

from __future__ import annotations

import json
import re
from enum import StrEnum
from itertools import accumulate
from typing import Annotated, Any, ClassVar, TypeVar

from pydantic_core import PydanticCustomError
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from .codec import canonical
from .errors import InvalidInputError
from .jcs import CANONICAL_RULE, MAX_EXACT_INT, jcs

MAX_T_NS = 4_102_444_800 * 10**9  # 2100-01-01T00:00:00Z in ns since the epoch
MAX_ABS_M = 1_000.0  # m (positions) and m/s (velocities)
MAX_DEMO_S = 3_600.0
MAX_DEMO_SAMPLES = 20_000  # 200 s at 100 Hz
MAX_INDEX = 10**6
MAX_DEPTH = 6
KIB = 1 << 10


class DropReason(StrEnum):
    """Why a wire message was refused (the keys of ``SessionEnded.dropped_by_reason``)."""

    TOO_LARGE = "too_large"
    TOO_DEEP = "too_deep"
    NOT_JSON = "not_json"
    NOT_OBJECT = "not_object"
    NON_FINITE = "non_finite"  # NaN, Infinity or a number beyond a double (1e400)
    NEWER_VERSION = "newer_version"
    INVALID = "invalid"
    OUT_OF_RANGE = "out_of_range"
    REFUSED = "refused"  # well-formed, but the session refused it (e.g. an unknown demo id)
    INTERNAL_ERROR = "internal_error"  # a bug on our side; logged with the message


class WireError(InvalidInputError):
    """A wire message that breaks its contract; ``reason`` is a ``DropReason``."""

    def __init__(self, reason: DropReason, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _not_bool(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError("a number is needed, not true/false")
    return value


# Numbers: JSON numbers (integers also as decimal strings, how the codec writes those
# beyond 2**53); true/false are refused, though pydantic would take them as 1/0.
NoBool = BeforeValidator(_not_bool)
TimeNs = Annotated[int, NoBool, Field(ge=0, le=MAX_T_NS)]
SampleNumber = Annotated[int, NoBool, Field(ge=0, le=MAX_EXACT_INT)]
Axis = Annotated[float, NoBool, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
Metres = Annotated[float, NoBool, Field(ge=-MAX_ABS_M, le=MAX_ABS_M, allow_inf_nan=False)]
Button = Annotated[int, NoBool, Field(ge=0, le=1)]
Index = Annotated[int, NoBool, Field(ge=0, le=MAX_INDEX)]
DemoValue = Annotated[float, NoBool, Field(ge=-MAX_DEMO_S, le=MAX_DEMO_S, allow_inf_nan=False)]
DemoRow = Annotated[tuple[DemoValue, ...], Field(min_length=2, max_length=7)]


class WireMessage(BaseModel):
    """Base of every wire message: ``v`` is the message's version."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    VERSION: ClassVar[int] = 1
    v: int = Field(default=1, ge=1)


class JoystickSample(WireMessage):
    """``lfd/<session>/joystick``: one joystick sample (axes in [-1, 1], buttons 0/1 as
    start, stop, discard); ``n`` is the device's running sample number."""

    t_ns: TimeNs
    n: SampleNumber
    axes: Annotated[tuple[Axis, ...], Field(min_length=1, max_length=8)]
    buttons: Annotated[tuple[Button, ...], Field(max_length=16)] = ()


class RobotState(WireMessage):
    """``lfd/<session>/robot/state``: the end effector's position (m), velocity (m/s)."""

    t_ns: TimeNs
    n: SampleNumber
    position: Annotated[tuple[Metres, ...], Field(min_length=1, max_length=6)]
    velocity: Annotated[tuple[Metres, ...], Field(max_length=6)] = ()
    recording: bool = False


class RobotCommand(WireMessage):
    """``lfd/<session>/robot/command``: place the end effector at ``reset`` (m)."""

    reset: tuple[Metres, Metres]


class DemoMessage(WireMessage):
    """``lfd/<session>/robot/demo``: a demonstration, samples ``[t (s), x (m)...]``."""

    samples: Annotated[tuple[DemoRow, ...], Field(max_length=MAX_DEMO_SAMPLES)]
    suggested_index: Index | None = None

    @model_validator(mode="after")
    def _times_in_range(self) -> DemoMessage:
        for row in self.samples:
            if row[0] < 0.0:
                raise PydanticCustomError("out_of_range", "sample times must be in [0, {limit}] s, got {t}", {"limit": MAX_DEMO_S, "t": row[0]})
            if max(abs(x) for x in row[1:]) > MAX_ABS_M:
                raise PydanticCustomError("out_of_range", "positions must be within {limit} m", {"limit": MAX_ABS_M})
        return self


class DiscardMessage(WireMessage):
    """``lfd/<session>/robot/discard``: withdraw ``demo_id`` (None: the last active one)."""

    demo_id: Index | None = None
    reason: Annotated[str, Field(max_length=200)] = ""


class StateReply(WireMessage):
    """The ``lfd/<session>/state`` queryable's answer: the replayed state
    (``SessionState.summary()``) and the hash of the last event it folds."""

    session_id: str
    head_hash: str
    state: dict[str, Any]


class HistoryReply(WireMessage):
    """The ``lfd/<session>/history`` queryable's answer: every event published so far,
    as stored (one object each, in seq order), and the session's canonical rule."""

    session_id: str
    canonical_rule: int
    events: tuple[dict[str, Any], ...]


# Sizes per message type (bytes of the payload).
MAX_MESSAGE_BYTES: dict[type[WireMessage], int] = {
    JoystickSample: 4 * KIB,
    RobotState: 4 * KIB,
    RobotCommand: 4 * KIB,
    DiscardMessage: 4 * KIB,
    DemoMessage: 4 * KIB * KIB,
    StateReply: 64 * KIB * KIB,
    HistoryReply: 256 * KIB * KIB,
}
# Nesting allowed per message type (arrays and objects, the outer object counted).
MAX_DEPTH_OF: dict[type[WireMessage], int] = {StateReply: 8, HistoryReply: 12}
_RANGE_ERRORS = frozenset(
    {"greater_than", "greater_than_equal", "less_than", "less_than_equal", "too_long", "too_short", "string_too_long", "finite_number", "out_of_range"}
)
_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"')
_DEPTH = bytes.maketrans(b"[{]}", b"\x01\x01\xff\xff")
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[{]}")


def nesting_depth(data: bytes) -> int:
    """The deepest nesting of arrays and objects in JSON text, counted without parsing
    it (string contents are skipped), so hostile depth never reaches the parser."""
    brackets = _STRINGS.sub(b"", data).translate(None, _NOT_BRACKETS).translate(_DEPTH)
    if not brackets:
        return 0
    return max(accumulate(b if b < 128 else b - 256 for b in brackets))


class _NonFinite(ValueError):
    pass


def _refuse_constant(name: str) -> float:
    raise _NonFinite(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    x = float(text)
    if x in (float("inf"), float("-inf")):
        raise _NonFinite(f"{text[:40]} overflows a double")
    return x


def parse_bounded(data: bytes, max_bytes: int, max_depth: int = MAX_DEPTH) -> dict[str, Any]:
    """One JSON object from ``data`` after the size and depth checks (``WireError``)."""
    if len(data) > max_bytes:
        raise WireError(DropReason.TOO_LARGE, f"{len(data)} bytes, more than the {max_bytes} this message may have")
    depth = nesting_depth(data)
    if depth > max_depth:
        raise WireError(DropReason.TOO_DEEP, f"nested {depth} levels deep, more than {max_depth}")
    try:
        out = json.loads(data, parse_constant=_refuse_constant, parse_float=_finite_float)
    except _NonFinite as exc:
        raise WireError(DropReason.NON_FINITE, f"not a finite number: {exc}") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise WireError(DropReason.NOT_JSON, f"not JSON: {exc}") from None
    if not isinstance(out, dict):
        raise WireError(DropReason.NOT_OBJECT, f"expected a JSON object, got {type(out).__name__}")
    return out


M = TypeVar("M", bound=WireMessage)


def decode_message(data: bytes, model: type[M]) -> M:
    """``data`` as a ``model`` message, or ``WireError`` naming the broken contract."""
    raw = parse_bounded(bytes(data), MAX_MESSAGE_BYTES.get(model, 4 * KIB), MAX_DEPTH_OF.get(model, MAX_DEPTH))
    v = raw.get("v", 1)
    if isinstance(v, int) and not isinstance(v, bool) and v > model.VERSION:
        raise WireError(DropReason.NEWER_VERSION, f"{model.__name__} version {v} is newer than this lfdlog reads ({model.VERSION})")
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        kinds = {e["type"] for e in exc.errors()}
        reason = DropReason.OUT_OF_RANGE if kinds <= _RANGE_ERRORS else DropReason.INVALID
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or model.__name__
        raise WireError(reason, f"{model.__name__}: {where}: {first['msg']}") from None


def encode_message(message: WireMessage) -> bytes:
    """The message's bytes on the wire: its canonical encoding (``lfdlog.codec``)."""
    return canonical(message.model_dump(mode="json"))


def encode_history(session_id: str, events: list[bytes], rule: int = CANONICAL_RULE) -> bytes:
    """A ``HistoryReply`` holding ``events`` exactly as stored (rule-2 canonical bytes),
    itself canonical, without parsing the events again."""
    if rule != CANONICAL_RULE:
        raise InvalidInputError(f"live sessions use canonical rule {CANONICAL_RULE}, got {rule}")
    # Keys in canonical order: canonical_rule, events, session_id, v.
    head = jcs({"canonical_rule": rule})[:-1]
    tail = jcs({"session_id": session_id, "v": HistoryReply.VERSION})[1:]
    return head + b',"events":[' + b",".join(events) + b"]," + tail


__all__ = [
    "DemoMessage",
    "DiscardMessage",
    "DropReason",
    "HistoryReply",
    "JoystickSample",
    "MAX_MESSAGE_BYTES",
    "RobotCommand",
    "RobotState",
    "StateReply",
    "WireError",
    "WireMessage",
    "decode_message",
    "encode_history",
    "encode_message",
    "nesting_depth",
    "parse_bounded",
]
