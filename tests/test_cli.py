"""The lfdlog command line, run in-process on the shared demo-library cache."""

from __future__ import annotations

import json

import pytest

from lfdlog.cli import main


def test_demo_runs(capsys) -> None:
    assert main(["demo", "--demos", "3", "--kmax", "4"]) == 0
    out = capsys.readouterr().out
    assert "chosen model: K=" in out and "gmr_then_product" in out


def test_teach_prints_each_step(maze_libraries, capsys) -> None:
    _, cache, _ = maze_libraries
    assert main(["teach", "--cache", str(cache), "--max-demos", "3", "--start", "5"]) == 0
    out = capsys.readouterr().out
    # One demo never covers the maze, so there are at least two steps.
    assert "demo 1 from point 5" in out and "demo 2 from point" in out
    assert "the stop criterion" in out


def test_experiment_writes_json_and_plot(maze_libraries, tmp_path, capsys) -> None:
    _, cache, _ = maze_libraries
    js, png = tmp_path / "out.json", tmp_path / "out.png"
    args = ["experiment", "--rules", "entropy,heuristic", "--sources", "expert", "--points", "2", "--max-demos", "4",
            "--cache", str(cache), "--json", str(js), "--plot", str(png), "--quiet", "--jobs", "1"]
    assert main(args) == 0
    data = json.loads(js.read_text())
    assert {t["rule"] for t in data["trials"]} == {"entropy", "heuristic"}
    assert set(data["trials"][0]) >= {"rule", "source", "initial_point", "n_demos", "efficacy", "efficiency", "reached"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "entropy / heuristic" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, message",
    [
        (["experiment", "--rules", "oracle"], "unknown guidance rule"),
        (["experiment", "--sources", "teleop"], "unknown demo source"),
        (["experiment", "--weights", "1,-1,1"], "non-negative"),
        (["teach", "--start", "99"], "grid index"),
        (["teach", "--task", "shelf"], "unknown task"),
    ],
)
def test_bad_arguments_give_clear_errors(args, message, capsys) -> None:
    assert main(args) == 2
    assert message in capsys.readouterr().err
