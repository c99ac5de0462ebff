"""The determinism audit across BLAS kernels (issue 18, items 1 and 2): a session
recorded under one OpenBLAS kernel, re-scored under another, repeats its decisions
exactly and its numbers within the recorded tolerance; a real difference (one weight,
one dropped demo) fails the audit and names the first decision that differs.

The recording runs in its own process (OpenBLAS picks its kernel when it loads): under
``OPENBLAS_CORETYPE=Sandybridge`` if this process runs the default kernel, and the
default if this one runs Sandybridge (the CI's second pass)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from threadpoolctl import threadpool_info

from lfdlog.audit import EXIT_DECISIONS_DIFFER, EXIT_NUMBERS_DIFFER, EXIT_REPRODUCED, Tolerance, compare
from lfdlog.cli import main
from lfdlog.provenance import recorded_environment
from lfdlog.rescore import _replay_into, rescore
from lfdlog.store.reader import SessionReader
from tests.conftest import DATA


def kernels() -> set[str]:
    import scipy.linalg  # noqa: F401  (both OpenBLAS copies loaded)

    return {str(lib.get("architecture")) for lib in threadpool_info() if lib.get("internal_api") == "openblas"}


@pytest.fixture(scope="module")
def other_kernel(maze_libraries, tmp_path_factory):
    """A short session recorded by another process under the other OpenBLAS kernel."""
    cache = maze_libraries[1]
    path = tmp_path_factory.mktemp("kernel") / "other.mcap"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if os.environ.get("OPENBLAS_CORETYPE") != "Sandybridge":
        env["OPENBLAS_CORETYPE"] = "Sandybridge"
    subprocess.run([sys.executable, "-m", "lfdlog.cli", "simulate", "--out", str(path), "--max-demos", "3", "--session-id", "kernel01",
                    "--cache", str(cache.folder), "--unsigned", "--quiet"], env=env, check=True, capture_output=True, timeout=600)
    recorded = recorded_environment(SessionReader(path).metadata)
    theirs = {v.split(" kernel ")[1].split(",")[0] for k, v in recorded.items() if k.startswith("openblas")}
    if theirs == kernels():
        pytest.skip(f"this CPU runs the same OpenBLAS kernel either way ({theirs}): nothing to compare across")
    return path


def test_a_session_from_another_kernel_audits_as_decisions_identical(other_kernel, tmp_path, capsys) -> None:
    again = tmp_path / "again.mcap"
    assert main(["rescore", str(other_kernel), "--out", str(again), "--unsigned", "--quiet"]) == EXIT_REPRODUCED
    out = capsys.readouterr().out
    assert "determinism audit: decisions identical; numbers within tolerance (largest difference" in out
    assert "kernel Sandybridge" in out  # the two environments printed where they differ
    report = compare(other_kernel, again)
    assert report.decisions == [] and report.numbers == [] and report.n_compared > 8
    assert report.largest is not None and 0 < report.largest.diff  # the kernels really computed other bits
    assert report.tolerance_source == "recorded in the original" and report.tolerance == Tolerance()
    # The same numbers under a bit-exact demand: decisions identical, numbers not (exit 7).
    exact = compare(other_kernel, again, Tolerance(rel=0.0, abs=0.0))
    assert exact.decisions == [] and exact.numbers and exact.exit_code == EXIT_NUMBERS_DIFFER
    assert exact.verdict().startswith("decisions identical; numbers beyond tolerance: first ")


def test_one_changed_weight_fails_the_audit_naming_the_decision(other_kernel, tmp_path) -> None:
    header = SessionReader(other_kernel).header()
    changed = tmp_path / "w.mcap"
    w = header.guidance.weights.as_tuple()
    rescore(other_kernel, changed, weights=(w[0] + 0.5, *w[1:]))
    report = compare(other_kernel, changed)
    assert report.exit_code == EXIT_DECISIONS_DIFFER
    assert report.decisions[0].startswith("EntropyMapComputed.weights[0] at seq ")
    assert report.verdict().startswith("decisions differ: first EntropyMapComputed.weights[0] at seq ")


def test_one_dropped_demo_fails_the_audit_naming_the_decision(other_kernel, tmp_path) -> None:
    events = list(SessionReader(other_kernel).events())
    demos = [e for e in events if e.kind == "DemonstrationRecorded"]
    dropped = [e for e in events if e is not demos[1]]
    path = tmp_path / "dropped.mcap"
    _replay_into(path, "dropped1", events[0], dropped, [], None, None)
    report = compare(other_kernel, path)
    assert report.exit_code == EXIT_DECISIONS_DIFFER
    first = report.decisions[0]  # the second demonstration (another grid point), then all that follows from it
    assert first.startswith("DemonstrationRecorded.") and f" at seq {demos[1].seq}: " in first, first
    assert (f"DemonstrationRecorded.grid_index at seq {demos[1].seq}: {demos[1].grid_index} in the original, "
            f"{demos[2].grid_index} in the re-run") in report.decisions
    assert any(d.startswith("ModelFitted.") for d in report.decisions[1:])


@pytest.mark.parametrize("name", ["golden_session.mcap", "example_v01.mcap", "../../sessions/example.mcap"])
def test_every_shipped_session_rescores_to_decisions_identical(name, tmp_path) -> None:
    """Recorded on another machine (bits differ even under the default kernel)."""
    src = (DATA / name).resolve()
    again = tmp_path / "again.mcap"
    rescore(src, again)
    report = compare(src, again)
    assert report.exit_code == EXIT_REPRODUCED, report.lines()
    assert report.tolerance_source.startswith("this lfdlog's default")  # older files record none


@pytest.fixture(scope="module")
def other_kernel_promp(tmp_path_factory):
    """A short ProMP session (issue 24) recorded by another process under the other kernel."""
    path = tmp_path_factory.mktemp("kernel-promp") / "promp.mcap"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if os.environ.get("OPENBLAS_CORETYPE") != "Sandybridge":
        env["OPENBLAS_CORETYPE"] = "Sandybridge"
    # On the shelf a ProMP stays below 90 % (docs/learner.md): four fits, each of more demos.
    subprocess.run([sys.executable, "-m", "lfdlog.cli", "simulate", "--learner", "promp", "--task", "shelf", "--source", "expert",
                    "--out", str(path), "--max-demos", "4", "--session-id", "kernel02", "--cache", str(tmp_path_factory.mktemp("cache")),
                    "--unsigned", "--quiet"],
                   env=env, check=True, capture_output=True, timeout=600)
    return path


def test_a_promp_session_from_another_kernel_audits_as_decisions_identical(other_kernel_promp, tmp_path) -> None:
    again = tmp_path / "again.mcap"
    rescore(other_kernel_promp, again)
    report = compare(other_kernel_promp, again)
    assert report.exit_code == EXIT_REPRODUCED, report.lines()
    kinds = [e.kind for e in SessionReader(other_kernel_promp).events()]
    assert kinds.count("PrimitiveFitted") == 4 and "ModelFitted" not in kinds
    # A changed prior is a changed fit: the audit names the ProMP's numbers, not a pass.
    changed = tmp_path / "prior.mcap"
    rescore(other_kernel_promp, changed, learner={"promp_prior_weight": 5.0})
    assert compare(other_kernel_promp, changed).exit_code != EXIT_REPRODUCED
