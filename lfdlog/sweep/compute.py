"""What a worker runs: one cell in, one row (a dict of plain values) out.

``experiment_cell(cell, inputs)`` runs one trial with ``lfdlog.experiment.run_trial``,
``rescore_cell(cell, sessions_dir)`` re-scores one session with ``lfdlog.rescore``.
``build_library`` makes (or loads from the cache folder) one demo library and returns
its demos as arrays. Nothing of ours crosses the wire but plain dicts, lists, strings,
numbers and numpy arrays; the worker rebuilds its objects from them and keeps them (and
the fits they share, ``MemoAssess``) for the next cells with the same content hashes.
Each worker process keeps BLAS to one thread (``lfdlog.experiment`` says why).
"""

from __future__ import annotations

import functools
import tempfile
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from learner.demos import DemoLibrary, LibrarySettings
from learner.entropy import EntropyWeights
from learner.assessment import rule_settings
from learner.settings import GuidanceSettings, LearnerSettings

from ..errors import InvalidInputError
from .columns import settings_columns

_LIMITS: object | None = None
_MEMOS: OrderedDict[tuple, Any] = OrderedDict()
_MAX_MEMOS = 16  # (task, libraries, learner, guidance) groups kept per worker


def one_blas_thread() -> None:
    global _LIMITS
    if _LIMITS is None:
        from threadpoolctl import threadpool_limits

        _LIMITS = threadpool_limits(limits=1)


def forget() -> None:
    """Drop this process's memo of fits (a benchmark starts each run cold)."""
    _MEMOS.clear()


def build_library(task_json: dict, source: str, seed: int, cache_folder: str | None) -> list[np.ndarray]:
    """The demos of one library, from ``cache_folder`` (a ``DemoCache``) or built."""
    from learner.task import task_from_dict

    from ..demo_cache import DemoCache, load_library

    one_blas_thread()
    task = task_from_dict(task_json)
    settings = LibrarySettings(source=source, seed=seed)  # type: ignore[arg-type]
    return list(load_library(task, settings, DemoCache(cache_folder) if cache_folder else None).demos)


def _memo(cell: dict[str, Any], inputs: dict[str, Any]):
    from learner.task import task_from_dict

    from ..experiment import MemoAssess

    options = {k: cell[k] for k in ("search", "warm_at_cap", "reproduction", "bandwidth_scale", "family") if k in cell}
    learner = LearnerSettings(k_range=tuple(cell["k_range"]), k_grow=cell["k_grow"], reg=cell["reg"], **options)  # type: ignore[arg-type]
    guidance = GuidanceSettings(weights=EntropyWeights(*cell["weights"]), formula=cell["formula"],
                                normalisation=cell["normalisation"])
    names = tuple(sorted((n, lib["hash"]) for n, lib in inputs["libraries"].items()))
    key = (inputs["task_hash"], names, learner, guidance)
    memo = _MEMOS.get(key)
    if memo is None:
        task = task_from_dict(inputs["task"])
        by_hash: dict[str, DemoLibrary] = {}  # equal content is one object: run_trial reads an oracle so
        libraries = {}
        for name, lib in inputs["libraries"].items():
            if lib["hash"] not in by_hash:
                settings = LibrarySettings(source=lib["source"], seed=lib["seed"])
                by_hash[lib["hash"]] = DemoLibrary(task, settings, list(inputs["demos"][lib["hash"]]))
            libraries[name] = by_hash[lib["hash"]]
        memo = _MEMOS[key] = MemoAssess(task, libraries, learner, guidance)
        while len(_MEMOS) > _MAX_MEMOS:
            _MEMOS.popitem(last=False)
    _MEMOS.move_to_end(key)
    return memo


@functools.lru_cache(maxsize=256)
def _experiment_columns(learner: LearnerSettings, guidance: GuidanceSettings, library: LibrarySettings,
                        proxy: LibrarySettings | None) -> dict[str, Any]:
    """``settings_columns`` of a trial, kept per settings (0.3 ms a row otherwise; the
    rows share the dict's values, which nothing changes)."""
    from ..mapping import library_record

    return settings_columns(learner, guidance, library_record(library), library_record(proxy) if proxy else None)


def experiment_cell(cell: dict[str, Any], inputs: dict[str, Any]) -> dict[str, Any]:
    """One trial as a row: the cell's settings and hashes, then the trial's results."""
    from ..experiment import run_trial
    from ..learning import proxy_key

    one_blas_thread()
    if inputs["task_hash"] != cell["task_hash"]:
        raise InvalidInputError(f"cell {cell['cell_id']}: its inputs are of task {inputs['task_hash'][:12]}, "
                                f"not {cell['task_hash'][:12]}")
    memo = _memo(cell, inputs)
    t = run_trial(memo, cell["rule"], cell["source"], cell["initial_point"], cell["max_demos"], cell["seed"])
    guidance = rule_settings(cell["rule"], memo.guidance)  # what run_trial ran with

    def library(name: str) -> LibrarySettings:
        lib = inputs["libraries"][name]
        return LibrarySettings(source=lib["source"], seed=lib["seed"])

    proxy = library(proxy_key(guidance)) if guidance.rule == "lookahead" else None
    return {
        **cell,
        "family": memo.learner.family,  # a TP-GMM cell's id leaves it out (``cells.experiment_cells``)
        **_experiment_columns(memo.learner, guidance, library(cell["source"]), proxy),
        "task_name": memo.task.name,  # the task's own name (``task`` is the spec's: a name or a file)
        "n_demos": int(t.n_demos), "efficacy": float(t.efficacy), "efficiency": float(t.efficiency),
        "reached": bool(t.reached), "oracle": bool(t.oracle), "points": [int(p) for p in t.points],
        "efficacy_curve": [float(x) for x in t.efficacy_curve], "k_curve": [int(k) for k in t.k_curve],
    }


_WORKER_CODE: str | None = None


def worker_code() -> str:
    """The hash of the code this process computes cells with (``lfdlog.sweep.code``):
    every module the hash covers imported first, so what is hashed is what runs (a
    worker imports lazily; a checkout that changes under a running sweep would otherwise
    compute with newer code than it says). Once per process."""
    global _WORKER_CODE
    if _WORKER_CODE is None:
        import importlib

        from .code import code_hash, import_closure

        for name in sorted(import_closure()):
            importlib.import_module(name)
        _WORKER_CODE = code_hash()
    return _WORKER_CODE


def run_cells(kind: str, cells: list[dict[str, Any]], context: Any, code: str | None = None) -> list[dict[str, Any]]:
    """A small group of cells in one task (one Dask task costs milliseconds; a tiny cell
    not many more): each cell's row, or ``{"cell_id", "error"}`` for a cell that failed,
    so one bad cell loses no other row. ``context``: the experiment group's inputs, or
    the re-scoring's sessions folder. ``code``: the sweep folder's code hash; a worker
    that runs other code (another checkout on another machine) computes nothing."""
    if code is not None and (mine := worker_code()) != code:
        return [{"cell_id": c["cell_id"], "error": f"this worker runs other code (hash {mine[:16]}..., the sweep's {code[:16]}...): "
                 "start the workers from the same version as the client"} for c in cells]
    one = experiment_cell if kind == "experiment" else rescore_cell
    out = []
    for cell in cells:
        try:
            out.append(one(cell, context))
        except Exception as exc:  # noqa: BLE001 - said per cell, as text, to the client
            out.append({"cell_id": cell["cell_id"], "error": f"{type(exc).__name__}: {exc}"})
    return out


def _changes(cell: dict[str, Any]) -> dict[str, Any]:
    """rescore's keyword arguments for a cell (None: keep the session's)."""
    learner = {k: (tuple(cell[k]) if k == "k_range" else cell[k]) for k in ("k_range", "k_grow", "reg", "family") if cell.get(k) is not None}
    return {
        "weights": tuple(cell["weights"]) if cell.get("weights") is not None else None,
        "formula": cell.get("formula"), "rule": cell.get("rule"), "learner": learner or None,
        "guidance": {"normalisation": cell["normalisation"]} if cell.get("normalisation") is not None else None,
    }


def rescore_cell(cell: dict[str, Any], sessions_dir: str | None) -> dict[str, Any]:
    """One re-scored session as a row. With ``sessions_dir`` the new session is kept
    there (``<source stem>.<cell id>.mcap``); a file of that name left by an interrupted
    run is kept if its derived events are the ones this cell computes, else refused."""
    from ..learning import proxy_settings
    from ..mapping import guidance_settings, learner_settings, library_record
    from ..rescore import audit, rescore
    from ..store.file_format import file_sha256
    from ..store.reader import SessionReader

    one_blas_thread()
    src = Path(cell["path"])
    if not src.is_file():
        raise InvalidInputError(f"cell {cell['cell_id']}: {src} is not there on this worker (a re-scoring sweep reads "
                                "sessions by path: the study must be on storage every worker shares)")
    if file_sha256(src) != cell["source_sha256"]:
        raise InvalidInputError(f"cell {cell['cell_id']}: {src} is not the file the sweep hashed "
                                f"({cell['source_sha256'][:12]}): it changed, or this worker sees another copy")
    sid = "rs-" + cell["cell_id"][:24]
    kept = ""
    with tempfile.TemporaryDirectory(prefix="lfdlog-sweep-") as tmp:
        dst = Path(tmp) / "rescored.mcap"
        existing = None
        if sessions_dir is not None:
            kept = f"{src.stem}.{cell['cell_id'][:16]}.mcap"
            target = Path(sessions_dir) / kept
            if target.exists():
                existing = target
            else:
                dst = target
        summary = rescore(src, dst, session_id=sid, **_changes(cell))
        if existing is not None:
            problems = audit(existing, dst)
            if problems:
                raise InvalidInputError(f"{existing} exists and is not this cell's re-scoring ({problems[0]}): "
                                        "left it alone; move it away to re-run the cell")
        header = next(iter(SessionReader(src, warn=False).events()))
        ran = next(iter(SessionReader(dst, warn=False).events()))  # the new header: the settings the re-scoring ran with
    guidance = guidance_settings(ran.guidance)
    proxy = library_record(proxy_settings(guidance, ran.seed)) if guidance.rule == "lookahead" else None
    before, after = summary.efficacy_before, summary.efficacy_after
    n = summary.n_demos
    eff = lambda xs: (xs[-1] / n if xs and n else None)  # noqa: E731
    return {
        **{k: v for k, v in cell.items() if k != "path"},
        "family": cell.get("family"),  # the axis (None: as recorded; a cell's id leaves it out then)
        **settings_columns(learner_settings(ran.learner), guidance, ran.demo_source, proxy),
        "task_name": str(ran.task.get("name", "")), "session_seed": int(ran.seed),
        "simulated": "SIMULATED" in header.notes,  # lfdlog.study labels a simulated participant's sessions so
        "n_demos": n, "n_updates": len(after), "new_session": sid, "session_file": kept,
        "suggestions_before": summary.suggestions_before, "suggestions_after": summary.suggestions_after,
        "changed_suggestions": len(summary.changed_suggestions),
        "efficacy_before": before[-1] if before else None, "efficacy_after": after[-1] if after else None,
        "efficiency_before": eff(before), "efficiency_after": eff(after),
        "efficacy_curve_before": [float(x) for x in before], "efficacy_curve_after": [float(x) for x in after],
    }
