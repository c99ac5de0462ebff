"""Sweep specs: a valid spec expands as its axes say; a bad one is refused naming every problem."""

from __future__ import annotations

import math

import pytest

from lfdlog.errors import InvalidInputError
from lfdlog.sweep.spec import MAX_CELLS, parse_spec

GOOD = """
kind = "experiment"
points = 4
max_demos = 3
[axes]
task = ["maze"]
rule = ["entropy", "heuristic-radius", "lookahead-planner"]
source = ["planner", "expert"]
seed = [0, 1]
weights = [[1, 1, 1], [1, 2.5, 1]]
"""


def refused(text: str, tmp_path) -> str:
    with pytest.raises(InvalidInputError) as exc:
        parse_spec(text, tmp_path, "s.toml")
    return str(exc.value)


def test_a_good_spec_has_every_axis_with_defaults_for_the_missing(tmp_path):
    spec = parse_spec(GOOD, tmp_path)
    assert spec.kind == "experiment" and spec.points == 4
    assert spec.axes["weights"] == [[1.0, 1.0, 1.0], [1.0, 2.5, 1.0]]
    assert spec.axes["max_demos"] == [3] and spec.axes["formula"] == ["monotone"] and spec.axes["k_range"] == [[1, 8]]
    assert spec.n_settings() == 1 * 3 * 2 * 2 * 2
    assert parse_spec(GOOD, tmp_path).canonical() == spec.canonical()
    assert parse_spec(GOOD.replace("2.5", "3"), tmp_path).canonical() != spec.canonical()


def test_every_problem_is_named_at_once(tmp_path):
    text = """
kind = "experiment"
points = 0
colour = "red"
[axes]
task = ["maze", "no-such-task"]
rule = ["entropy", "entropi", "entropy"]
source = []
seed = [-1, 0]
weights = [[1, 1], [nan, 1, 1], [0, 0, 0], [1, inf, 1]]
formula = ["monotone", 3]
k_range = [[3, 1]]
reg = [0.0]
speed = [1]
"""
    msg = refused(text, tmp_path)
    for part in ("unknown key 'colour'", "unknown task 'no-such-task'", "unknown rule 'entropi'",
                 'axes.rule: "entropy" is given 2 times', "axes.source is empty", "a seed is a whole number",
                 "three finite numbers", "not all zero", "unknown entropy formula 3", "axes.k_range",
                 "axes.reg", "unknown axis 'speed'", "points must be"):
        assert part in msg, part
    assert msg.startswith("s.toml: 15 problems")  # one per bad value, none lost


@pytest.mark.parametrize("text, part", [
    ("kind = 'nope'", "'kind' must be one of experiment, rescore"),
    ("kind = 'experiment'\n[axes]\nrule = ['entropy']", "axes.task is missing"),
    ("kind = 'experiment'\nmax_demos = 2\n[axes]\ntask=['maze']\nmax_demos=[3]", "both as a key and as an axis"),
    ("kind = 'experiment'\n[axes]\ntask = 'maze'", "expected a list of values"),
    ("kind = [", "not valid TOML"),
    ("kind = 'rescore'\nstudy = 'nowhere'", "is not a study folder"),
    ("kind = 'rescore'\n[axes]\ntask = ['maze']", "unknown axis 'task'"),
    ("kind = 'rescore'\nphases = ['warmup']", "phases must be"),
    ("kind = 'rescore'\nwrite_sessions = 'yes'", "write_sessions must be true or false"),
    ("kind = 'rescore'\n[axes]\nrule = ['heuristic-radius']", "a re-scoring takes a rule name"),
])
def test_refusals(text, part, tmp_path):
    assert part in refused(text, tmp_path)


def test_a_huge_sweep_is_refused_before_any_work(tmp_path):
    seeds = ", ".join(str(i) for i in range(2000))
    text = f"kind = 'experiment'\n[axes]\ntask = ['maze']\nseed = [{seeds}]\nreg = [{', '.join(str(1e-6 * (i + 1)) for i in range(1001))}]"
    assert 2000 * 1001 > MAX_CELLS
    assert "split the sweep" in refused(text, tmp_path)


def test_task_files_are_found_beside_the_spec(tmp_path):
    from learner.task import maze_task
    from lfdlog.task_files import save_task

    save_task(maze_task(rows=2, cols=3, name="small"), tmp_path / "small.toml")
    spec = parse_spec("kind = 'experiment'\n[axes]\ntask = ['small.toml', 'maze']", tmp_path)
    assert spec.axes["task"] == ["small.toml", "maze"] and spec.points is None
    assert math.prod(len(v) for v in spec.axes.values()) == 2
    assert "unknown task 'small.toml'" in refused("kind = 'experiment'\n[axes]\ntask = ['small.toml']", tmp_path / "sub")


def test_cells_not_only_settings_are_bounded(tmp_path):
    """200 000 settings pass the spec's bound, but with 56 initial points each they make
    11.2 million cells: refused before any folder or library is made."""
    from lfdlog.cli import main

    values = lambda n, f: ", ".join(f(i) for i in range(n))  # noqa: E731
    spec = tmp_path / "big.toml"
    spec.write_text("kind = 'experiment'\n[axes]\ntask = ['maze']\n"
                    f"seed = [{values(10, str)}]\nreg = [{values(10, lambda i: str(1e-6 * (i + 1)))}]\n"
                    f"k_grow = [{values(10, str)}]\nmax_demos = [{values(10, lambda i: str(i + 5))}]\n"
                    f"weights = [{values(20, lambda i: f'[1, {i + 1}, 1]')}]\n")
    assert main(["sweep", "run", str(spec), "--out", str(tmp_path / "out"), "--dry-run"]) == 2
    assert main(["sweep", "run", str(spec), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()
