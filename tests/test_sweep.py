"""Experiment sweeps on real Dask clusters: a 256-cell sweep on a LocalCluster and on a
scheduler and two workers started here as separate processes give identical rows; the
rows are the trials ``run_experiment`` computes; a sweep killed with SIGKILL goes on
without computing a finished cell again; the folder refuses what it must; the report."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lfdlog.errors import InvalidInputError
from lfdlog.sweep.results import SweepFolder, read_rows
from lfdlog.sweep.cluster import run_sweep, start_client
from lfdlog.sweep.spec import load_spec

BIN = Path(sys.executable).parent
# 4 rules x 2 sources x 2 seeds x 2 weightings x 8 initial points = 256 trials on a 2 x 4
# grid with K 1..2 and 2 demos at most: a few tens of ms per trial.
SPEC = """
kind = "experiment"
points = 8
max_demos = 2
[axes]
task = ["tiny.toml"]
rule = ["entropy", "heuristic", "random", "corners"]
source = ["planner", "expert"]
seed = [0, 1]
weights = [[1, 1, 1], [1, 3, 1]]
k_range = [[1, 2]]
k_grow = [0]
"""
N_CELLS = 256


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from learner.task import maze_task
    from lfdlog.task_files import save_task

    root = tmp_path_factory.mktemp("sweep")
    save_task(maze_task(rows=2, cols=4, name="maze-tiny"), root / "tiny.toml")
    (root / "spec.toml").write_text(SPEC)
    return {"root": root, "spec": root / "spec.toml", "cache": root / "cache"}


@pytest.fixture(scope="module")
def client():
    c = start_client(None, 2)
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def local_run(setup, client):
    out = setup["root"] / "local"
    s = run_sweep(load_spec(setup["spec"]), out, cache_folder=setup["cache"], progress=False, say=lambda _m: None,
                  client=client, batch=64)
    return out, s


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def without_cell_order(rows):
    return sorted(rows, key=lambda r: r["cell_id"])


def test_local_cluster_runs_every_cell_once(local_run):
    out, s = local_run
    rows = read_rows(out)
    assert s.cells == N_CELLS == s.computed == len(rows) and s.skipped == 0 and not s.failed
    assert len({r["cell_id"] for r in rows}) == N_CELLS
    assert {r["initial_point"] for r in rows} == set(range(8))
    assert all(len(r["points"]) == r["n_demos"] == len(r["efficacy_curve"]) for r in rows)
    assert all(np.isclose(r["efficiency"], r["efficacy"] / r["n_demos"]) for r in rows)
    assert len({(r["library_hash"]) for r in rows}) == 4  # 2 sources x 2 seeds, by content
    # Every row says what computed it (lfdlog.sweep.columns), in the DuckDB view too.
    import duckdb

    with duckdb.connect(str(out / "sweep.duckdb"), read_only=True) as con:
        ran = con.execute("SELECT learner_search, learner_k_range, learner_k_grow, learner_warm_new, guidance_rule, "
                          "rule, count(*) FROM results GROUP BY ALL ORDER BY rule").fetchall()
    assert ran == [("warm", [1, 2], 0, [0, 3, 6], g, r, 64) for r, g in
                   (("corners", "corners"), ("entropy", "entropy"), ("heuristic", "heuristic"), ("random", "random"))]
    assert s.dashboard.startswith("http://127.0.0.1:")


def test_rows_are_the_trials_run_experiment_computes(setup, local_run):
    """The independent path: the experiment's own loop over the same libraries."""
    from learner.settings import GuidanceSettings, LearnerSettings
    from lfdlog.demo_cache import DemoCache
    from lfdlog.experiment import libraries_for, run_experiment
    from lfdlog.task_files import load_task

    rows = read_rows(local_run[0])
    task = load_task(setup["root"] / "tiny.toml")
    cache = DemoCache(setup["cache"])
    rules, sources = ["entropy", "heuristic", "random", "corners"], ["planner", "expert"]
    libs = libraries_for(task, sources, rules, GuidanceSettings(), 1, cache.library)
    trials = run_experiment(task, libs, rules, sources, list(range(8)), LearnerSettings(k_range=(1, 2), k_grow=0),
                            GuidanceSettings(), max_demos=2, seed=1)
    mine = {(r["rule"], r["source"], r["initial_point"]): r for r in rows if r["seed"] == 1 and r["weights"] == [1.0, 1.0, 1.0]}
    assert len(mine) == len(trials) == 64
    for t in trials:
        r = mine[(t.rule, t.source, t.initial_point)]
        assert (r["points"], r["efficacy_curve"], r["k_curve"], r["efficacy"], r["reached"]) == \
               (t.points, t.efficacy_curve, t.k_curve, t.efficacy, t.reached)


def test_a_scheduler_and_two_worker_processes_give_identical_rows(setup, local_run, tmp_path):
    port = free_port()
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--no-dashboard",
                 "--local-directory", str(tmp_path / "workers")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        deadline = time.time() + 60
        while True:  # the scheduler takes a moment to listen
            try:
                c = Client(f"tcp://127.0.0.1:{port}", timeout="2s")
                break
            except (OSError, TimeoutError):
                if time.time() > deadline:
                    raise
                time.sleep(0.3)
        with c:
            c.wait_for_workers(2, timeout=60)
            assert len(c.scheduler_info()["workers"]) == 2
            out = tmp_path / "cluster"
            s = run_sweep(load_spec(setup["spec"]), out, scheduler=c.scheduler.address, cache_folder=setup["cache"],
                          progress=False, say=lambda _m: None)
            pids = set(c.run(os.getpid).values())
        assert s.computed == N_CELLS and not s.failed
        assert pids.isdisjoint({os.getpid()}) and len(pids) == 2  # the cells ran in the two worker processes
        assert without_cell_order(read_rows(out)) == without_cell_order(read_rows(local_run[0]))
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def part_stats(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in SweepFolder(folder).parts()}


def test_killed_halfway_it_goes_on_without_computing_a_finished_cell(setup, local_run, client, tmp_path):
    # The sweep process joins the module's cluster (its workers are warm) and is killed with SIGKILL.
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [str(BIN / "lfdlog"), "sweep", "run", str(setup["spec"]), "--out", str(out), "--scheduler", client.scheduler.address,
         "--cache", str(setup["cache"]), "--batch", "8", "--flush-s", "0.2", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 90
        while not (out / "results").is_dir() or len(SweepFolder(out).parts()) < 3:
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.time() < deadline
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = part_stats(out)
    done = SweepFolder(out).finished()
    assert 0 < len(done) < N_CELLS, "killed halfway"
    s = run_sweep(load_spec(setup["spec"]), out, cache_folder=setup["cache"], progress=False, say=lambda _m: None,
                  client=client)
    assert s.skipped == len(done) and s.computed == N_CELLS - len(done) and not s.failed
    after = part_stats(out)
    assert {k: after[k] for k in before} == before  # the finished parts are the same files, untouched
    assert not list((out / "results").glob(".part-*"))
    assert without_cell_order(read_rows(out)) == without_cell_order(read_rows(local_run[0]))
    again = run_sweep(load_spec(setup["spec"]), out, cache_folder=setup["cache"], progress=False, say=lambda _m: None,
                      client=client)
    assert again.computed == 0 and again.skipped == N_CELLS and part_stats(out) == after


def test_the_folder_refuses_another_spec_changed_inputs_a_second_writer_and_a_damaged_part(setup, local_run, client, tmp_path):
    import duckdb

    out = local_run[0]
    quiet = {"progress": False, "say": lambda _m: None, "client": client, "cache_folder": setup["cache"]}
    other = setup["root"] / "other.toml"
    other.write_text(SPEC.replace("[1, 3, 1]", "[1, 4, 1]"))
    with pytest.raises(InvalidInputError, match="holds a sweep of another spec .*it differs in weights"):
        run_sweep(load_spec(other), out, **quiet)
    # Rows computed by other code (the learner changed since): a new folder, not a mix.
    code = out / "code.sha256"
    recorded = code.read_text()
    code.unlink()
    code.write_text("0" * 64 + "\n")
    try:
        with pytest.raises(InvalidInputError, match="computed by other code"):
            run_sweep(load_spec(setup["spec"]), out, **quiet)
    finally:
        code.unlink()
        code.write_text(recorded)
    holder = SweepFolder(out)
    holder.lock()
    try:
        with pytest.raises(InvalidInputError, match="another sweep is writing this folder"):
            run_sweep(load_spec(setup["spec"]), out, **quiet)
    finally:
        holder.unlock()
    # The same spec text over a changed task file: the cells' ids change, the old rows are not theirs.
    small = tmp_path / "s"
    small.mkdir()
    from learner.task import maze_task
    from lfdlog.task_files import save_task

    save_task(maze_task(rows=2, cols=2, name="t"), small / "tiny.toml")
    (small / "spec.toml").write_text("kind = 'experiment'\npoints = 2\nmax_demos = 1\n[axes]\ntask = ['tiny.toml']\n")
    run_sweep(load_spec(small / "spec.toml"), small / "out", **quiet)
    (small / "tiny.toml").unlink()
    save_task(maze_task(rows=2, cols=2, goal_tolerance=0.03, name="t"), small / "tiny.toml")
    with pytest.raises(InvalidInputError, match="inputs changed"):
        run_sweep(load_spec(small / "spec.toml"), small / "out", **quiet)
    # A part that is not Parquet.
    (small / "out" / "results" / "part-zz.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(InvalidInputError, match="not a readable Parquet part"):
        SweepFolder(small / "out").finished()
    with pytest.raises(InvalidInputError, match="not a readable Parquet part"):
        read_rows(small / "out")  # the report's reader too (was pyarrow's traceback)
    (small / "out" / "results" / "part-zz.parquet").unlink()
    # A part copied under another name: its cells would count twice.
    first = SweepFolder(small / "out").parts()[0]
    (small / "out" / "results" / "part-zzcopy.parquet").write_bytes(first.read_bytes())
    with pytest.raises(InvalidInputError, match="has rows in .* and part-zzcopy.parquet"):
        read_rows(small / "out")
    (small / "out" / "results" / "part-zzcopy.parquet").unlink()
    # A Parquet file that is no part of a sweep.
    pq.write_table(pa.table({"x": [1]}), small / "out" / "results" / "part-zzother.parquet")
    with pytest.raises(InvalidInputError, match="no cell_id column"):
        SweepFolder(small / "out").finished()
    # The DuckDB view reads the same rows.
    con = duckdb.connect(str(out / "sweep.duckdb"), read_only=True)
    n, eff = con.execute("SELECT count(*), avg(efficiency) FROM results WHERE rule = 'entropy'").fetchone()
    rows = read_rows(out)
    assert n == sum(r["rule"] == "entropy" for r in rows)
    assert eff == pytest.approx(np.mean([r["efficiency"] for r in rows if r["rule"] == "entropy"]))
    # Every part holds whole rows of the one schema.
    assert sum(pq.read_metadata(p).num_rows for p in SweepFolder(out).parts()) == N_CELLS


def test_report_tables_and_figures_match_the_rows_and_overwrite_nothing(local_run, tmp_path):
    from learner.analysis import mean_ci
    from lfdlog.cli import main

    out = local_run[0]
    target = tmp_path / "rep"
    assert main(["sweep", "report", str(out), "--out", str(target)]) == 0
    md = (target / "report.md").read_text()
    rows = read_rows(out)
    eff = [r["efficiency"] for r in rows if r["rule"] == "corners" and r["source"] == "expert"]
    m, lo, hi = mean_ci(eff)
    assert f"| expert | " in md and f"{m:.3f} [{lo:.3f}, {hi:.3f}] (n={len(eff)})" in md
    assert "## Entropy / heuristic efficiency over task difficulty" in md and "| tiny.toml |" in md
    # What computed the rows: the folder's code hash and each setting with its rows.
    assert (out / "code.sha256").read_text().strip() in md
    assert f"| learner_search | warm ({N_CELLS}) |" in md and f"| learner_k_range | 1,2 ({N_CELLS}) |" in md
    assert "| guidance_rule | " in md and f"entropy ({N_CELLS // 4})" in md
    data = json.loads((target / "report.json").read_text())
    assert data["settings"]["learner_warm_new"] == {"0,3,6": N_CELLS}
    for png in ("efficiency-axes.png", "ratio-difficulty.png"):
        assert (target / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = (target / "report.md").stat().st_mtime_ns
    assert main(["sweep", "report", str(out), "--out", str(target)]) == 2
    assert (target / "report.md").stat().st_mtime_ns == first


def test_the_learners_fit_and_reproduction_options_are_axes(setup, client, tmp_path):
    """search and reproduction as axes: every row says what it ran with, and each cell
    equals the experiment's own loop under those settings (the independent path)."""
    from learner.settings import GuidanceSettings, LearnerSettings
    from lfdlog.demo_cache import DemoCache
    from lfdlog.experiment import libraries_for, run_experiment
    from learner.trials import initial_points
    from lfdlog.sweep.spec import parse_spec
    from lfdlog.task_files import load_task

    spec_text = ("kind = 'experiment'\npoints = 4\nmax_demos = 3\n[axes]\ntask = ['tiny.toml']\nrule = ['entropy']\n"
                 "source = ['expert']\nk_range = [[1, 2]]\nk_grow = [0]\nsearch = ['warm', 'scratch']\n"
                 "reproduction = ['time', 'situation']\nbandwidth_scale = [4]\n")
    spec = parse_spec(spec_text, setup["root"])
    s = run_sweep(spec, tmp_path / "opts", cache_folder=setup["cache"], progress=False, say=lambda _m: None, client=client)
    assert s.computed == 16 and not s.failed, s.failed
    rows = read_rows(tmp_path / "opts")
    assert {(r["search"], r["reproduction"]) for r in rows} == {(a, b) for a in ("warm", "scratch") for b in ("time", "situation")}
    assert all(r["learner_search"] == r["search"] and r["learner_reproduction"] == r["reproduction"] and r["bandwidth_scale"] == 4.0
               for r in rows)
    task = load_task(setup["root"] / "tiny.toml")
    libs = libraries_for(task, ["expert"], ["entropy"], GuidanceSettings(), 0, DemoCache(setup["cache"]).library)
    for search, reproduction in (("scratch", "situation"), ("warm", "time")):
        learner = LearnerSettings(k_range=(1, 2), k_grow=0, search=search, reproduction=reproduction, bandwidth_scale=4.0)
        trials = run_experiment(task, libs, ["entropy"], ["expert"], initial_points(task, 4), learner, GuidanceSettings(), max_demos=3, seed=0)
        mine = {r["initial_point"]: r for r in rows if (r["search"], r["reproduction"]) == (search, reproduction)}
        assert len(trials) == len(mine) == 4
        for t in trials:
            assert (mine[t.initial_point]["points"], mine[t.initial_point]["efficacy_curve"]) == (t.points, t.efficacy_curve)
    # the options' values are checked with the spec
    from lfdlog.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="unknown search 'lukewarm'.*bandwidth_scale: expected a number"):
        parse_spec(spec_text.replace("'scratch'", "'lukewarm'").replace("[4]", "[0]"), setup["root"])


def test_the_learner_family_is_an_axis_and_a_tpgmm_cell_keeps_its_id(setup, client, tmp_path):
    """family = ['tpgmm', 'promp'] (issue 24): each row names its learner, a ProMP cell is
    the experiment's own loop with a ProMP, and a TP-GMM cell has the id it had before the
    axis existed (a spec without it), so a folder of old rows stays valid."""
    from learner.settings import GuidanceSettings, LearnerSettings
    from lfdlog.demo_cache import DemoCache
    from lfdlog.experiment import libraries_for, run_experiment
    from learner.trials import initial_points
    from lfdlog.sweep.cells import TaskInput, experiment_cells
    from lfdlog.sweep.spec import parse_spec
    from lfdlog.task_files import load_task

    base = "kind = 'experiment'\npoints = 3\nmax_demos = 3\n[axes]\ntask = ['tiny.toml']\nrule = ['entropy']\nsource = ['expert']\n"
    spec = parse_spec(base + "family = ['tpgmm', 'promp']\n", setup["root"])
    s = run_sweep(spec, tmp_path / "fam", cache_folder=setup["cache"], progress=False, say=lambda _m: None, client=client)
    assert s.computed == 6 and not s.failed, s.failed
    rows = read_rows(tmp_path / "fam")
    assert sorted(r["family"] for r in rows) == ["promp"] * 3 + ["tpgmm"] * 3
    assert all(r["learner_family"] == r["family"] for r in rows)
    task = load_task(setup["root"] / "tiny.toml")
    libs = libraries_for(task, ["expert"], ["entropy"], GuidanceSettings(), 0, DemoCache(setup["cache"]).library)
    trials = run_experiment(task, libs, ["entropy"], ["expert"], initial_points(task, 3), LearnerSettings(family="promp"),
                            GuidanceSettings(), max_demos=3, seed=0)
    mine = {r["initial_point"]: r for r in rows if r["family"] == "promp"}
    for t in trials:
        assert (mine[t.initial_point]["points"], mine[t.initial_point]["efficacy_curve"]) == (t.points, t.efficacy_curve)
    old = parse_spec(base, setup["root"])
    inputs = [TaskInput("tiny.toml", task, rows[0]["task_hash"])]
    ids_old = {c["cell_id"] for c in experiment_cells(old, inputs, {("tiny.toml", "expert", 0): rows[0]["library_hash"]})}
    ids_new = {r["cell_id"] for r in rows if r["family"] == "tpgmm"}
    assert ids_old == ids_new
    # The ids lfdlog gave these cells before the family axis existed (computed by commit
    # 0fb7b24 for the same spec and the inputs' hashes given here).
    fixed = [TaskInput("tiny.toml", task, "a" * 64)]
    assert sorted(c["cell_id"] for c in experiment_cells(old, fixed, {("tiny.toml", "expert", 0): "b" * 64})) == [
        "4117d34cd87550d03d84a6175daddbbe", "5863054368a2369f421eef09c1434950", "c36005edb7288aed724dd323a318750b"]
    for axis, values in (("search", "['warm', 'scratch']"), ("warm_at_cap", "['merge', 'stay']"), ("reproduction", "['time', 'density']"),
                         ("bandwidth_scale", "[1, 4]"), ("k_range", "[[1, 4], [1, 8]]"), ("k_grow", "[0, 4]")):
        with pytest.raises(InvalidInputError, match=f"axes.{axis}: it acts only with family 'tpgmm'"):
            parse_spec(base + f"family = ['tpgmm', 'promp']\n{axis} = {values}\n", setup["root"])


def test_a_part_changed_in_place_or_added_is_named_by_run_and_report(setup, client, tmp_path, capsys):
    """Issue 22: one value of a part changed in place (a real Parquet re-write), and a
    part the sweep did not write, are named by ``sweep run`` and ``sweep report``."""
    from learner.task import maze_task
    from lfdlog.cli import main
    from lfdlog.task_files import save_task

    quiet = {"progress": False, "say": lambda _m: None, "client": client, "cache_folder": setup["cache"]}
    save_task(maze_task(rows=2, cols=2, name="t"), tmp_path / "tiny.toml")
    (tmp_path / "spec.toml").write_text("kind = 'experiment'\npoints = 2\nmax_demos = 1\n[axes]\ntask = ['tiny.toml']\n")
    out = tmp_path / "out"
    run_sweep(load_spec(tmp_path / "spec.toml"), out, batch=1, **quiet)
    parts = SweepFolder(out).parts()
    assert len(parts) >= 2 and (out / "results" / "SHA256SUMS").read_text().count("\n") == len(parts)
    assert main(["sweep", "report", str(out), "--out", str(tmp_path / "r0")]) == 0  # as written: reported
    capsys.readouterr()
    part = parts[0]
    table = pq.read_table(part)
    efficacy = table.column("efficacy").to_pylist()
    edited = table.set_column(table.schema.get_field_index("efficacy"), "efficacy", pa.array([1.0 - efficacy[0]] + efficacy[1:], pa.float64()))
    pq.write_table(edited, part)  # the same schema, one value changed in place
    with pytest.raises(InvalidInputError, match=f"{part.name} was changed after it was written: its sha256"):
        run_sweep(load_spec(tmp_path / "spec.toml"), out, **quiet)
    assert main(["sweep", "report", str(out), "--out", str(tmp_path / "r1")]) == 2
    assert f"{part.name} was changed after it was written" in capsys.readouterr().err and not (tmp_path / "r1").exists()
    part.unlink()  # moved out, as the sentence says: the run computes its cells again
    run_sweep(load_spec(tmp_path / "spec.toml"), out, **quiet)
    assert len(read_rows(out)) == 2
    # A part the sweep did not write (a real part of another sweep of the same spec).
    other = tmp_path / "other"
    run_sweep(load_spec(tmp_path / "spec.toml"), other, **quiet)
    stranger = out / "results" / "part-zz-from-elsewhere.parquet"
    stranger.write_bytes(SweepFolder(other).parts()[0].read_bytes())
    pq.write_table(pq.read_table(stranger).slice(0, 0), stranger)  # no rows: no cell counted twice, only its origin tells
    with pytest.raises(InvalidInputError, match="part-zz-from-elsewhere.parquet is not listed in results/SHA256SUMS"):
        read_rows(out)
