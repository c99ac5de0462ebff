"""The whole-session verdict behind ``lfdlog verify``: ``check_session`` reads every
event and says whether the file is intact, cut off or damaged, and what its signatures
cover (``Verdict``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..codec import check_chain, decode, rule_of
from ..errors import NewerVersionError, NotASessionError
from ..events import GENESIS_HASH
from ..signing import ALGORITHM, check_signature, head_message
from .reader import FileEnd, SessionReader, StoredEvent


def _check_session(item: StoredEvent, n: int, metadata: dict[str, str], ended: bool, recovered: bool = False) -> str | None:
    """What is wrong with event ``n`` as part of a whole session, or None: one
    ``SessionStarted`` first, matching the metadata record; nothing after ``SessionEnded``
    but the signature over it (and a recovery record); nothing after a ``SessionRecovered``
    but its signature (and a later recovery record)."""
    if n == 0:
        if item.kind != "SessionStarted":
            return f"seq 0: the first event is {item.kind}, not SessionStarted"
        if metadata and metadata.get("header") is not None and metadata["header"].encode() != item.data:
            return "seq 0: the metadata record's header differs from the first event"
        if metadata and metadata.get("session_id") not in (None, item.stored.get("session_id")):
            return f"seq 0: the metadata names session {metadata.get('session_id')!r}, the header {item.stored.get('session_id')!r}"
    elif item.kind == "SessionStarted":
        return f"seq {n}: a second SessionStarted"
    if recovered and item.kind not in ("ChainSigned", "SessionRecovered"):
        return f"seq {n}: a {item.kind} event after SessionRecovered (a recovered copy ends with its recovery record)"
    if ended and item.kind not in ("ChainSigned", "SessionRecovered"):
        return f"seq {n}: a {item.kind} event after SessionEnded"
    if item.stored.get("session_id") != (metadata.get("session_id") if metadata else item.stored.get("session_id")):
        return f"seq {n}: belongs to session {item.stored.get('session_id')!r}"
    return None


def _check_signature(stored: dict[str, Any], n: int, prev: str, session_id: str, key: str | None) -> str | None:
    """What is wrong with the ``ChainSigned`` event ``n``, or None: it signs the event
    before it, with the file's one key (``key``; None: any key, as for the first
    signature and a recovery record's), and the signature verifies."""
    if stored.get("signed_seq") != n - 1 or stored.get("signed_hash") != prev:
        return f"seq {n}: the signature names seq {stored.get('signed_seq')}, not the event before it"
    if stored.get("algorithm") != ALGORITHM:
        return f"seq {n}: signature algorithm {stored.get('algorithm')!r} is not {ALGORITHM}"
    if key is not None and stored.get("public_key") != key:
        return f"seq {n}: signed by another key ({str(stored.get('public_key'))[:16]}...) than the earlier signatures ({key[:16]}...)"
    if not check_signature(str(stored.get("public_key")), head_message(session_id, n - 1, prev), str(stored.get("signature"))):
        return f"seq {n}: the signature does not verify: events up to seq {n - 1} were altered after they were signed"
    return None


INTACT, CUT_OFF, DAMAGED = "intact", "cut off", "damaged"


@dataclass
class Verdict:
    """What ``check_session`` found. ``n``: events intact from seq 0; ``problem``: the
    first damage, or None; ``end``: where the file ended; ``ended``: a ``SessionEnded``
    was read; ``public_key``: the key that signed the recording (None: unsigned);
    ``signed_through``: the last seq a recording signature covers (-1: none);
    ``recoveries``: (seq, key or None) of each ``SessionRecovered`` record in the chain and
    the key that signed it (a copy made by ``recover``; unsigned metadata never decides
    it); ``kinds``: each event's kind by seq.

    What a signature covers is decided by the chain alone: a recording signature covers
    every event up to the head it signs; a recovery signature covers its recovery record
    only (it vouches for the copy, not for the unsigned events it found). Every other
    event is *unsigned* (``unsigned``, ``first_unsigned``), in every verdict."""

    n: int
    problem: str | None
    end: FileEnd | None
    ended: bool = False
    public_key: str | None = None
    signed_through: int = -1
    n_signatures: int = 0
    legacy_schemas: int = 0  # messages checked under the rule-2 reading of schemas that predate it (lfdlog.schemas)
    recoveries: list[tuple[int, str | None]] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)

    @property
    def recovered(self) -> bool:
        return bool(self.recoveries)

    def covered(self, seq: int, keys: Iterable[str] | None = None) -> bool:
        """Whether event ``seq`` is covered by a signature of one of ``keys`` (hex; None:
        any key). A ``ChainSigned`` event is itself a signature: always covered."""
        accept = None if keys is None else {k.lower() for k in keys}
        if self.kinds[seq] == "ChainSigned":
            return True
        if self.kinds[seq] == "SessionRecovered":
            key = dict(self.recoveries).get(seq)
            return key is not None and (accept is None or key in accept)
        return seq <= self.signed_through and self.public_key is not None and (accept is None or self.public_key in accept)

    def unsigned(self, keys: Iterable[str] | None = None) -> list[int]:
        """The seqs of the events no signature of ``keys`` (None: any key) covers."""
        keys = None if keys is None else list(keys)
        return [s for s in range(len(self.kinds)) if not self.covered(s, keys)]

    def first_unsigned(self, keys: Iterable[str] | None = None) -> str | None:
        """The first event no signature of ``keys`` covers, as ``seq N (Kind)``, or None."""
        left = self.unsigned(keys)
        return None if not left else f"seq {left[0]} ({self.kinds[left[0]]})"

    def _tail(self) -> list[int]:
        """A signed recording's events after its last signature (recovery records and
        signatures aside): what a recovered copy or an extension holds unsigned."""
        if self.public_key is None:
            return []
        return [s for s in range(self.signed_through + 1, len(self.kinds)) if self.kinds[s] not in ("ChainSigned", "SessionRecovered")]

    @property
    def status(self) -> str:
        """``intact`` (complete and consistent), ``cut off`` (consistent but ends early:
        no footer, no ``SessionEnded``, or a signed session's last events unsigned) or ``damaged``."""
        if self.problem is not None:
            return DAMAGED
        if self.end is None or not self.end.complete or not self.ended:
            return CUT_OFF
        if self._tail():
            return CUT_OFF  # only a recovered copy gets here (see check_session)
        return INTACT

    def signed_by(self, key: str) -> bool:
        """Whether every event up to ``signed_through`` was signed by ``key`` (hex)."""
        return self.problem is None and self.public_key is not None and self.public_key == key.lower()

    def describe_signature(self) -> str:
        out = "unsigned"
        if self.public_key is not None:
            tail = self._tail()
            out = (f"signed by ed25519 key {self.public_key} ({self.n_signatures} signatures, through seq {self.signed_through}"
                   + (f"; the {len(tail)} events from seq {tail[0]} on are NOT signed)" if tail else ")"))
        for seq, key in self.recoveries:
            out += (f"; recovered (SessionRecovered at seq {seq}, " + (f"signed by key {key})" if key else "an UNSIGNED record: anyone could have written it)"))
        return out

    def _schema_note(self) -> str:
        if not self.legacy_schemas:
            return ""
        return (f" ({self.legacy_schemas} messages valid under their schema read the canonical-rule-2 way: "
                "this file's schemas predate the decimal-string integers)")

    def describe(self) -> str:
        """One line: the status, with why, and the signature."""
        if self.problem is not None:
            return f"DAMAGED at {self.problem}; {self.n} events intact before it"
        span = f"{self.n} events, seq 0..{self.n - 1}"
        if self.status == INTACT:
            return f"intact and complete, {span}, hash chain and schemas valid{self._schema_note()}; {self.describe_signature()}"
        if self.end is not None and not self.end.complete:
            why = self.end.describe()
        elif not self.ended:
            why = "finalized, but the session has no SessionEnded" + (" (a recovered copy)" if self.recovered else "")
        else:
            why = f"a recovered copy whose last events are not signed (from {self.first_unsigned()})"
        return f"CUT OFF but consistent: {span} valid; {why}; {self.describe_signature()}"


def check_session(path: str | Path) -> Verdict:
    """Check the whole session: seq, the hash chain, every event's model and every message
    against its channel's embedded JSON Schema (``lfdlog.schemas``); one
    ``SessionStarted`` first that matches the metadata record; nothing after
    ``SessionEnded`` but its signature; every ``ChainSigned`` signature, all by one key;
    in a finalized signed session, every event signed; nothing after the footer.

    A signed, finalized file with events after its last signature was extended after it
    was sealed (damaged), unless its chain ends with a ``SessionRecovered`` record
    (``recover`` made it from a cut-off file: cut off, its tail named unsigned). The
    unsigned MCAP metadata decides nothing.
    """
    from ..schemas import ChannelSchemas

    reader = SessionReader(path, warn=False)
    v = Verdict(0, None, None)
    schemas = ChannelSchemas()
    prev, rule = GENESIS_HASH, 1
    session_id = ""
    try:
        for item in reader.stored():
            n = v.n
            problem = _check_session(item, n, reader.metadata, v.ended, v.recovered)
            if problem is None and n == 0:
                rule = rule_of(item.stored)
                session_id = str(item.stored.get("session_id"))
                meta_rule = reader.metadata.get("canonical_rule")
                if meta_rule is not None and meta_rule != str(rule):
                    problem = f"seq 0: the metadata says canonical rule {meta_rule}, the header {rule}"
            if problem is None:
                problem = check_chain(item.stored, n, prev, rule)
            if problem is None and item.stored.get("kind") != item.kind:
                problem = f"seq {n}: a {item.stored.get('kind')} event on the {item.kind} channel"
            if problem is None:
                try:
                    decode(item.stored)
                except NewerVersionError as exc:  # written by a newer lfdlog: not damaged, unreadable here
                    raise NewerVersionError(f"{path}: seq {n}: {exc}") from None
                except ValueError as exc:
                    problem = f"seq {n}: {exc}"
            if problem is None:
                problem = schemas.problem(n, item.kind, item.stored, reader.schemas.get(item.kind), rule)
            recovery = problem is None and item.kind == "ChainSigned" and n > 0 and v.kinds[n - 1] == "SessionRecovered"
            if problem is None and item.kind == "ChainSigned":
                problem = _check_signature(item.stored, n, prev, session_id, None if recovery else v.public_key)
                if problem is None and recovery:
                    v.recoveries[-1] = (n - 1, str(item.stored["public_key"]))
                elif problem is None:
                    v.public_key, v.signed_through = str(item.stored["public_key"]), n - 1
                    v.n_signatures += 1
            if problem is not None:
                v.problem = problem
                break
            prev = item.stored["hash"]
            v.ended = v.ended or item.kind == "SessionEnded"
            v.kinds.append(item.kind)
            if item.kind == "SessionRecovered":
                v.recoveries.append((n, None))
            v.n += 1
    except (NotASessionError, NewerVersionError):
        raise
    except ValueError as exc:
        v.problem = f"seq {v.n}: unreadable ({exc})"
    v.end = reader.end
    v.legacy_schemas = schemas.legacy
    end = v.end
    if v.problem is not None:
        return v
    if end is not None and end.complete and end.reason:
        v.problem = f"after seq {v.n - 1}: {end.reason}"
    elif end is not None and not end.complete and end.offset < end.size:
        v.problem = f"seq {v.n}: unreadable, the file is damaged or cut off here ({end.describe()})"
    elif end is not None and end.complete and v._tail() and not v.recovered:
        v.problem = (f"seq {v._tail()[0]}: events after the last signature (seq {v.signed_through + 1}) in a "
                     "finalized session: the file was extended after it was sealed")
    return v


def verify(path: str | Path) -> tuple[int, str | None, FileEnd | None]:
    """``check_session`` as (number of intact events, the first problem or None, where
    the file ended). A file cut off at a record boundary has no problem but
    ``end.complete`` is false."""
    v = check_session(path)
    return v.n, v.problem, v.end
