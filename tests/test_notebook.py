"""``lfdlog.open``: a session for analysis, its documented example run as written."""

from __future__ import annotations

import doctest
from pathlib import Path

import numpy as np
import pytest

import lfdlog
from lfdlog.errors import InvalidInputError

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests/data/golden_session.mcap"


def test_the_documented_example_runs(monkeypatch) -> None:
    import lfdlog.notebook

    monkeypatch.chdir(ROOT)  # the example names the file from the project's folder
    result = doctest.testmod(lfdlog.notebook, raise_on_error=False, verbose=False)
    assert result.attempted >= 6 and result.failed == 0, result


def test_a_table_holds_every_event_of_its_kind_typed() -> None:
    s = lfdlog.open(GOLDEN)
    evals = s.events("PolicyEvaluated")
    df = s.to_pandas("PolicyEvaluated")
    assert len(df) == len(evals) == 4
    assert df["seq"].tolist() == [e.seq for e in evals]
    np.testing.assert_allclose(df["efficacy"].to_numpy(), [e.efficacy for e in evals], rtol=0, atol=0)
    assert [tuple(x) for x in df["success"]] == [e.success for e in evals]
    assert str(df["time"].dtype) == "datetime64[ns, UTC]" and str(df["trajectories_sha256"].dtype) == "string"
    ended = s.to_pandas("SessionEnded")
    assert str(ended["efficacy"].dtype) == "Float64"  # may be None: nullable
    assert len(s.to_pandas("HeadsetDrew")) == 0  # a kind the session never had: no rows, the columns all the same
    assert "drawn_seq" in s.to_pandas("HeadsetDrew").columns
    assert s.header.kind == "SessionStarted" and s.events()[0] is s.header


def test_the_state_at_a_seq_is_the_replay_up_to_it() -> None:
    s = lfdlog.open(GOLDEN)
    evals = s.events("PolicyEvaluated")
    for e in evals:
        assert s.state_at(e.seq).evaluation == e
    assert s.state_at(0).evaluation is None and len(s.state_at(0).demos) == 0
    last = s.events()[-1].seq
    assert s.state_at(last).ended is not None
    for bad in (-1, last + 1, "3", True):
        with pytest.raises(InvalidInputError, match="seq must be a whole number"):
            s.state_at(bad)  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="unknown event kind 'Policy'"):
        s.to_pandas("Policy")
    with pytest.raises(InvalidInputError, match="no such session file"):
        lfdlog.open(ROOT / "nowhere.mcap")
