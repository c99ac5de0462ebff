"""One settings model: the learner's own settings are the header's, version 1 headers
read with their old meanings, and every command records the settings it was given."""

from __future__ import annotations

from pathlib import Path

import pytest

from learner.entropy import EntropyWeights
from learner.settings import GuidanceSettings, LearnerSettings, SettingsError
from lfdlog.cli import main
from lfdlog.events import SessionStarted
from lfdlog.store.reader import SessionReader
from lfdlog.store.verdict import verify
from lfdlog.upcasts import V1_GUIDANCE, V1_LEARNER, V2_LEARNER

ROOT = Path(__file__).resolve().parents[1]
V1_FILES = [ROOT / "tests/data/example_v01.mcap", ROOT / "tests/data/golden_session.mcap", ROOT / "sessions/example.mcap"]


def header_of(path: Path) -> SessionStarted:
    return next(iter(SessionReader(path, warn=False).events()))  # type: ignore[return-value]


def test_the_header_holds_the_learners_own_settings() -> None:
    import lfdlog.events as events

    assert SessionStarted.model_fields["learner"].annotation is LearnerSettings
    assert SessionStarted.model_fields["guidance"].annotation is GuidanceSettings
    assert not hasattr(events, "LearnerConfig") and not hasattr(events, "GuidanceConfig")
    # Every field of the version 1 types has its old meaning written out, no more, no less;
    # the fields version 3 added, by version 2's upcaster.
    assert not set(V1_LEARNER) & set(V2_LEARNER)
    assert set(V1_LEARNER) | set(V2_LEARNER) == set(LearnerSettings.model_fields)
    assert set(V1_GUIDANCE) == set(GuidanceSettings.model_fields)
    LearnerSettings(**V1_LEARNER), GuidanceSettings(**V1_GUIDANCE)  # and they are settings this version runs
    LearnerSettings(**V2_LEARNER)


@pytest.mark.parametrize("path", V1_FILES, ids=lambda p: p.name)
def test_a_version_1_header_reads_with_its_old_meanings_and_still_verifies(path: Path) -> None:
    assert verify(path)[1] is None  # the hash covers the stored bytes, not the upcast form
    stored = next(iter(SessionReader(path, warn=False).stored())).stored
    assert stored["schema_version"] == 1
    header = header_of(path)
    assert header.schema_version == 3
    assert header.learner.family == "tpgmm" and header.robot is None and header.imported_from is None
    for name, old in (("learner", {**V1_LEARNER, **V2_LEARNER}), ("guidance", V1_GUIDANCE)):
        got = getattr(header, name).model_dump(mode="json")
        for key, value in got.items():
            # What the file holds, as held; what it lacks, as version 1 meant it.
            assert value == stored[name].get(key, old[key]), (name, key)
    if "search" not in stored["learner"]:  # 0.1's files: fitted from scratch, the paper's formula, grid maximum
        assert (header.learner.search, header.learner.k_grow, header.learner.warm_at_cap) == ("scratch", 0, "scratch")
        assert (header.guidance.formula, header.guidance.normalisation, header.guidance.heuristic, header.guidance.proxy) == \
            ("paper", "grid_max", "radius", "planner")


def test_a_version_2_header_reads_as_a_tp_gmm_and_a_newer_one_is_refused_as_newer() -> None:
    from lfdlog.codec import decode, encode, raw
    from lfdlog.errors import NewerVersionError
    from lfdlog.mapping import session_header
    from learner.tasks import builtin_task

    stored = raw(encode(session_header(builtin_task("maze"), LearnerSettings(), GuidanceSettings())))
    assert stored["schema_version"] == 3 and stored["learner"]["family"] == "tpgmm"
    v2 = {**stored, "schema_version": 2, "learner": {k: v for k, v in stored["learner"].items() if k not in V2_LEARNER}}
    v2.pop("robot", None), v2.pop("imported_from", None)
    header = decode(v2)
    assert header.schema_version == 3 and header.learner == LearnerSettings()
    # The upcast writes the version 2 meaning out (not left to today's defaults, which may change).
    from lfdlog.codec import upcast

    assert {k: upcast(dict(v2))["learner"][k] for k in V2_LEARNER} == V2_LEARNER
    # A version 2 lfdlog reading a version 3 file says it is newer; so does this one of a version 4 header.
    with pytest.raises(NewerVersionError, match="SessionStarted schema version 4 is newer"):
        decode({**stored, "schema_version": 4})


def test_settings_are_checked_with_a_sentence_naming_the_field() -> None:
    for bad, words in (({"k_cap": 10**9}, "k_cap must be at most"), ({"k_grow": True}, "k_grow: must be a whole number"),
                       ({"reg": "small"}, "reg: must be a number"), ({"kcap": 4}, "kcap: Extra inputs are not permitted")):
        with pytest.raises(SettingsError, match=words):
            LearnerSettings(**bad)
    with pytest.raises(SettingsError, match="weights: entropy weights must be non-negative"):
        GuidanceSettings(weights=(1, -1, 1))
    g = GuidanceSettings(weights=[1, 2, 3])
    assert g.weights == EntropyWeights(1, 2, 3) and g.model_dump(mode="json")["weights"] == [1.0, 2.0, 3.0]
    with pytest.raises(SettingsError, match="warm_at_cap must be one of"):
        LearnerSettings().replace(warm_at_cap="grow")


GIVEN = ["--weights", "1,2,0.5", "--formula", "paper", "--normalisation", "grid_max", "--heuristic", "radius",
         "--proxy", "planner", "--rule", "heuristic", "--k-range", "1,5", "--k-grow", "2", "--search", "scratch"]
WANT_LEARNER = LearnerSettings(k_range=(1, 5), k_grow=2, search="scratch")
WANT_GUIDANCE = GuidanceSettings(weights=(1, 2, 0.5), formula="paper", normalisation="grid_max", heuristic="radius",
                                 proxy="planner", rule="heuristic")


def test_simulate_and_rescore_record_the_settings_they_were_given(maze_libraries, tmp_path) -> None:
    _, cache, _ = maze_libraries
    out = tmp_path / "sim.mcap"
    assert main(["simulate", "--out", str(out), "--max-demos", "2", "--source", "expert", "--cache", str(cache.folder),
                 "--unsigned", "--quiet", *GIVEN]) == 0
    header = header_of(out)
    assert (header.learner, header.guidance) == (WANT_LEARNER, WANT_GUIDANCE)
    again = tmp_path / "re.mcap"
    assert main(["rescore", str(out), "--out", str(again), "--formula", "binary", "--unsigned", "--quiet"]) == 0
    new = header_of(again)
    assert new.learner == WANT_LEARNER and new.guidance == WANT_GUIDANCE.replace(formula="binary")
    assert new.derived_from is not None and new.schema_version == 3


def test_a_study_records_its_plans_settings(maze_libraries, tmp_path) -> None:
    from lfdlog.study.run import run_study

    plan = tmp_path / "plan.toml"
    plan.write_text('study_id = "s1"\nmax_demos = 2\nk_max = 3\nseed = 0\nsimulated_qualities = ["human"]\n'
                    '[groups.single]\ndisplay = "single"\n[[phases]]\nname = "training"\ntask = "maze"\n'
                    '[[participants]]\nid = "P1"\ngroup = "single"\n')
    _, cache, _ = maze_libraries
    run_study(plan, tmp_path / "study", cache=cache)
    headers = [header_of(p) for p in sorted((tmp_path / "study").rglob("*.mcap"))]
    assert headers
    for h in headers:
        assert h.learner == LearnerSettings(k_range=(1, 3)) and h.guidance == GuidanceSettings(display="single")


# ---------------------------------------------------------------------- settings files

FILE = """
[learner]
k_cap = 30
warm_new = [0, 2]
warm_at_cap = "stay"
k_range = [1, 4]

[guidance]
formula = "binary"
proxy = "planner"
weights = [1, 0.5, 2]
"""
FROM_FILE = (LearnerSettings(k_cap=30, warm_new=(0, 2), warm_at_cap="stay", k_range=(1, 4)),
             GuidanceSettings(formula="binary", proxy="planner", weights=(1, 0.5, 2)))


def test_a_settings_file_reaches_the_header_flags_override_it_and_info_round_trips(maze_libraries, tmp_path, capsys) -> None:
    _, cache, _ = maze_libraries
    (tmp_path / "s.toml").write_text(FILE)
    common = ["--max-demos", "2", "--source", "expert", "--cache", str(cache.folder), "--unsigned", "--quiet"]
    assert main(["simulate", "--out", str(tmp_path / "a.mcap"), "--settings", str(tmp_path / "s.toml"), *common]) == 0
    h = header_of(tmp_path / "a.mcap")
    assert (h.learner, h.guidance) == FROM_FILE
    assert main(["simulate", "--out", str(tmp_path / "b.mcap"), "--settings", str(tmp_path / "s.toml"), "--formula", "paper",
                 "--k-range", "1,3", *common]) == 0
    h = header_of(tmp_path / "b.mcap")
    assert (h.learner, h.guidance) == (FROM_FILE[0].replace(k_range=(1, 3)), FROM_FILE[1].replace(formula="paper"))
    # info prints a session's settings as a settings file: fed back, the same settings.
    capsys.readouterr()
    assert main(["info", str(tmp_path / "b.mcap"), "--settings"]) == 0
    (tmp_path / "b.toml").write_text(capsys.readouterr().out)
    assert main(["simulate", "--out", str(tmp_path / "c.mcap"), "--settings", str(tmp_path / "b.toml"), *common]) == 0
    c = header_of(tmp_path / "c.mcap")
    assert (c.learner, c.guidance) == (h.learner, h.guidance)
    # An old session's settings, made explicit by the upcaster, round-trip too.
    capsys.readouterr()
    assert main(["info", str(V1_FILES[0]), "--settings"]) == 0
    (tmp_path / "v1.toml").write_text(capsys.readouterr().out)
    from lfdlog.settings_file import read_settings_file

    tables = read_settings_file(tmp_path / "v1.toml")
    assert LearnerSettings(**tables["learner"]) == header_of(V1_FILES[0]).learner
    assert GuidanceSettings(**tables["guidance"]) == header_of(V1_FILES[0]).guidance
    # rescore: the session's settings under the file under the options.
    (tmp_path / "r.toml").write_text('[guidance]\nformula = "grid"\nrule = "heuristic"\n')
    assert main(["rescore", str(tmp_path / "a.mcap"), "--out", str(tmp_path / "r.mcap"), "--settings", str(tmp_path / "r.toml"),
                 "--rule", "corners", "--unsigned", "--quiet"]) == 0
    r = header_of(tmp_path / "r.mcap")
    assert r.learner == FROM_FILE[0] and r.guidance == FROM_FILE[1].replace(formula="grid", rule="corners")


def test_the_experiment_runs_with_a_settings_file(maze_libraries, tmp_path) -> None:
    import json

    _, cache, _ = maze_libraries
    (tmp_path / "s.toml").write_text('[learner]\nk_range = [1, 3]\nwarm_at_cap = "stay"\n[guidance]\nnormalisation = "tolerance"\n')
    out = tmp_path / "e.json"
    assert main(["experiment", "--settings", str(tmp_path / "s.toml"), "--rules", "entropy", "--sources", "expert", "--seeds", "0",
                 "--points", "1", "--max-demos", "2", "--cache", str(cache.folder), "--json", str(out), "--quiet", "--k-grow", "0"]) == 0
    report = json.loads(out.read_text())["settings"]
    assert report["learner"] == LearnerSettings(k_range=(1, 3), warm_at_cap="stay", k_grow=0).model_dump(mode="json")
    assert report["guidance"] == GuidanceSettings(normalisation="tolerance").model_dump(mode="json")


@pytest.mark.parametrize("text, words", [
    ('[learner]\nkcap = 3\n', "unknown key 'kcap' in [learner]"),
    ('[learner]\nk_cap = "forty"\n', "[learner]: k_cap: must be a whole number"),
    ('[learner]\nk_cap = 1000\n', "[learner]: k_cap must be at most 200"),
    ('[guidance]\nformula = "renyi"\n', "[guidance]: entropy formula must be one of"),
    ('[guidance]\nweights = [1, 2]\n', "[guidance]: weights: must be three numbers"),
    ('[teacher]\nseed = 3\n', "unknown table or key 'teacher'"),
    ('learner = 3\n', "'learner' must be a table"),
    ('[learner\n', "not valid TOML"),
])
def test_a_bad_settings_file_is_a_sentence_naming_the_key(tmp_path, capsys, text, words) -> None:
    (tmp_path / "bad.toml").write_text(text)
    capsys.readouterr()
    assert main(["simulate", "--out", str(tmp_path / "x.mcap"), "--settings", str(tmp_path / "bad.toml"), "--unsigned", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err, err
    assert not (tmp_path / "x.mcap").exists()


def test_a_settings_file_that_is_no_file_or_too_big_is_refused(tmp_path, capsys) -> None:
    import os

    from lfdlog.settings_file import MAX_SETTINGS_BYTES

    os.mkfifo(tmp_path / "pipe")  # opening it to read would wait for a writer forever
    (tmp_path / "big.toml").write_text("#" * (MAX_SETTINGS_BYTES + 1))
    for name, words in (("pipe", "is a named pipe"), (".", "is a folder"), ("big.toml", "a settings file is at most"),
                        ("missing.toml", "cannot be read")):
        capsys.readouterr()
        assert main(["simulate", "--out", str(tmp_path / "x.mcap"), "--settings", str(tmp_path / name), "--unsigned", "--quiet"]) == 2
        assert words in capsys.readouterr().err, name
    if os.path.exists("/dev/zero"):
        assert main(["simulate", "--out", str(tmp_path / "x.mcap"), "--settings", "/dev/zero", "--unsigned", "--quiet"]) == 2
        assert "not a regular file" in capsys.readouterr().err


def test_live_says_demos_is_deprecated_for_max_demos(capsys) -> None:
    from lfdlog.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["live", "--demos", "2"])
    assert args.max_demos == 2 and "--demos is deprecated, use --max-demos" in capsys.readouterr().err
    assert parser.parse_args(["live", "--max-demos", "4"]).max_demos == 4
    assert parser.parse_args(["live"]).max_demos == 3
    assert parser.parse_args(["live", "--settings", "x.toml"]).settings == "x.toml"


def test_rescore_names_a_bad_setting_of_its_file(tmp_path, capsys) -> None:
    for text, words in (('[learner]\nk_cap = 1000\n', "the new settings are refused: k_cap must be at most 200"),
                        ('[guidance]\nweights = "1,1,1"\n', "the new settings are refused: weights: must be three numbers"),
                        ('[guidance]\nrules = "corners"\n', "unknown key 'rules' in [guidance]")):
        (tmp_path / "bad.toml").write_text(text)
        capsys.readouterr()
        assert main(["rescore", str(V1_FILES[1]), "--out", str(tmp_path / "x.mcap"), "--settings", str(tmp_path / "bad.toml"),
                     "--unsigned", "--quiet"]) == 2
        assert words in capsys.readouterr().err
        assert not (tmp_path / "x.mcap").exists()
