"""A ProMP session end to end: recorded with ``--learner promp``, its header naming the
family, its fits as ``PrimitiveFitted`` events; verified, replayed, re-scored (the same
decisions; re-scored under the other family, a new session with TP-GMM fits), viewed
(a real .rrd read back) and exported as a ROS 2 bag. The experiment names the learner."""

from __future__ import annotations

import json

import numpy as np
import pytest

from learner.assessment import reproduce_grid
from learner.settings import LearnerSettings
from learner.tasks import builtin_task
from lfdlog.cli import main
from lfdlog.mapping import promp
from lfdlog.replay import fold
from lfdlog.store.reader import SessionReader

from .test_viewer import read_rrd

SHELF = builtin_task("shelf")


@pytest.fixture(scope="module")
def promp_session(tmp_path_factory):
    """A short ProMP session on the 3-D shelf (expert demos, entropy rule, 4 demos)."""
    folder = tmp_path_factory.mktemp("promp")
    cache = tmp_path_factory.mktemp("promp-cache")
    path = folder / "promp.mcap"
    assert main(["simulate", "--task", "shelf", "--learner", "promp", "--source", "expert", "--max-demos", "4", "--start", "5",
                 "--out", str(path), "--cache", str(cache), "--unsigned", "--quiet"]) == 0
    return path, cache


def test_the_header_and_the_fits_name_the_family(promp_session, capsys) -> None:
    path, _ = promp_session
    events = list(SessionReader(path).events())
    header = events[0]
    assert header.learner.family == "promp" and header.schema_version == 3
    kinds = [e.kind for e in events]
    assert "ModelFitted" not in kinds and kinds.count("PrimitiveFitted") == 4
    state = fold(events)
    assert state.n_fits == 4 and state.model.kind == "PrimitiveFitted"
    # The stored fit reproduces what was scored: every distance to the drop-off as recorded.
    fit = [e for e in events if e.kind == "PrimitiveFitted"][-1]
    ev = state.evaluation
    assert ev.model_seq == fit.seq
    mean = reproduce_grid(promp(fit), SHELF, header.learner)
    goal = SHELF.goal.points()[0]
    np.testing.assert_allclose(np.linalg.norm(mean[:, -1] - goal, axis=1), ev.d_goal, rtol=1e-9, atol=1e-12)
    assert 5 <= fit.n_basis <= 25 and set(fit.bic) == {str(n) for n in range(5, 26)}
    capsys.readouterr()
    assert main(["verify", str(path)]) == 0 and "intact and complete" in capsys.readouterr().out
    assert main(["replay", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["model"]["n_basis"] == fit.n_basis and "n_components" not in summary["model"]


def test_rescore_reruns_it_and_the_other_family_makes_a_new_session(promp_session, tmp_path, capsys) -> None:
    path, _ = promp_session
    before = path.read_bytes()
    again = tmp_path / "again.mcap"
    capsys.readouterr()
    assert main(["rescore", str(path), "--out", str(again), "--unsigned", "--quiet"]) == 0
    assert "decisions identical" in capsys.readouterr().out
    other = tmp_path / "tpgmm.mcap"
    assert main(["rescore", str(path), "--learner", "tpgmm", "--out", str(other), "--unsigned", "--quiet"]) == 0
    events = list(SessionReader(other).events())
    assert events[0].learner.family == "tpgmm" and events[0].derived_from is not None
    kinds = [e.kind for e in events]
    assert "PrimitiveFitted" not in kinds and kinds.count("ModelFitted") >= 1
    assert path.read_bytes() == before  # the original is never touched


def test_the_view_draws_the_primitive_and_its_reproductions(promp_session, tmp_path) -> None:
    path, _ = promp_session
    out = tmp_path / "promp.rrd"
    assert main(["view", str(path), "--save", str(out)]) == 0
    _, rows = read_rrd(out)
    events = list(SessionReader(path).events())
    fits = [e for e in events if e.kind == "PrimitiveFitted"]
    evals = [e for e in events if e.kind == "PolicyEvaluated"]
    assert [r["Scalars:scalars"][0] for r in rows["/metrics/components/basis"]] == [f.n_basis for f in fits]
    comps = rows["/model/components"]
    assert len(comps) == len(fits) and all(len(c["Ellipsoids3D:centers"]) == f.n_basis for c, f in zip(comps, fits))
    goal = SHELF.goal.points()[0]
    for row, ev in zip(rows["/grid/reproductions"], evals):
        strips = [np.array(s) for s in row["LineStrips3D:strips"]]
        assert len(strips) == 24
        np.testing.assert_allclose([np.linalg.norm(s[-1] - goal) for s in strips], ev.d_goal, atol=1e-6)
    # The layout's titles say what is drawn: a ProMP's basis count and path, not GMM components.
    import rerun.chunk as rc

    reader = rc.RrdReader(out)
    names = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            names += [repr(batch.column(n).to_pylist()) for n in batch.schema.names if n.endswith(":display_name")]
    text = " ".join(names)
    assert "ProMP basis functions (BIC)" in text and "ProMP path" in text and "GMM" not in text


def test_the_bag_export_carries_its_reproductions(promp_session, tmp_path) -> None:
    from rosbags.highlevel import AnyReader

    path, _ = promp_session
    bag = tmp_path / "bag"
    assert main(["export", str(path), "--format", "rosbag2", "--out", str(bag)]) == 0
    with AnyReader([bag]) as reader:
        n = sum(1 for c, _, _ in reader.messages() if c.topic == "/lfdlog/reproductions")
    assert n == 4 * 24  # every evaluation's 24 paths


def test_the_experiment_names_the_learner_in_every_trial(tmp_path, capsys) -> None:
    out = tmp_path / "exp.json"
    assert main(["experiment", "--task", "maze", "--learner", "tpgmm,promp", "--rules", "entropy,random", "--sources", "expert",
                 "--seeds", "0", "--points", "2", "--max-demos", "3", "--jobs", "1", "--quiet", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert set(report["tasks"]) == {"maze/tpgmm", "maze/promp"}
    assert report["settings"]["learners"] == ["tpgmm", "promp"] and report["settings"]["learner"]["family"] == "tpgmm"
    assert {f: s["family"] for f, s in report["settings"]["learner_by_family"].items()} == {"tpgmm": "tpgmm", "promp": "promp"}
    for name, block in report["tasks"].items():
        assert block["task"] == "maze" and name == f"maze/{block['learner']}"
        assert {r["learner"] for r in block["trials"]} == {block["learner"]} and len(block["trials"]) == 4
    printed = capsys.readouterr().out
    assert "== task 'maze/promp'" in printed and "learner: ProMP" in printed
    # A ProMP's k_curve is its basis counts, within its range.
    assert all(5 <= k <= 25 for r in report["tasks"]["maze/promp"]["trials"] for k in r["k_curve"])


def test_a_bad_learner_is_refused_with_a_sentence(tmp_path, capsys) -> None:
    assert main(["experiment", "--learner", "gmm", "--quiet"]) == 2
    assert "unknown learner 'gmm'" in capsys.readouterr().err
    assert main(["simulate", "--learner", "promp", "--promp-basis", "200,300", "--out", str(tmp_path / "x.mcap"), "--unsigned"]) == 2
    err = capsys.readouterr().err
    assert "promp_basis" in err and "Traceback" not in err and not (tmp_path / "x.mcap").exists()
    LearnerSettings(family="promp")  # and the default range is one this version runs


def test_the_settings_file_chooses_the_family_and_the_options_override_it(tmp_path, capsys) -> None:
    settings = tmp_path / "s.toml"
    settings.write_text('[learner]\nfamily = "promp"\npromp_basis = [6, 12]\n')
    one = tmp_path / "one.mcap"
    assert main(["simulate", "--settings", str(settings), "--max-demos", "1", "--out", str(one), "--unsigned", "--quiet"]) == 0
    header = next(iter(SessionReader(one).events()))
    assert header.learner.family == "promp" and header.learner.promp_basis == (6, 12)
    two = tmp_path / "two.mcap"
    assert main(["simulate", "--settings", str(settings), "--learner", "tpgmm", "--max-demos", "1", "--out", str(two),
                 "--unsigned", "--quiet"]) == 0
    assert next(iter(SessionReader(two).events())).learner.family == "tpgmm"
    # info prints the settings as a file that runs the same learner again
    capsys.readouterr()
    assert main(["info", str(one), "--settings"]) == 0
    assert 'family = "promp"' in capsys.readouterr().out


def test_an_option_of_the_other_family_is_refused_not_ignored(promp_session, tmp_path, capsys) -> None:
    path, _ = promp_session
    for argv, words in (
        (["simulate", "--promp-basis", "5,10", "--out", str(tmp_path / "a.mcap"), "--unsigned"], "--promp-basis: an option of the promp learner"),
        (["simulate", "--learner", "promp", "--k-range", "1,4", "--search", "scratch", "--out", str(tmp_path / "b.mcap"), "--unsigned"],
         "--k-range, --search: an option of the tpgmm learner"),
        (["rescore", str(path), "--search", "scratch", "--out", str(tmp_path / "c.mcap"), "--unsigned"], "--search: an option of the tpgmm"),
        (["experiment", "--learner", "promp", "--k-grow", "0", "--quiet"], "--k-grow: an option of the tpgmm"),
    ):
        capsys.readouterr()
        assert main(argv) == 2, argv
        assert words in capsys.readouterr().err, argv
    assert not list(tmp_path.iterdir())
    # Both families run: each option reaches the one that reads it.
    out = tmp_path / "both.json"
    assert main(["experiment", "--learner", "tpgmm,promp", "--promp-basis", "6,9", "--k-grow", "0", "--rules", "entropy",
                 "--sources", "expert", "--seeds", "0", "--points", "1", "--max-demos", "2", "--jobs", "1", "--quiet", "--json", str(out)]) == 0
    by = json.loads(out.read_text())["settings"]["learner_by_family"]
    assert by["promp"]["promp_basis"] == [6, 9] and by["tpgmm"]["k_grow"] == 0


@pytest.mark.parametrize("forgery", ["not_positive_definite", "other_dimension"])
def test_a_forged_fit_is_refused_by_view_and_export_with_a_sentence(promp_session, tmp_path, capsys, forgery) -> None:
    """A re-chained copy whose last fit no ProMP of this task can have: view and the bag
    export say which event and why (exit 2), write nothing and leave the file as it was."""
    from lfdlog.store.writer import SessionWriter

    path, _ = promp_session
    events = list(SessionReader(path).events())
    last = max(i for i, e in enumerate(events) if e.kind == "PrimitiveFitted")
    fit = events[last]
    m = len(fit.weight_mean)
    if forgery == "not_positive_definite":
        bad = fit.model_copy(update={"weight_cov": tuple(tuple(-1.0 * (i == j) for j in range(m)) for i in range(m))})
    else:  # 2-D weights for the 3-D shelf
        n = fit.n_basis
        bad = fit.model_copy(update={"weight_mean": fit.weight_mean[: 2 * n],
                                     "weight_cov": tuple(row[: 2 * n] for row in fit.weight_cov[: 2 * n])})
    forged = tmp_path / "forged.mcap"
    with SessionWriter(forged, events[0].session_id) as w:
        for i, e in enumerate(events):
            w.append((bad if i == last else e).model_copy(update={"seq": 0, "hash": "", "session_id": ""}), e.time_ns)
    before = forged.read_bytes()
    for argv, out in ((["view", str(forged), "--save"], tmp_path / "v.rrd"), (["export", str(forged), "--format", "rosbag2", "--out"], tmp_path / "bag")):
        capsys.readouterr()
        assert main([*argv, str(out)]) == 2
        err = capsys.readouterr().err
        assert f"fit at seq {fit.seq}" in err and "Traceback" not in err, err
        assert not out.exists()
    assert forged.read_bytes() == before


def test_the_headset_feed_carries_a_primitive_fit(promp_session) -> None:
    from bridges.headset.messages import page_message

    path, _ = promp_session
    fit = next(e for e in SessionReader(path).events() if e.kind == "PrimitiveFitted")
    msg = json.loads(page_message(fit, 7))
    assert msg["kind"] == "PrimitiveFitted" and msg["n_basis"] == fit.n_basis and msg["demo_ids"] == list(fit.demo_ids)
    assert "weight_cov" not in msg  # the page gets what it shows, not the model


def test_a_basis_range_beyond_the_tasks_time_base_is_refused() -> None:
    from learner.assessment import check_for_task

    short = SHELF.model_copy(update={"n_samples": 3})
    with pytest.raises(ValueError, match="promp_basis starts at 5 basis functions, more than the task's 3 samples"):
        check_for_task(LearnerSettings(family="promp"), short)
    check_for_task(LearnerSettings(), short)  # a TP-GMM has no basis
