"""Canonical rule 2: RFC 8785 (JSON Canonicalization Scheme) with integers beyond 2**53
written as decimal strings. ``lfdlog.codec`` documents the rule; this module holds
the serialiser.

Why not the ``rfc8785`` package: it writes the same bytes (the tests use it as an
oracle) but costs 27 us for a small event against 8 us here, which would have cut the
store's durable append rate by a quarter.
"""

from __future__ import annotations

import math
from json.encoder import encode_basestring  # C-accelerated; escapes exactly as JCS
from collections.abc import Callable
from typing import Any, cast

from .errors import InvalidInputError

CANONICAL_RULE = 2  # the rule new sessions are hashed with
MAX_EXACT_INT = 2**53 - 1  # larger magnitudes are written as decimal strings


def es_number(x: float) -> str:
    """``x`` as ECMAScript ``Number.prototype.toString`` writes it (RFC 8785 3.2.2.3)."""
    if not math.isfinite(x):
        raise InvalidInputError(f"{x} cannot be hashed: NaN and infinities have no JSON form")
    if x == 0:
        return "0"
    r = repr(x)
    if "e" not in r and "n" not in r:
        # Fixed notation already: Python and ECMAScript agree on the shortest digits.
        return r[:-2] if r.endswith(".0") else r
    sign = "-" if r[0] == "-" else ""
    mantissa, _, exp_text = r.lstrip("-").partition("e")
    int_part, _, frac = mantissa.partition(".")
    digits = (int_part + frac).rstrip("0") if frac != "0" else int_part
    digits = digits.lstrip("0") or "0"
    # x = 0.d1d2...dk * 10**n (ECMAScript's k and n)
    n = int(exp_text or 0) + len(int_part)
    k = len(digits)
    if k <= n <= 21:
        out = digits + "0" * (n - k)
    elif 0 < n <= 21:
        out = digits[:n] + "." + digits[n:]
    elif -6 < n <= 0:
        out = "0." + "0" * (-n) + digits
    else:
        e = n - 1
        out = digits[0] + ("." + digits[1:] if k > 1 else "") + "e" + ("+" if e >= 0 else "-") + str(abs(e))
    return sign + out


def _key(k: str) -> bytes:
    return k.encode("utf-16-be", "surrogatepass")


def _sorted_keys(keys: list[Any]) -> list[str]:
    try:
        ascii_only = all(map(str.isascii, keys))
    except TypeError:
        raise InvalidInputError(f"object keys must be strings, got {[k for k in keys if type(k) is not str][:1]}") from None
    # UTF-16 code-unit order; equal to code-point order unless a key leaves the BMP.
    keys.sort(key=None if ascii_only else _key)
    return keys


def _write(value: Any, out: list[str]) -> None:
    t = type(value)
    if t is float:
        out.append(es_number(value))
    elif t is str:
        out.append(encode_basestring(value))
    elif t is list or t is tuple:
        if not value:
            out.append("[]")
            return
        sep = "["
        for v in value:
            out.append(sep)
            if type(v) is float:  # the common case, inlined: arrays of numbers
                out.append(es_number(v))
            else:
                _write(v, out)
            sep = ","
        out.append("]")
    elif t is int:
        text = str(value)
        out.append(text if -MAX_EXACT_INT <= value <= MAX_EXACT_INT else '"' + text + '"')
    elif t is dict:
        if not value:
            out.append("{}")
            return
        sep = "{"
        for k in _sorted_keys(list(value)):
            out.append(sep)
            out.append(encode_basestring(k))
            out.append(":")
            _write(value[k], out)
            sep = ","
        out.append("}")
    elif value is None:
        out.append("null")
    elif value is True:
        out.append("true")
    elif value is False:
        out.append("false")
    elif isinstance(value, (str, int, float, list, tuple, dict)):  # subclasses: as their base
        base: Any = next(b for b in (str, bool, int, float, list, tuple, dict) if isinstance(value, b))
        _write(base(value) if base is not tuple else list(cast(tuple, value)), out)
    else:
        raise InvalidInputError(f"{type(value).__name__} has no canonical JSON form")


def _utf8(text: str) -> bytes:
    try:
        return text.encode("utf-8")
    except UnicodeEncodeError:
        raise InvalidInputError("a string holds an unpaired surrogate: it has no UTF-8 form") from None


def jcs_with(data: dict[str, Any], key: str) -> tuple[bytes, Callable[[Any], bytes]]:
    """The canonical bytes of the object ``data`` (without ``key``), and a function
    giving those of ``data`` with ``key`` set to a value, serialising ``data`` once: an
    event is hashed without its ``hash`` and stored with it."""
    keys = _sorted_keys([k for k in data if k != key])
    members: list[str] = []
    for k in keys:
        out: list[str] = [encode_basestring(k), ":"]
        _write(data[k], out)
        members.append("".join(out))
    body = _utf8("{" + ",".join(members) + "}")
    at = _sorted_keys(keys + [key]).index(key)

    def with_value(value: Any) -> bytes:
        out: list[str] = [encode_basestring(key), ":"]
        _write(value, out)
        return _utf8("{" + ",".join(members[:at] + ["".join(out)] + members[at:]) + "}")

    return body, with_value


def jcs(value: Any) -> bytes:
    """The canonical UTF-8 bytes of a JSON-ready value under rule 2."""
    out: list[str] = []
    _write(value, out)
    return _utf8("".join(out))


def exact_ints(value: Any) -> Any:
    """``value`` (JSON-ready) with every integer beyond ``MAX_EXACT_INT`` as its decimal
    string, as rule 2 stores it: a JSON reader that parses numbers as doubles
    (JavaScript's ``JSON.parse``) keeps every integer exact."""
    t = type(value)
    if t is int:
        return value if -MAX_EXACT_INT <= value <= MAX_EXACT_INT else str(value)
    if t is list or t is tuple:
        return [exact_ints(v) for v in value]
    if t is dict:
        return {k: exact_ints(v) for k, v in value.items()}
    return value
