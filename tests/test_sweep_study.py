"""Re-scoring sweeps over a tiny simulated study (made with ``lfdlog study run``) on a
real LocalCluster: under the recorded settings every session's learner output repeats;
under other weights the suggestions move; re-scored sessions are new files that name
their source; the sources stay byte for byte; a resumed sweep keeps the sessions it
wrote; the report."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from lfdlog.cli import main
from lfdlog.errors import InvalidInputError
from lfdlog.rescore import audit
from lfdlog.store.reader import SessionReader
from lfdlog.sweep.results import SweepFolder, read_rows
from lfdlog.sweep.cluster import run_sweep, start_client
from lfdlog.sweep.spec import load_spec

PLAN = """
study_id = "sweepy"
max_demos = 3
k_max = 3
seed = 0
simulated_qualities = ["human"]
# The sessions the weight assertions below were written on (the teacher goes where it is
# guided); under the default outcome_feedback model at gain 0.5 the two weightings happen
# to suggest the same points in these three-demo sessions.
simulated_model = "guided_drift"
[groups.heatmap]
display = "heatmap"
[groups.single]
display = "single"
[[phases]]
name = "baseline"
task = "maze"
[[phases]]
name = "training"
task = "maze"
[[participants]]
id = "P1"
group = "heatmap"
[[participants]]
id = "P2"
group = "single"
"""


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def study(tmp_path_factory, maze_libraries):
    _, cache, _ = maze_libraries
    root = tmp_path_factory.mktemp("sweep-study")
    (root / "plan.toml").write_text(PLAN)
    assert main(["study", "run", str(root / "plan.toml"), "--out", str(root / "st"), "--simulated",
                 "--cache", str(cache.folder), "--quiet"]) == 0
    sessions = sorted((root / "st" / "sessions").glob("*.mcap"))
    assert len(sessions) == 4
    return root, {p.name: sha(p) for p in sessions}


@pytest.fixture(scope="module")
def client():
    c = start_client(None, 2)
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


def spec(root: Path, name: str, body: str) -> Path:
    path = root / name
    path.write_text('kind = "rescore"\nstudy = "st"\n' + body)
    return path


def run(path: Path, out: Path, client):
    return run_sweep(load_spec(path), out, progress=False, say=lambda _m: None, client=client)


def test_under_the_recorded_settings_every_session_repeats_and_the_copies_name_their_source(study, client):
    root, shas = study
    out = root / "as-recorded"
    s = run(spec(root, "same.toml", "write_sessions = true\n"), out, client)
    assert s.computed == 4 and not s.failed
    rows = read_rows(out)
    assert {r["file"] for r in rows} == set(shas) and all(r["weights"] is None and r["simulated"] for r in rows)
    for r in rows:
        assert r["changed_suggestions"] == 0 and r["efficacy_curve_before"] == r["efficacy_curve_after"]
        new = out / "sessions" / r["session_file"]
        src = root / "st" / "sessions" / r["file"]
        assert audit(src, new) == []
        header = next(iter(SessionReader(new).events()))
        assert header.derived_from.file_sha256 == r["source_sha256"] == shas[r["file"]]
        assert header.session_id == r["new_session"]
    assert {p.name: sha(p) for p in (root / "st" / "sessions").glob("*.mcap")} == shas  # sources only read
    # Rows lost (as if killed after the sessions were written, before the rows were): the re-run
    # keeps each session it finds when its derived events are this cell's, and writes nothing over it.
    files = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "sessions").iterdir()}
    moved = root / "as-recorded-rows"
    shutil.move(str(out / "results"), str(moved))
    again = run(spec(root, "same.toml", "write_sessions = true\n"), out, client)
    assert again.computed == 4 and not again.failed
    assert {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "sessions").iterdir()} == files
    lost = [r for p in moved.glob("part-*.parquet") for r in pq.read_table(p).to_pylist()]
    assert read_rows(out) == sorted(lost, key=lambda r: r["cell_id"])
    # A file under a cell's name that is not its re-scoring (here: another session's) is refused, not overwritten.
    shutil.move(str(out / "results"), str(root / "as-recorded-rows-2"))
    names = sorted(files)
    forged = out / "sessions" / names[0]
    forged.unlink()
    shutil.copy(out / "sessions" / names[-1], forged)
    before = sha(forged)
    bad = run(spec(root, "same.toml", "write_sessions = true\n"), out, client)
    assert len(bad.failed) == 1 and "is not this cell's re-scoring" in bad.failed[0][1]
    assert sha(forged) == before and bad.computed == 3


def test_other_weights_move_suggestions_in_training_only_and_the_report_says_so(study, client, tmp_path):
    root, shas = study
    out = root / "weights"
    s = run(spec(root, "w.toml", '[axes]\nweights = [[1, 1, 1], [0.05, 20, 0.05]]\nformula = ["monotone"]\n'), out, client)
    assert s.cells == 8 and s.computed == 8 and not s.failed
    rows = read_rows(out)
    assert not list(out.glob("sessions/*"))  # not asked to keep them
    changed = {(r["phase"], tuple(r["weights"])): 0 for r in rows}
    for r in rows:
        changed[(r["phase"], tuple(r["weights"]))] += r["changed_suggestions"]
        assert r["efficacy_curve_before"] == r["efficacy_curve_after"]  # the same demos, the same learner: the same fits
    assert changed[("baseline", (0.05, 20.0, 0.05))] == 0  # no guidance outside training
    assert changed[("training", (0.05, 20.0, 0.05))] > 0
    assert changed[("training", (1.0, 1.0, 1.0))] == 0  # the study's own weights and formula
    assert run(spec(root, "w.toml", '[axes]\nweights = [[1, 1, 1], [0.05, 20, 0.05]]\nformula = ["monotone"]\n'),
               out, client).computed == 0
    assert main(["sweep", "report", str(out), "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    for pid in ("P1", "P2"):
        assert f"| {pid} | " in md
    assert "weights=0.05,20,0.05; formula=monotone" in md and "8 of 8 rows re-score SIMULATED" in md
    assert (tmp_path / "rep" / "rescore-changes.png").read_bytes()[:4] == b"\x89PNG"
    assert {p.name: sha(p) for p in (root / "st" / "sessions").glob("*.mcap")} == shas


def test_a_worker_refuses_a_session_that_is_not_the_one_hashed(study, tmp_path):
    from lfdlog.sweep.compute import rescore_cell

    root, shas = study
    name = sorted(shas)[0]
    copy = tmp_path / name
    shutil.copy(root / "st" / "sessions" / name, copy)
    with open(copy, "ab") as fh:
        fh.write(b"\0")
    cell = {"cell_id": "0" * 32, "path": str(copy), "source_sha256": shas[name], "weights": None, "formula": None,
            "normalisation": None, "rule": None, "k_range": None, "k_grow": None, "reg": None}
    with pytest.raises(InvalidInputError, match="not the file the sweep hashed"):
        rescore_cell(cell, None)
    cell["path"] = str(tmp_path / "absent.mcap")
    with pytest.raises(InvalidInputError, match="storage every worker shares"):
        rescore_cell(cell, None)
    assert SweepFolder(tmp_path).parts() == []


def test_a_sweep_never_writes_into_the_study_it_reads(study):
    root, shas = study
    before = sorted(p.name for p in (root / "st").rglob("*"))
    for out in (root / "st", root / "st" / "sessions", root / "st" / "x"):
        with pytest.raises(InvalidInputError, match="overlaps the study folder|inside the sessions folder of the study"):
            run(spec(root, "in.toml", ""), out, client=None)
    assert sorted(p.name for p in (root / "st").rglob("*")) == before


def test_a_study_re_scored_with_the_other_learner_family(study, client, tmp_path):
    """family = ["promp"] re-scores every session with a ProMP: new fits, the same demos;
    a cell without the axis has the id it had before the axis existed."""
    from lfdlog.sweep.cells import rescore_cells, study_sessions
    from lfdlog.sweep.spec import load_spec

    root, shas = study
    out = root / "promp"
    s = run(spec(root, "p.toml", 'write_sessions = true\n[axes]\nfamily = ["promp"]\n'), out, client)
    assert s.computed == 4 and not s.failed, s.failed
    for r in read_rows(out):
        assert r["family"] == "promp" and r["learner_family"] == "promp" and r["n_demos"] >= 1
        events = list(SessionReader(out / "sessions" / r["session_file"]).events())
        assert events[0].learner.family == "promp" and any(e.kind == "PrimitiveFitted" for e in events)
        assert not any(e.kind == "ModelFitted" for e in events)
    assert {p.name: sha(p) for p in (root / "st" / "sessions").glob("*.mcap")} == shas
    same = load_spec(spec(root, "same2.toml", ""))
    sid, sessions = study_sessions(same)
    assert all("family" not in c for c in rescore_cells(same, sid, sessions))


def test_a_tpgmm_option_crossed_with_a_promp_re_scoring_is_refused(study):
    from lfdlog.errors import InvalidInputError
    from lfdlog.sweep.spec import load_spec

    root, _ = study
    with pytest.raises(InvalidInputError, match="axes.k_grow: it acts only with family 'tpgmm'"):
        load_spec(spec(root, "x.toml", '[axes]\nfamily = ["tpgmm", "promp"]\nk_grow = [0, 4]\n'))
    assert load_spec(spec(root, "y.toml", '[axes]\nfamily = ["tpgmm"]\nk_grow = [0, 4]\n'))
