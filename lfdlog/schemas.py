"""Each message checked against its channel's embedded JSON Schema (``lfdlog verify``).

A session file embeds, per channel, the JSON Schema of its kind's events as stored
(``codec.stored_schema``). ``ChannelSchemas`` validates every stored message against the
schema of the channel it came on, with ``jsonschema_rs`` (a JSON Schema validator in
Rust; draft 2020-12 unless the schema names another dialect), as any other reader of the
file would. Why not the pure-Python ``jsonschema`` package (the tests' reference, which
checks the same messages independently): it took 20 ms for one 10-sample joystick batch
against 0.02 ms, which would have made ``verify`` of a 10-minute live session take minutes.

Files written under canonical rule 2 before the schemas described the stored form
(their schemas lack ``codec.STORED_FORM``) call ``time_ns`` an integer while the file
stores it as a decimal string: such a message is checked against its embedded schema
read the rule-2 way (integers as the rule writes them) and counted in ``legacy``, so
``verify`` says how it was checked instead of calling a faithful file damaged.
"""

from __future__ import annotations

import json
from typing import Any

import jsonschema_rs

from .codec import STORED_FORM, stored_form_of


class ChannelSchemas:
    """Compiled validators of one file's channels; ``problem`` checks one message."""

    def __init__(self) -> None:
        self._validators: dict[tuple[bytes, bool], Any] = {}
        self.legacy = 0  # messages valid only under the rule-2 reading of an older schema

    def _validator(self, data: bytes, legacy: bool) -> Any:
        key = (data, legacy)
        if key not in self._validators:
            schema = json.loads(data)
            if not isinstance(schema, dict):
                raise ValueError(f"a JSON Schema is an object, this is a {type(schema).__name__}")
            if legacy:
                schema = stored_form_of(schema, 2)
            # A schema that names no dialect is 2020-12: what pydantic writes (prefixItems for tuples).
            self._validators[key] = jsonschema_rs.validator_for(schema) if "$schema" in schema else jsonschema_rs.Draft202012Validator(schema)
        return self._validators[key]

    def problem(self, n: int, kind: str, stored: dict[str, Any], schema: tuple[str, bytes] | None, rule: int) -> str | None:
        """What is wrong with message ``n`` against its channel's schema, or None."""
        if schema is None:
            return f"seq {n}: the {kind} channel has no schema"
        encoding, data = schema
        if encoding != "jsonschema":
            return f"seq {n}: the {kind} channel's schema is {encoding!r}, not a JSON Schema"
        try:
            validator = self._validator(data, False)
        except ValueError as exc:  # not JSON, or not a usable JSON Schema (jsonschema_rs.ValidationError is one)
            return f"seq {n}: the {kind} channel's JSON Schema cannot be used ({str(exc).splitlines()[0]})"
        try:
            if validator.is_valid(stored):
                return None
            if rule >= 2 and STORED_FORM.encode() not in data and self._validator(data, True).is_valid(stored):
                self.legacy += 1
                return None
            error = next(iter(validator.iter_errors(stored)))
        except (ValueError, OverflowError) as exc:  # a value the validator cannot take (an integer beyond 64 bits)
            return f"seq {n}: cannot be checked against its channel's JSON Schema ({str(exc).splitlines()[0]})"
        where = "/".join(str(p) for p in error.instance_path) or "the event"
        return f"seq {n}: does not match its channel's JSON Schema at {where}: {error.message[:200]}"
