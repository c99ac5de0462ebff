"""Shared test helpers: where the conformance data lives, and loading it."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import numpy as np
import pytest

from learner.tpgmm import Frame

# No Zenoh session or thread outlives its test, and the run ends even if one does (issue 26).
from .leak_guard import (  # noqa: F401 - pytest finds hooks by name in this module
    pytest_configure,
    pytest_fixture_setup,
    pytest_runtest_protocol,
    pytest_runtest_teardown,
    pytest_sessionfinish,
    pytest_testnodedown,
    pytest_testnodeready,
    pytest_unconfigure,
)

TESTS = Path(__file__).resolve().parent
DATA = TESTS / "data"
# ../shared/conformance/tpgmm beside the clone (as laid out for developers and CI).
SHARED = Path(os.environ.get("LFDLOG_SHARED", TESTS.parent.parent / "shared"))
CONFORMANCE = SHARED / "conformance" / "tpgmm"


def conformance_file(name: str) -> Path:
    """The named reference file: the full shared copy if present, else the slice in tests/data."""
    for folder in (CONFORMANCE, DATA):
        path = folder / f"{name}.npz"
        if path.exists():
            return path
    pytest.skip(f"conformance file {name}.npz not found in {CONFORMANCE} or {DATA}")


def load_case(name: str) -> dict:
    """A conformance case as demos (list of (T, 3) arrays), frames (lists of Frame) and the arrays."""
    d = dict(np.load(conformance_file(name)))
    d["demos"] = [np.column_stack([d["t"], x]) for x in d["demos_x"]]
    d["frames"] = [[Frame(A, b) for A, b in zip(As, bs)] for As, bs in zip(d["frames_A"], d["frames_b"])]
    return d


# Under pytest-xdist (the README's `pytest -n 2`) the slowest files start first, so that no
# worker is left with a long one at the end while the other idles (files go to workers whole,
# in collection order: pyproject's addopts). Measured on a full run (issue: the suite's time),
# slowest first; a file not named here keeps its place after them.
SLOW_FIRST = (
    "test_study_live.py", "test_sweep.py", "test_study.py", "test_live_launch.py", "test_long_demo.py",
    "test_inputs.py", "test_arm.py", "test_bridges.py", "test_study_remote_hosts.py", "test_leak_guard.py",
    "test_headset_browser.py", "test_experiment.py", "test_study_control.py", "test_viewer_web.py",
    "test_roles_exit.py", "test_fuzz_cli.py", "test_tls.py", "test_replicates.py",
)


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    if not hasattr(config, "workerinput"):  # a run in one process keeps pytest's order
        return
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: within a file, and the rest, as collected


@pytest.fixture(scope="session")
def maze_libraries(tmp_path_factory, request):
    """The default maze's planner and expert demo libraries (built once per test run: under
    pytest-xdist into one cache folder of the run that the first worker builds and the
    others, waiting on a lock, load; the cache links each entry into place, never rewrites)."""
    from learner.demos import LibrarySettings
    from learner.task import maze_task
    from lfdlog.demo_cache import DemoCache

    if hasattr(request.config, "workerinput"):
        run = tmp_path_factory.getbasetemp().parent  # this run's, shared by its workers (popen-gwN below it)
        folder = run / "demo-cache"
        lock_path = run / "demo-cache.lock"
    else:
        folder = tmp_path_factory.mktemp("demo-cache")
        lock_path = folder.parent / f"{folder.name}.lock"
    cache = DemoCache(folder)
    task = maze_task()
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        return task, cache, {s: cache.library(task, LibrarySettings(source=s)) for s in ("planner", "expert")}
