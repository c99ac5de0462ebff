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


def test_two_spellings_of_one_value_are_refused_naming_both(tmp_path):
    """A task file named twice, a built-in task and its file, a rule and its default
    reading, proportional weights: each would make the same cells twice."""
    from learner.task import maze_task
    from lfdlog.task_files import save_task

    save_task(maze_task(rows=2, cols=3, name="small"), tmp_path / "t.json")
    save_task(maze_task(), tmp_path / "maze.json")  # the built-in maze, as a file
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.json").symlink_to(tmp_path / "t.json")

    def one(axis: str, values: str) -> str:
        return refused(f"kind = 'experiment'\n[axes]\ntask = ['maze']\n{axis} = {values}".replace("task = ['maze']\ntask", "task"),
                       tmp_path)

    msg = one("task", "['t.json', './t.json', 'sub/../t.json']")
    assert '"t.json" and "./t.json" are the same task file' in msg and '"t.json" and "sub/../t.json"' in msg, msg
    assert str((tmp_path / "t.json").resolve()) in msg and msg.startswith("s.toml: 2 problems")
    assert '"t.json" and "link.json" are the same task file' in one("task", "['t.json', 'link.json']")
    msg = one("task", "['maze', 'maze.json']")
    assert '"maze" and "maze.json" are the same task (equal content' in msg, msg
    msg = one("rule", "['entropy', 'heuristic', 'heuristic-ring']")
    assert '"heuristic" and "heuristic-ring" are one rule (heuristic, reading ring)' in msg, msg
    msg = one("weights", "[[1, 1, 1], [2, 2, 2], [1, 4, 1]]")
    assert "[1.0, 1.0, 1.0] and [2.0, 2.0, 2.0] are one weighting" in msg and "[1.0, 4.0, 1.0]" not in msg, msg
    # distinct values stay distinct: another reading, another task, other ratios
    spec = parse_spec("kind = 'experiment'\n[axes]\ntask = ['maze', 't.json']\nrule = ['heuristic', 'heuristic-radius', "
                      "'lookahead', 'lookahead-planner']\nweights = [[1, 1, 1], [1, 1.000001, 1]]", tmp_path)
    assert len(spec.axes["rule"]) == 4 and len(spec.axes["weights"]) == 2
    # a re-scoring's weights too
    assert "are one weighting" in refused("kind = 'rescore'\n[axes]\nweights = [[1, 1, 1], [3, 3, 3]]", tmp_path)
    # a renamed, re-described copy of a task is that task
    save_task(maze_task(name="my-maze").model_copy(update={"description": "ours"}), tmp_path / "mine.json")
    assert '"maze" and "mine.json" are the same task (equal content but for its name' in one("task", "['maze', 'mine.json']")
    # in a re-scoring a bare rule keeps the session's own reading: not the default's spelling
    from lfdlog.sweep.spec import _same_values

    assert _same_values("rule", ['"heuristic"', '"heuristic-ring"'], tmp_path, "rescore") == []
    assert _same_values("rule", ['"heuristic"', '"heuristic-ring"'], tmp_path, "experiment")


def test_a_task_file_that_does_not_load_is_refused_with_the_spec(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    assert "'bad.json': " in refused("kind = 'experiment'\n[axes]\ntask = ['bad.json']", tmp_path)


def test_a_folder_pinned_to_another_spec_says_whether_removing_it_loses_rows(tmp_path) -> None:
    from lfdlog.errors import InvalidInputError
    from lfdlog.sweep.results import SweepFolder

    folder = SweepFolder(tmp_path / "run")
    folder.lock()
    assert folder.check_spec('{"a": 1}')
    with pytest.raises(InvalidInputError, match="holds no rows yet .* loses nothing"):
        folder.check_spec('{"a": 2}')
    (folder.results / "part-000001.parquet").write_bytes(b"")  # a part: removing the folder would lose rows
    with pytest.raises(InvalidInputError) as err:
        folder.check_spec('{"a": 2}')
    assert "another spec" in str(err.value) and "loses nothing" not in str(err.value)
    folder.unlock()


def test_an_option_crossed_with_values_it_does_not_act_with_is_refused(tmp_path) -> None:
    base = "kind = 'experiment'\n[axes]\ntask = ['maze']\n"
    msg = refused(base + "reproduction = ['time', 'situation']\nbandwidth_scale = [1, 4]\n", tmp_path)
    assert "axes.bandwidth_scale: it acts only with reproduction 'situation'; crossed with reproduction 'time'" in msg, msg
    msg = refused(base + "search = ['warm', 'scratch']\nwarm_at_cap = ['merge', 'scratch']\n", tmp_path)
    assert "axes.warm_at_cap: it acts only with search 'warm'" in msg, msg
    # one value each, or only the value they act with: fine
    assert parse_spec(base + "reproduction = ['time', 'situation']\nbandwidth_scale = [4]\n", tmp_path)
    assert parse_spec(base + "reproduction = ['situation']\nbandwidth_scale = [1, 2, 4]\n", tmp_path)


def test_a_folder_made_by_an_earlier_lfdlog_is_named_as_such(tmp_path) -> None:
    """A spec file the folder was made with, read by a version with a new axis (here the
    learner family): the refusal says the folder is an earlier lfdlog's, not "another spec"."""
    import json

    from lfdlog.sweep.results import _spec_difference

    new = parse_spec(GOOD, tmp_path).canonical()
    old = json.loads(new)
    del old["axes"]["family"]  # what 0fb7b24 recorded for the same file
    said = _spec_difference(json.dumps(old), new)
    assert "axes the folder's record lacks (family ['tpgmm'])" in said and "earlier lfdlog" in said
    other = json.loads(new)
    other["axes"]["seed"] = [5]
    assert _spec_difference(json.dumps(other), new) == "; it differs in seed"
