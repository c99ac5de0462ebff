"""How a session file is to be audited: the rule and the float tolerance it records
(its own module so the store, which writes it, and the audit, which reads it, share it
without importing each other; the reasoning is in ``lfdlog.audit``)."""

from __future__ import annotations

import json
from dataclasses import dataclass

RULE = "decisions-exact/numbers-within-tolerance/1"
REL_TOL = 1e-9
ABS_TOL = 1e-10


@dataclass(frozen=True)
class Tolerance:
    rel: float = REL_TOL
    abs: float = ABS_TOL
    rule: str = RULE

    def bound(self, a: float, b: float) -> float:
        return self.abs + self.rel * max(abs(a), abs(b))

    def record(self) -> str:
        """The metadata value a session file records (JSON)."""
        return json.dumps({"rule": self.rule, "rel": self.rel, "abs": self.abs}, sort_keys=True)

    @classmethod
    def recorded(cls, metadata: dict[str, str]) -> Tolerance | None:
        """The tolerance a file's metadata records, or None (older files)."""
        try:
            data = json.loads(metadata["audit"])
            return cls(float(data["rel"]), float(data["abs"]), str(data["rule"]))
        except (KeyError, TypeError, ValueError):
            return None
