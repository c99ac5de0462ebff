"""Derived outputs refuse what verify rejects (issue 22): study report and catalogue, and
plot, export and view of one file, on real files damaged or forged with the plain mcap
writer; with --include-damaged they are made and mark the damaged inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from lfdlog.cli import main
from lfdlog.study.run import run_study

from .test_canonical import write_raw
from .test_signing import meta, rechain, stored

PLAN = """
study_id = "derived"
max_demos = 3
k_max = 3
seed = 0
simulated_qualities = ["human"]
[groups.heatmap]
display = "heatmap"
[groups.single]
display = "single"
[[phases]]
name = "baseline"
task = "maze"
questionnaires = ["sus"]
[[phases]]
name = "training"
task = "maze"
[[participants]]
id = "P01"
group = "heatmap"
[[participants]]
id = "P02"
group = "single"
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory, maze_libraries):
    _, cache, _ = maze_libraries
    root = tmp_path_factory.mktemp("derived")
    plan = root / "derived.toml"
    plan.write_text(PLAN)
    run_study(plan, root / "S", cache=cache)
    assert main(["study", "verify", str(root / "S")]) == 0
    return root / "S"


def _copy(study: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "copy"
    shutil.copytree(study, folder)
    return folder


def _edited_in_place(path: Path) -> None:
    """The last efficacy set to 1.0 without re-hashing (verify: the hash does not match)."""
    events = stored(path)
    i = max(i for i, e in enumerate(events) if e["kind"] == "PolicyEvaluated")
    events[i] = {**events[i], "efficacy": 1.0}
    path.unlink()
    write_raw(path, events, meta(events[0]), rule=2)


def _refused(args: list[str], capsys, out: Path) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "fails its audit" in err and "--include-damaged" in err and "Traceback" not in err
    assert not out.exists()
    return err


def test_report_and_catalogue_refuse_an_edited_session_or_include_it_marked(study, tmp_path, capsys):
    import duckdb

    folder = _copy(study, tmp_path)
    _edited_in_place(folder / "sessions" / "P01.training.1.mcap")
    report, cat = tmp_path / "report", tmp_path / "cat.duckdb"
    err = _refused(["study", "report", str(folder), "--out", str(report)], capsys, report)
    assert "P01.training.1.mcap: damaged" in err
    _refused(["study", "catalogue", str(folder), "--out", str(cat)], capsys, cat)
    assert main(["study", "report", str(folder), "--out", str(report), "--include-damaged"]) == 0
    text = (report / "report.md").read_text()
    assert "DAMAGED INPUTS INCLUDED (--include-damaged)" in text and "P01.training.1.mcap: damaged" in text
    assert "| P01 (DAMAGED INPUT) | heatmap | training |" in text
    assert json.loads((report / "report.json").read_text())["integrity"]["marked"] == [["P01", "training"]]
    assert main(["study", "catalogue", str(folder), "--out", str(cat), "--include-damaged"]) == 0
    con = duckdb.connect(str(cat), read_only=True)
    rows = dict(con.execute("SELECT file, verdict FROM sessions").fetchall())
    problems = dict(con.execute("SELECT file, problems FROM sessions").fetchall())
    con.close()
    assert rows["P01.training.1.mcap"] == "damaged" and problems["P01.training.1.mcap"].startswith("damaged: seq")
    assert rows["P02.training.1.mcap"] == "intact" and problems["P02.training.1.mcap"] == "ok"
    assert len(rows) == 6


def test_an_out_of_range_sus_rehashed_is_refused(study, tmp_path, capsys):
    folder = _copy(study, tmp_path)
    path = folder / "sessions" / "P02.after-baseline.sus.mcap"
    events = stored(path)
    i = next(i for i, e in enumerate(events) if e["kind"] == "QuestionnaireAnswered")
    forged = rechain(events[:i] + [{**events[i], "score": 107.5}] + events[i + 1:])  # consistent, re-hashed
    path.unlink()
    write_raw(path, forged, meta(forged[0]), rule=2)
    err = _refused(["study", "report", str(folder), "--out", str(tmp_path / "r")], capsys, tmp_path / "r")
    assert "P02.after-baseline.sus.mcap" in err


def test_one_participant_counted_twice_is_refused(study, tmp_path, capsys):
    folder = _copy(study, tmp_path)
    (folder / "sessions" / "P02.baseline.1.mcap").unlink()
    shutil.copy(folder / "sessions" / "P01.baseline.1.mcap", folder / "sessions" / "P02.baseline.1.mcap")
    err = _refused(["study", "report", str(folder), "--out", str(tmp_path / "r")], capsys, tmp_path / "r")
    assert "P02.baseline.1.mcap" in err


@pytest.mark.parametrize("command", ["plot", "export", "view"])
def test_single_file_outputs_refuse_a_damaged_file(study, tmp_path, capsys, command):
    folder = _copy(study, tmp_path)
    path = folder / "sessions" / "P01.training.1.mcap"
    _edited_in_place(path)
    out = {"plot": tmp_path / "f.png", "export": tmp_path / "e.jsonl", "view": tmp_path / "v.rrd"}[command]
    args = {"plot": ["plot", str(path), "--out", str(out)], "export": ["export", str(path), "--out", str(out)],
            "view": ["view", str(path), "--save", str(out)]}[command]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "DAMAGED at seq" in err and "--include-damaged" in err and not out.exists()
    assert main(args + ["--include-damaged"]) == 0
    assert out.exists() and "damaged" in capsys.readouterr().err
