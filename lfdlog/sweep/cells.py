"""A sweep's cells: the spec's axes expanded, each cell named by a hash of its settings
and the content hashes of its inputs.

A cell is a plain dict (strings, numbers, lists): its settings (one value per axis,
the initial point or the source session), its inputs' hashes (``task_hash``,
``library_hash``, ``proxy_hash``; ``source_sha256``) and ``cell_id``, the first 32 hex
digits of the sha256 of all that in canonical JSON. A cell is a pure function of what
names it, so a finished cell (its row on disk with the same id) never needs computing
again, and a changed input changes the id.

Granularity: an experiment cell is one trial (task x rule x source x seed x settings x
initial point), a re-scoring cell one session under one setting. A trial is the unit
with a row of its own and the unit of resumption; trials that share fits share them
through a per-worker memo (``compute``), which is a cache of a pure function, so the
grouping of cells onto workers never changes a row. A Dask task carries up to 16 cells
of one (task, seed) group (``run.chunk_size``): a task costs milliseconds to schedule,
a tiny cell not many more.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learner.demos import LibrarySettings
from learner.trials import initial_points
from learner.assessment import rule_settings
from learner.settings import GuidanceSettings
from learner.task import TaskSpec

from ..learning import proxy_key, proxy_settings
from .spec import EXPERIMENT_DEFAULTS, LEARNER_OPTION_AXES, SweepSpec

CELL_VERSION = 2  # bump when a cell's computation or its row changes meaning (2: the settings columns)


def digest(value: Any) -> str:
    """sha256 hex of ``value`` in canonical JSON (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def task_hash(task: TaskSpec) -> str:
    return digest(task.model_dump(mode="json"))


def library_hash(demos: Iterable[np.ndarray]) -> str:
    """sha256 over every demo's shape and float64 bytes, in grid order: the library's content."""
    h = hashlib.sha256()
    for d in demos:
        a = np.ascontiguousarray(d, dtype="<f8")
        h.update(json.dumps(list(a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def cell_id(cell: dict[str, Any]) -> str:
    return digest({"v": CELL_VERSION, **cell})[:32]


# ---------------------------------------------------------------------- experiment


def library_needs(spec: SweepSpec, seed: int) -> dict[str, LibrarySettings]:
    """The demo libraries a (task, seed) group needs, by the name a trial looks them up
    under: one per source, one per lookahead rule's proxy (as ``libraries_for``)."""
    out = {s: LibrarySettings(source=s, seed=seed) for s in spec.axes["source"]}  # type: ignore[arg-type]
    for label in spec.axes["rule"]:
        g = rule_settings(label, GuidanceSettings())
        if g.rule == "lookahead":
            out[proxy_key(g)] = proxy_settings(g, seed)
    return out


@dataclass(frozen=True)
class TaskInput:
    name: str  # as the spec names it (a built-in name or a file path)
    task: TaskSpec
    hash: str


def experiment_cells(spec: SweepSpec, tasks: list[TaskInput], hashes: dict[tuple[str, str, int], str]) -> list[dict[str, Any]]:
    """Every trial of the sweep; ``hashes[(task name, library name, seed)]`` is each
    needed library's content hash."""
    a = spec.axes
    out = []
    names = ("weights", "formula", "normalisation", "k_range", "k_grow", "reg", "max_demos", *LEARNER_OPTION_AXES)
    # An axis a spec leaves out is its default (a spec parsed before the axis existed has none).
    others = [a.get(k, EXPERIMENT_DEFAULTS.get(k)) for k in names]
    for t in tasks:
        points = initial_points(t.task, spec.points)
        for seed, source, rule in itertools.product(a["seed"], a["source"], a["rule"]):
            g = rule_settings(rule, GuidanceSettings())
            proxy = hashes[(t.name, proxy_key(g), seed)] if g.rule == "lookahead" else ""
            for values, p in itertools.product(itertools.product(*others), points):
                cell = {
                    "kind": "experiment", "task": t.name, "rule": rule, "source": source, "seed": seed,
                    **dict(zip(names, values)), "initial_point": p,
                    "task_hash": t.hash, "library_hash": hashes[(t.name, source, seed)], "proxy_hash": proxy,
                }
                if cell.get("family") == "tpgmm":
                    # The paper's learner: the cell keeps the id it had before the family axis existed.
                    del cell["family"]
                cell["cell_id"] = cell_id(cell)
                out.append(cell)
    return out


# ---------------------------------------------------------------------- re-scoring


@dataclass(frozen=True)
class SourceSession:
    path: Path
    participant: str
    group: str
    phase: str
    trial: int
    sha256: str


def study_sessions(spec: SweepSpec) -> tuple[str, list[SourceSession]]:
    """The study's id and its teaching sessions (not questionnaires) in the spec's phases."""
    from ..store.file_format import file_sha256
    from ..study.plan import SESSIONS_DIR, load_plan, parse_name

    assert spec.study is not None
    plan = load_plan(spec.study)
    groups = {p.id: p.group for p in plan.participants}
    out = []
    for path in sorted((spec.study / SESSIONS_DIR).glob("*.mcap")):
        name = parse_name(path.name)
        if name is None or not name[2].isdigit() or name[1] not in spec.phases or name[0] not in groups:
            continue
        out.append(SourceSession(path, name[0], groups[name[0]], name[1], int(name[2]), file_sha256(path)))
    return plan.study_id, out


def rescore_cells(spec: SweepSpec, study_id: str, sessions: list[SourceSession]) -> list[dict[str, Any]]:
    a = spec.axes
    out = []
    for s in sessions:
        for values in itertools.product(*(a[k] for k in a)):
            cell = {"kind": "rescore", "study": study_id, "file": s.path.name, "participant": s.participant, "group": s.group,
                    "phase": s.phase, "trial": s.trial, **dict(zip(a, values)), "source_sha256": s.sha256}
            if cell.get("family", "") is None:
                # The session's own learner (the axis left out): the cell keeps the id it had before the axis existed.
                del cell["family"]
            cell["cell_id"] = cell_id(cell)
            cell["path"] = str(s.path)  # where a worker reads it; not part of the id (the content is)
            out.append(cell)
    return out


def checked_size(spec: SweepSpec) -> int:
    """``count_cells``, refused beyond ``spec.MAX_CELLS`` (the spec checks the settings;
    the initial points or sessions multiply them)."""
    from ..errors import InvalidInputError
    from .spec import MAX_CELLS

    n = count_cells(spec)
    if n > MAX_CELLS:
        raise InvalidInputError(f"{spec.source}: the spec makes {n} cells ({spec.n_settings()} settings x initial points or "
                                f"sessions), more than {MAX_CELLS}: split the sweep")
    return n


def count_cells(spec: SweepSpec) -> int:
    """How many cells the spec makes, without making any input (a dry run)."""
    from learner.tasks import TASKS

    from ..task_files import task_by_name

    if spec.kind == "rescore":
        return len(study_sessions(spec)[1]) * spec.n_settings()
    per_task = spec.n_settings() // len(spec.axes["task"])
    return sum(len(initial_points(task_by_name(n if n in TASKS else str(spec.base / n)), spec.points)) * per_task
               for n in spec.axes["task"])
