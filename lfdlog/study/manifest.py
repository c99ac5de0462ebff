"""The study manifest: what a study folder holds, bound to its plan and signed like a session.

``manifest.jsonl`` beside ``plan.toml`` is an append-only, hash-chained log, one
canonical JSON object (RFC 8785, ``lfdlog.jcs``) per line:

* seq 0, ``StudyOpened``: the plan as parsed (``plan``), its canonical hash
  (``plan_sha256``), a random ``run`` nonce and the study's ``identity``,
  ``sha256(jcs({"plan_sha256": ..., "run": ...}))``. Every session and answer header of
  the study names the identity (``SessionStarted.study_identity``), so a session of a
  second run of the same plan, or of another study, is told apart by its header alone.
* ``FileAdded``: a file of ``sessions/`` as it ended (``name``, ``sha256``, ``size``,
  ``session_id``; ``how``: ``recorded``, ``resumed`` (found ended on a resume, the
  run having stopped before it was listed) or ``adopted`` (recorded before the folder
  had a manifest)).
* ``KeyChanged``: the signing key changed for a resume (``--change-key``): ``from_key``,
  ``to_key``.

Each entry holds ``seq`` (gap-free from 0), ``prev_hash`` (the previous entry's hash,
``GENESIS_HASH`` first), ``public_key`` (the key in force, or null: unsigned), ``hash`` =
sha256 of the canonical entry without ``hash`` and ``signature``, and ``signature``: the
ed25519 signature by ``public_key`` of ``CONTEXT + "<identity>\\n<seq>\\n<hash>"`` (null
when unsigned). A signature thus covers the entry and, through the chain, every entry
before it. Why JSON lines and not an MCAP log: a line is appended in place (one write,
never rewriting what is there, any language reads it), while a finished MCAP file cannot
be appended to, and a study is written by several processes over days (``study run``,
its resumes, ``study answer``).

An unsigned study's manifest only guards against accidents: anyone can re-write it.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import secrets
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InvalidInputError
from ..events import GENESIS_HASH
from ..jcs import jcs
from ..signing import HostKey, check_signature

MANIFEST_FILE = "manifest.jsonl"
CONTEXT = b"lfdlog study manifest v1\n"
MAX_LINE = 1 << 20  # a plan of 200 participants is ~20 kB: a longer line is no entry of ours


def plan_data(text: str) -> dict[str, Any]:
    """The plan's TOML as plain data (what its canonical hash covers: comments and
    layout do not count, every key and value does)."""
    return tomllib.loads(text)


def plan_sha256(data: dict[str, Any]) -> str:
    return hashlib.sha256(jcs(data)).hexdigest()


def identity_of(plan_hash: str, run: str) -> str:
    return hashlib.sha256(jcs({"plan_sha256": plan_hash, "run": run})).hexdigest()


def entry_message(identity: str, seq: int, entry_hash: str) -> bytes:
    """The bytes an entry's signature covers."""
    return CONTEXT + f"{identity}\n{seq}\n{entry_hash}".encode("ascii")


def _hash(entry: dict[str, Any]) -> str:
    body = {k: v for k, v in entry.items() if k not in ("hash", "signature")}
    return hashlib.sha256(jcs(body)).hexdigest()


@dataclass
class Manifest:
    """A read manifest: its entries in order, what is wrong with it (``problems``),
    and what they say (the identity, the recorded plan, the files, the keys)."""

    path: Path
    entries: list[dict[str, Any]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def opened(self) -> dict[str, Any] | None:
        return self.entries[0] if self.entries and self.entries[0].get("kind") == "StudyOpened" else None

    @property
    def identity(self) -> str | None:
        return None if self.opened is None else self.opened.get("identity")

    @property
    def key(self) -> str | None:
        """The key in force (the last entry's)."""
        return self.entries[-1].get("public_key") if self.entries else None

    @property
    def keys(self) -> list[str | None]:
        """Every key the study was signed with, in order (None: unsigned)."""
        return list(dict.fromkeys(e.get("public_key") for e in self.entries))

    def files(self) -> dict[str, dict[str, Any]]:
        """The latest ``FileAdded`` entry of each name."""
        return {e["name"]: e for e in self.entries if e.get("kind") == "FileAdded" and isinstance(e.get("name"), str)}


def read_manifest(study: str | Path) -> Manifest | None:
    """The manifest of the study folder ``study`` (None: it has none), with every entry
    checked: canonical form, seq, chain, hash and signature."""
    path = Path(study) / MANIFEST_FILE
    if not path.exists() and not path.is_symlink():
        return None
    m = Manifest(path)
    if not path.is_file():
        m.problems.append(f"{MANIFEST_FILE} is not a regular file")
        return m
    with open(path, "rb") as fh:
        data = fh.read(64 * MAX_LINE + 1)
    if len(data) > 64 * MAX_LINE:
        m.problems.append(f"{MANIFEST_FILE} is larger than {64 * MAX_LINE} bytes: not a manifest of ours")
        return m
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        m.problems.append(f"{MANIFEST_FILE} line {len(lines)}: cut off (no end of line: a run was killed while it appended)")
        lines.pop()
    prev, identity = GENESIS_HASH, None
    for n, line in enumerate(lines):
        where = f"{MANIFEST_FILE} line {n + 1}"
        try:
            entry = json.loads(line)
        except (ValueError, UnicodeDecodeError):
            m.problems.append(f"{where}: not JSON: the manifest was damaged here")
            break
        if not isinstance(entry, dict) or jcs(entry) != line:
            m.problems.append(f"{where}: not in canonical form: the manifest was edited here")
            break
        problem = None
        if entry.get("seq") != n:
            problem = f"seq {entry.get('seq')!r}, expected {n}: an entry was removed or inserted"
        elif entry.get("prev_hash") != prev:
            problem = "its prev_hash is not the previous entry's hash: an entry was removed, inserted or edited"
        elif entry.get("hash") != _hash(entry):
            problem = "its hash does not match its content: the entry was edited"
        elif n == 0 and entry.get("kind") != "StudyOpened":
            problem = f"the first entry is {entry.get('kind')!r}, not StudyOpened"
        elif n == 0 and entry.get("identity") != identity_of(str(entry.get("plan_sha256")), str(entry.get("run"))):
            problem = "the study identity does not follow from the plan hash and run"
        elif n == 0 and entry.get("plan_sha256") != plan_sha256(entry.get("plan") if isinstance(entry.get("plan"), dict) else {}):
            problem = "the recorded plan does not match its recorded hash"
        elif n > 0 and entry.get("kind") == "StudyOpened":
            problem = "a second StudyOpened"
        if problem is None:
            identity = identity if n else entry.get("identity")
            key, sig = entry.get("public_key"), entry.get("signature")
            if key is None and sig is not None or key is not None and sig is None:
                problem = "a signature without a key, or a key without a signature"
            elif key is not None and not check_signature(str(key), entry_message(str(identity), n, entry["hash"]), str(sig)):
                problem = f"the signature does not verify (key {str(key)[:16]}...): the manifest was altered up to here"
            elif n > 0 and key != m.entries[-1].get("public_key") and entry.get("kind") != "KeyChanged":
                problem = "signed by another key than the entry before it, with no KeyChanged entry"
            elif entry.get("kind") == "KeyChanged" and (entry.get("from_key") != m.entries[-1].get("public_key") or entry.get("to_key") != key):
                problem = "a KeyChanged entry that does not name the keys before and after it"
        if problem is not None:
            m.problems.append(f"{where}: {problem}")
            break
        m.entries.append(entry)
        prev = entry["hash"]
    return m


def _append(path: Path, fields: dict[str, Any], signer: HostKey | None, identity: str | None = None) -> dict[str, Any]:
    """Append one entry (the file locked meanwhile: ``study answer`` may run beside a run)."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        m = read_manifest(path.parent)
        assert m is not None
        if m.problems:
            raise InvalidInputError(f"{path}: {m.problems[0]}; nothing was appended (restore the manifest, or run 'lfdlog study verify')")
        seq = len(m.entries)
        identity = identity or m.identity
        entry = {**fields, "seq": seq, "prev_hash": m.entries[-1]["hash"] if m.entries else GENESIS_HASH, "time_ns": time.time_ns(),
                 "public_key": None if signer is None else signer.public_key}
        entry["hash"] = _hash(entry)
        entry["signature"] = None if signer is None else signer.sign(entry_message(str(identity), seq, entry["hash"]))
        os.write(fd, jcs(entry) + b"\n")  # one write: a line is whole, or (killed) cut off and named
        os.fsync(fd)
        return entry
    finally:
        os.close(fd)


def open_manifest(study: str | Path, plan_text: str, signer: HostKey | None, *, change_key: bool = False) -> Manifest:
    """The study's manifest, begun (``StudyOpened``) when the folder has none; on a
    resume, the plan must be the one it opened with and the key the one in force, unless
    ``change_key`` (then a ``KeyChanged`` entry records it)."""
    folder = Path(study)
    path = folder / MANIFEST_FILE
    m = read_manifest(folder)
    data = plan_data(plan_text)
    if m is None:
        run = secrets.token_hex(16)
        p = plan_sha256(data)
        _append(path, {"kind": "StudyOpened", "study_id": data.get("study_id"), "plan": data, "plan_sha256": p, "run": run,
                       "identity": identity_of(p, run)}, signer, identity_of(p, run))
        m = read_manifest(folder)
        assert m is not None
        return m
    if m.problems:
        raise InvalidInputError(f"{path}: {m.problems[0]}: the study cannot go on until the manifest is restored")
    opened = m.opened
    assert opened is not None
    if opened["plan_sha256"] != plan_sha256(data):
        raise InvalidInputError(f"{folder / 'plan.toml'} is not the plan this study opened with ({path} records another): "
                                "a study folder keeps one plan")
    mine = None if signer is None else signer.public_key
    if mine != m.key:
        def name(k: str | None) -> str:
            return "unsigned" if k is None else f"key {k}"
        if not change_key:
            raise InvalidInputError(f"{folder} was signed with {name(m.key)}, this run with {name(mine)}: give the study's key, "
                                    "or --change-key to sign from here on with this one (the manifest records the change)")
        _append(path, {"kind": "KeyChanged", "from_key": m.key, "to_key": mine}, signer)
        m = read_manifest(folder)
        assert m is not None
    return m


def check_key(study: str | Path, signer: HostKey | None, change_key: bool = False) -> None:
    """Refuse (``InvalidInputError``) a signer other than the study's key in force,
    unless ``change_key`` (recorded). A folder without a manifest passes."""
    m = read_manifest(study)
    if m is None:
        return
    text = (Path(study) / "plan.toml").read_text(encoding="utf-8")
    open_manifest(study, text, signer, change_key=change_key)


def add_file(study: str | Path, path: Path, session_id: str, signer: HostKey | None, how: str = "recorded") -> dict[str, Any]:
    """Append ``FileAdded`` for the file ``path`` of ``sessions/`` as it is now."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return _append(Path(study) / MANIFEST_FILE, {"kind": "FileAdded", "name": path.name, "sha256": h.hexdigest(),
                                                 "size": path.stat().st_size, "session_id": session_id, "how": how}, signer)
