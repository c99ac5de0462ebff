"""Shared test helpers: where the conformance data lives, and loading it."""

from __future__ import annotations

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


@pytest.fixture(scope="session")
def maze_libraries(tmp_path_factory):
    """The default maze's planner and expert demo libraries (built once per test run)."""
    from learner.demos import LibrarySettings
    from learner.task import maze_task
    from lfdlog.demo_cache import DemoCache

    cache = DemoCache(tmp_path_factory.mktemp("demo-cache"))
    task = maze_task()
    return task, cache, {s: cache.library(task, LibrarySettings(source=s)) for s in ("planner", "expert")}
