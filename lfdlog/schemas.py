"""Each message checked against its channel's embedded JSON Schema (``lfdlog verify``).

A session file embeds, per channel, the JSON Schema of its kind's events as stored
(``codec.stored_schema``). ``ChannelSchemas`` validates every stored message against the
schema of the channel it came on, with the ``jsonschema`` package (draft 2020-12 unless
the schema names another dialect), as any other reader of the file would.

Files written under canonical rule 2 before the schemas described the stored form
(their schemas lack ``codec.STORED_FORM``) call ``time_ns`` an integer while the file
stores it as a decimal string: such a message is checked against its embedded schema
read the rule-2 way (integers as the rule writes them) and counted in ``legacy``, so
``verify`` says how it was checked instead of calling a faithful file damaged.
"""

from __future__ import annotations

import json
from typing import Any

from jsonschema import exceptions as _errors
from referencing.exceptions import Unresolvable  # jsonschema's $ref resolver
from jsonschema.validators import Draft202012Validator, validator_for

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
            if legacy:
                schema = stored_form_of(schema, 2)
            cls = validator_for(schema, default=Draft202012Validator)
            cls.check_schema(schema)
            self._validators[key] = cls(schema)
        return self._validators[key]

    def problem(self, n: int, kind: str, stored: dict[str, Any], schema: tuple[str, bytes] | None, rule: int) -> str | None:
        """What is wrong with message ``n`` against its channel's schema, or None."""
        if schema is None:
            return f"seq {n}: the {kind} channel has no schema"
        encoding, data = schema
        if encoding != "jsonschema":
            return f"seq {n}: the {kind} channel's schema is {encoding!r}, not a JSON Schema"
        try:
            error = _errors.best_match(self._validator(data, False).iter_errors(stored))
            if error is None:
                return None
            if rule >= 2 and STORED_FORM.encode() not in data:
                if _errors.best_match(self._validator(data, True).iter_errors(stored)) is None:
                    self.legacy += 1
                    return None
        except (ValueError, _errors.SchemaError, Unresolvable) as exc:
            return f"seq {n}: the {kind} channel's JSON Schema cannot be used ({str(exc).splitlines()[0]})"
        where = "/".join(str(p) for p in error.absolute_path) or "the event"
        return f"seq {n}: does not match its channel's JSON Schema at {where}: {error.message[:200]}"
