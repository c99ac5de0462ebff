"""Study plans: a good plan parses, every bad one is refused naming its problem."""

from __future__ import annotations

from pathlib import Path

import pytest

from lfdlog.errors import InvalidInputError
from lfdlog.study.plan import load_plan, parse_name, parse_plan, questionnaire_name, session_name

ROOT = Path(__file__).resolve().parent.parent

GOOD = """
study_id = "s1"
[groups.heatmap]
display = "heatmap"
[groups.single]
display = "single"
[[phases]]
name = "baseline"
task = "maze"
questionnaires = ["nasa_tlx"]
[[phases]]
name = "training"
task = "maze"
trials = 3
questionnaires = ["sus"]
[[phases]]
name = "transfer"
task = "maze-transfer"
[[participants]]
id = "P1"
group = "heatmap"
[[participants]]
id = "P2"
group = "single"
"""


def test_good_plan_and_the_sessions_it_expects():
    plan = parse_plan(GOOD)
    assert plan.display("P2") == "single"
    assert plan.expected_sessions()[:4] == [("P1", "baseline", 1), ("P1", "training", 1), ("P1", "training", 2), ("P1", "training", 3)]
    assert len(plan.expected_sessions()) == 2 * 5
    assert ("P2", "training", "sus") in plan.expected_questionnaires()


def test_the_shipped_24_participant_plan():
    plan = load_plan(ROOT / "studies" / "sim24.toml")
    assert len(plan.participants) == 24
    assert sorted({p.group for p in plan.participants}) == ["heatmap", "single"]
    assert [p.name for p in plan.phases] == ["baseline", "training", "retention", "transfer"]
    assert plan.phase("training").trials == 3 and plan.phase("transfer").task == "maze-transfer"


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace('group = "single"', 'group = "dots"'), "participant 'P2' is in group 'dots', which the plan does not define"),
        (lambda t: t.replace('id = "P2"', 'id = "P1"'), "participant 'P1' is listed 2 times"),
        (lambda t: t.replace('id = "P2"', 'id = "../P2"'), "participants.1.id"),
        (lambda t: t.replace('task = "maze-transfer"', 'task = "labyrinth"'), "phases.2.task"),
        (lambda t: t.replace('name = "transfer"', 'name = "baseline"'), "phase 'baseline' appears 2 times"),
        (lambda t: t.replace('name = "baseline"', 'name = "retention"'), "phases must run in the order"),
        (lambda t: t.replace('["sus"]', '["sus", "sus"]'), "lists questionnaire 'sus' twice"),
        (lambda t: t.replace('["sus"]', '["mood"]'), "phases.1.questionnaires.0"),
        (lambda t: t.replace("trials = 3", "trials = 0"), "phases.1.trials"),
        (lambda t: t.replace('display = "single"', 'display = "hologram"'), "groups.single.display"),
        (lambda t: t + "\ncolour = 'red'\n", "colour: Extra inputs are not permitted"),
        (lambda t: t.replace('study_id = "s1"', "study_id = "), "not valid TOML"),
    ],
)
def test_bad_plans_are_refused_naming_the_problem(edit, message):
    with pytest.raises(InvalidInputError, match=message.replace("(", r"\(").replace(".", r"\.")):
        parse_plan(edit(GOOD))


def test_file_names_round_trip():
    assert parse_name(session_name("P01", "training", 2)) == ("P01", "training", "2")
    assert parse_name(questionnaire_name("P01", "retention", "nasa_tlx")) == ("P01", "retention", "nasa_tlx")
    for bad in ("P01.training.x.mcap", "P01.after-training.mood.mcap", "P01.lunch.1.mcap", "notes.txt", "a.b.c.d.mcap"):
        assert parse_name(bad) is None
