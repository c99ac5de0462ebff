"""A sweep's folder: its spec, its results as one Parquet dataset, a DuckDB view.

::

    DIR/spec.json            the validated spec (canonical JSON); a re-run must match it
    DIR/results/part-*.parquet   rows, one file per batch of finished cells
    DIR/results/SHA256SUMS   the sha256 of each part as written (``sha256sum -c`` reads it)
    DIR/sessions/            re-scored sessions, when the spec keeps them
    DIR/sweep.duckdb         a view ``results`` over the Parquet files
    DIR/.lock                held (flock) by the one sweep writing DIR

Each part file is written beside its place under a hidden temporary name, synced and
linked in (``os.link`` never replaces a file), so a part is either whole or absent; a
killed run leaves at most a hidden temporary file, which the next run removes. Rows are
never rewritten: a re-run only adds parts for the cells that have none.

Integrity: a part's digest line is appended to ``SHA256SUMS`` (synced) before the part
is linked in, and every read (``finished`` for ``sweep run``, ``read_rows`` for
``sweep report``) checks each part against it first: a part changed in place, or one
not written by the sweep (copied in), is refused naming the part. Why a digest list and
not a digest inside each Parquet file: Parquet's own metadata would be re-written by
whoever edits the values, while the list is outside the part, and one standard tool
checks it. (It guards against accidents and edits by hand: whoever can write the folder
can also re-write the list; the study's signed manifest is where keys come in.)
"""

from __future__ import annotations

import json

import fcntl
import hashlib
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import InvalidInputError, OutputError
from ..output import make_folder, write_new_text
from .columns import fields as settings_fields

RESULTS = "results"
SPEC = "spec.json"
CODE = "code.sha256"  # the code that computed the folder's rows (lfdlog.sweep.code.code_hash)
VIEW = "sweep.duckdb"
LOCK = ".lock"
DIGESTS = "SHA256SUMS"  # in RESULTS: "<sha256>  <part name>" per line, as sha256sum writes it

_F, _I, _S, _B = pa.float64(), pa.int64(), pa.string(), pa.bool_()
_COMMON = [("cell_id", _S), ("kind", _S)]
SCHEMAS = {
    "experiment": pa.schema(_COMMON + [
        ("task", _S), ("task_name", _S), ("rule", _S), ("source", _S), ("seed", _I), ("weights", pa.list_(_F)), ("formula", _S),
        ("normalisation", _S), ("k_range", pa.list_(_I)), ("k_grow", _I), ("reg", _F), ("max_demos", _I),
        ("search", _S), ("warm_at_cap", _S), ("reproduction", _S), ("bandwidth_scale", _F), ("family", _S),
        ("initial_point", _I), ("task_hash", _S), ("library_hash", _S), ("proxy_hash", _S),
        ("n_demos", _I), ("efficacy", _F), ("efficiency", _F), ("reached", _B), ("oracle", _B),
        ("points", pa.list_(_I)), ("efficacy_curve", pa.list_(_F)), ("k_curve", pa.list_(_I)),
    ] + settings_fields()),
    "rescore": pa.schema(_COMMON + [
        ("study", _S), ("file", _S), ("participant", _S), ("group", _S), ("phase", _S), ("trial", _I),
        ("weights", pa.list_(_F)), ("formula", _S), ("normalisation", _S), ("rule", _S), ("k_range", pa.list_(_I)),
        ("k_grow", _I), ("reg", _F), ("family", _S), ("source_sha256", _S), ("simulated", _B), ("task_name", _S), ("session_seed", _I),
        ("n_demos", _I), ("n_updates", _I), ("new_session", _S), ("session_file", _S),
        ("suggestions_before", pa.list_(_I)), ("suggestions_after", pa.list_(_I)), ("changed_suggestions", _I),
        ("efficacy_before", _F), ("efficacy_after", _F), ("efficiency_before", _F), ("efficiency_after", _F),
        ("efficacy_curve_before", pa.list_(_F)), ("efficacy_curve_after", pa.list_(_F)),
    ] + settings_fields()),
}


class SweepFolder:
    """The folder of one sweep; ``lock()`` before writing."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.results = self.path / RESULTS
        self._lock_fh: Any = None
        self._n = 0

    def lock(self) -> None:
        """Take the folder's lock, or refuse: another sweep is writing here."""
        make_folder(self.results, "the sweep's results folder")
        fh = open(self.path / LOCK, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            raise InvalidInputError(f"{self.path}: another sweep is writing this folder; wait for it or choose another --out") from None
        self._lock_fh = fh
        for stale in self.results.glob(".part-*"):  # a killed run's half-written part: never part of the results
            stale.unlink()

    def unlock(self) -> None:
        if self._lock_fh is not None:
            self._lock_fh.close()
            self._lock_fh = None

    def check_spec(self, canonical: str, record: bool = True) -> bool:
        """Record the spec on the first run (True); a later run must bring the same spec
        (False). ``record=False`` only compares (before a cluster starts: a run that
        fails to start leaves no record)."""
        target = self.path / SPEC
        if target.exists():
            held = target.read_text(encoding="utf-8")
            if held != canonical:
                empty = "" if self.parts() else (f"; it holds no rows yet (its first run computed no cell), so removing it "
                                                 f"(rm -r {self.path}) loses nothing")
                raise InvalidInputError(f"{self.path} holds a sweep of another spec ({target}{_spec_difference(held, canonical)}): "
                                        f"a sweep folder keeps one spec; choose a new --out, or run the spec it was made with{empty}")
            return False
        if not record:
            return False
        write_new_text(target, canonical)  # a racing first run: refused, its record left alone
        return True

    def check_code(self, code: str, record: bool = True) -> None:
        """Record the code's hash on the first run; a later run must be the same code.
        Rows of two code versions in one folder would read as one sweep."""
        target = self.path / CODE
        if target.exists():
            recorded = target.read_text(encoding="utf-8").strip()
            if recorded != code:
                raise InvalidInputError(
                    f"{self.path} holds rows computed by other code (the modules that compute cells, lfdlog.sweep.code: recorded "
                    f"{recorded[:16]}..., this is {code[:16]}...): a sweep folder keeps the rows of one code version; choose a new "
                    "--out to run it with this code")
            return
        if self.parts():
            raise InvalidInputError(f"{self.path} holds rows but no record of the code that computed them ({CODE}): choose a new --out")
        if not record:
            return
        write_new_text(target, code + "\n")

    def parts(self) -> list[Path]:
        return sorted(self.results.glob("part-*.parquet"))

    def finished(self) -> set[str]:
        """The ids of the cells that have a row (each in one part only); every part
        checked against its digest first (``check_digests``)."""
        parts = self.parts()
        where = _cell_parts(parts)
        check_digests(self, parts)
        return set(where)

    def write(self, kind: str, rows: Sequence[dict[str, Any]]) -> Path:
        """A new part file with ``rows``, whole or not at all."""
        table = pa.Table.from_pylist(list(rows), schema=SCHEMAS[kind])
        self._n += 1
        name = f"part-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{os.getpid()}-{self._n:06d}.parquet"
        target = self.results / name
        tmp = self.results / f".{name}.tmp"
        try:
            pq.write_table(table, tmp)
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
            fd = os.open(self.results / DIGESTS, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            try:  # listed before it is linked in: no part is ever there without its digest
                os.write(fd, f"{_sha256(tmp)}  {name}\n".encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            os.link(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)
        return target

    def view(self) -> Path | None:
        """``DIR/sweep.duckdb`` with the view ``results`` over the parts (made once; None
        while there are no parts)."""
        import duckdb

        target = self.path / VIEW
        if target.exists() or not self.parts():
            return target if target.exists() else None
        tmp = self.path / f".{VIEW}.{os.getpid()}"
        wal = tmp.with_name(tmp.name + ".wal")  # DuckDB's log beside it: never left behind
        glob = str((self.results / "part-*.parquet").resolve()).replace("'", "''")
        try:
            with duckdb.connect(str(tmp)) as con:
                con.execute(f"CREATE VIEW results AS SELECT * FROM read_parquet('{glob}', union_by_name = true)")
                con.execute("CHECKPOINT")  # into the file now: on a full disk this fails, not a silent close()
            if wal.exists():
                raise OutputError(f"could not write {target}: DuckDB left the view in its log, not the file (a full disk?)")
            try:
                os.link(tmp, target)
            except FileExistsError:
                pass  # another run made it: the same view
        except (duckdb.IOException, duckdb.TransactionException, duckdb.FatalException) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise OutputError(f"could not write {target}: {first}; the rows are kept (results/): free some space and run "
                              "the sweep again to make the view") from None
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise
            raise OutputError(f"could not write {target}: {exc.strerror or exc}; the rows are kept (results/): free some "
                              "space and run the sweep again to make the view") from None
        finally:
            tmp.unlink(missing_ok=True)
            wal.unlink(missing_ok=True)
        return target


def _sha256(path: Path) -> str:
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def digests(folder: SweepFolder) -> dict[str, str] | None:
    """Each listed part's sha256 as written (None: the folder has no digest list)."""
    path = folder.results / DIGESTS
    if not path.exists():
        return None
    out = {}
    for line in path.read_text(encoding="ascii", errors="replace").splitlines():
        digest, _, name = line.partition("  ")
        if name:
            out[name] = digest
    return out


def check_digests(folder: SweepFolder, parts: Sequence[Path]) -> list[str]:
    """``InvalidInputError`` naming a part that is not as it was written (changed in
    place) or was not written by the sweep; returns the listed parts that are gone."""
    listed = digests(folder)
    if listed is None:
        if parts:
            raise InvalidInputError(f"{folder.path} holds {len(parts)} part(s) but no digests ({RESULTS}/{DIGESTS}): its rows cannot "
                                    "be checked (removed, or a sweep from before lfdlog kept them); run the sweep into a new --out")
        return []
    for p in parts:
        if p.name not in listed:
            raise InvalidInputError(f"{p} is not listed in {RESULTS}/{DIGESTS}: the sweep did not write it (copied or added by hand); "
                                    "move it out of the folder")
        actual = _sha256(p)
        if actual != listed[p.name]:
            raise InvalidInputError(f"{p} was changed after it was written: its sha256 {actual[:16]}... is not the {listed[p.name][:16]}... "
                                    f"{RESULTS}/{DIGESTS} recorded; its rows cannot be trusted: move it out of the folder (a re-run "
                                    "computes its cells again)")
    present = {p.name for p in parts}
    return sorted(n for n in listed if n not in present)


def _read_part(p: Path, columns: list[str] | None = None) -> pa.Table:
    try:
        if "cell_id" not in pq.read_schema(p).names:
            raise InvalidInputError(f"{p} has no cell_id column: it is not a part of a sweep; move it out of the folder")
        return pq.read_table(p, columns=columns)
    except (pa.ArrowInvalid, OSError, KeyError) as exc:
        raise InvalidInputError(f"{p} is not a readable Parquet part ({type(exc).__name__}: {exc}): it is not a part this tool "
                                "wrote whole; move it out of the folder") from None


def _cell_parts(parts: Sequence[Path]) -> dict[str, Path]:
    """Each finished cell's part; ``InvalidInputError`` if a cell has rows in two parts
    (a part copied or written twice: one sweep would count its trials twice)."""
    where: dict[str, Path] = {}
    for p in parts:
        for cid in _read_part(p, ["cell_id"]).column("cell_id").to_pylist():
            if cid in where:
                raise InvalidInputError(f"cell {cid} has rows in {where[cid].name} and {p.name}: a part was copied or written twice; "
                                        "move one of them out of the folder")
            where[cid] = p
    return where


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """Every row of a sweep folder, sorted by cell id (each cell once)."""
    folder = SweepFolder(path)
    parts = folder.parts()
    if not parts:
        raise InvalidInputError(f"{path}: no results (no {RESULTS}/part-*.parquet): run the sweep first")
    _cell_parts(parts)
    gone = check_digests(folder, parts)
    if gone:
        import sys

        print(f"warning: {path}: {len(gone)} part(s) listed in {RESULTS}/{DIGESTS} are gone ({', '.join(gone[:3])}"
              f"{' ...' if len(gone) > 3 else ''}): their cells are not in these rows (a re-run computes them again)", file=sys.stderr)
    rows = [r for p in parts for r in _read_part(p).to_pylist()]
    return sorted(rows, key=lambda r: r["cell_id"])


def _spec_difference(held: str, new: str) -> str:
    """How two canonical specs differ, for the refusal: the axes one has and the other
    lacks (an axis an earlier lfdlog did not have, as this one reads the same file) or
    holds other values of; "" when they cannot be read."""
    try:
        a, b = json.loads(held), json.loads(new)
    except ValueError:
        return ""
    axes_a, axes_b = a.get("axes", {}), b.get("axes", {})
    new_axes = sorted(set(axes_b) - set(axes_a))
    parts = [f"this lfdlog reads the spec with axes the folder's record lacks ({', '.join(f'{k} {axes_b[k]}' for k in new_axes)}): "
             "it was made by an earlier lfdlog"] if new_axes else []
    other = sorted(k for k in set(axes_a) & set(axes_b) if axes_a[k] != axes_b[k])
    other += sorted(k for k in ("kind", "points", "study", "phases", "write_sessions") if a.get(k) != b.get(k))
    if other:
        parts.append("it differs in " + ", ".join(other))
    gone = sorted(set(axes_a) - set(axes_b))
    if gone:
        parts.append("the record has axes this lfdlog does not know (" + ", ".join(gone) + ")")
    return "; " + "; ".join(parts) if parts else ""
