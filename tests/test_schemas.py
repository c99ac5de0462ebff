"""Each channel's embedded JSON Schema describes the stored form (issue 18, item 4):
every event kind of a fresh session validates with the ``jsonschema`` package against
its own channel's schema, as any reader would, and ``verify`` checks exactly that."""

from __future__ import annotations

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from learner.task import maze_task
from lfdlog.codec import stored_schema
from lfdlog.events import (
    EVENT_TYPES,
    CommandNotFollowed,
    DemonstrationDiscarded,
    DemonstrationRefused,
    GuidanceShown,
    HeadsetCalibrated,
    HeadsetDrew,
    PhaseChanged,
    PrimitiveFitted,
    QuestionnaireAnswered,
    SessionEnded,
    payload,
)
from lfdlog.signing import HostKey
from lfdlog.simulate import simulate
from lfdlog.store.reader import SessionReader
from lfdlog.store.recovery import recover
from lfdlog.store.verdict import check_session
from lfdlog.store.writer import SessionWriter
from tests.conftest import DATA

NOW = 1_765_700_000_000_000_000  # ns since the epoch: beyond 2**53, stored as a string under rule 2
KEY = "ab" * 32


@pytest.fixture(scope="module")
def every_kind(maze_libraries, tmp_path_factory):
    """A fresh signed session holding every event kind: a simulated teacher's session
    (the learner's events) with the other kinds appended around it."""
    _, cache, _ = maze_libraries
    tmp = tmp_path_factory.mktemp("schemas")
    sim = tmp / "sim.mcap"
    simulate(sim, maze_task(), "expert", seed=0, cache=cache, session_id="schema00", max_demos=3)
    events = [e for e in SessionReader(sim).events() if e.kind not in ("SessionEnded", "ChainSigned")]
    path = tmp / "every.mcap"
    with SessionWriter(path, "schema01", signer=HostKey.generate()) as w:
        t = NOW
        for e in events:
            t += 1_000_000
            w.append(type(e).model_validate(payload(e)), time_ns=t)
            if e.kind == "SessionStarted":
                w.sign_head()
        extra = [
            PhaseChanged(phase="retention", reason="test"),
            DemonstrationRefused(reason="too_large", message="61000 samples", n_bytes=40_000_000, n_samples=61_000, duration_s=610.0),
            DemonstrationDiscarded(demo_id=0, reason="botched"),
            GuidanceShown(display="single", evaluation_seq=3, entropy_seq=4, suggestion_seq=5, suggested_index=7),
            QuestionnaireAnswered(instrument="sus", after_phase="training", answers=(3.0,) * 10, score=50.0),
            HeadsetCalibrated(method="hit-test", reference_space="local-floor", position=(0.2, 0.75, -0.6),
                              orientation=(0.0, 0.0, 0.0, 1.0), headset_time_ns=NOW, public_key=KEY, signature="cd" * 64),
            HeadsetDrew(display="outcomes", drawn_seq=3, evaluation_seq=3, headset_time_ns=NOW + 5, public_key=KEY, signature="cd" * 64),
            PrimitiveFitted(demo_ids=(0,), n_basis=2, bic={"2": -812.5}, weight_mean=(0.1, 0.2, 0.3, 0.4),
                            weight_cov=tuple(tuple(1e-4 * (i == j) for j in range(4)) for i in range(4)), noise_var=1e-6),
            CommandNotFollowed(t_ns=NOW, sample=12, command_kind="velocity", command=(0.15, 0.0), limit="joint_velocity",
                               joints=("joint_a4",), value=(1.4,), bound=(1.308997,), followed=0.93, position=(0.2, 0.3)),
        ]
        for e in extra:
            t += 1_000_000
            w.append(e, time_ns=t)
        for i in range(3):
            w.add_sample("JoystickSampled", t + i, axes=(0.1, -0.2), buttons=(1, 0))
            w.add_sample("RobotStateSampled", t + i, position=(0.1, 0.2), velocity=(0.0, 0.0))
            w.add_sample("JointStateSampled", t + i, name=("j1", "j2"), position=(0.1, 0.2), velocity=(0.0, 0.0))
        w.append(SessionEnded(reason="done", n_demos=3, missed_samples={"JoystickSampled": 2}), time_ns=t + 10)
    return path


def messages(path):
    """(kind, stored message, its channel's schema) of every message, read with the mcap package."""
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            yield channel.topic.rsplit("/", 1)[-1], json.loads(message.data), json.loads(schema.data)


@pytest.fixture(scope="module")
def recovered_copy(every_kind, tmp_path_factory):
    """``every_kind`` recovered by a host with a key: the copy ends with a signed ``SessionRecovered``."""
    out = tmp_path_factory.mktemp("schemas-recovered") / "recovered.mcap"
    recover(every_kind, out, signer=HostKey.generate())
    return out


def test_every_kind_of_a_fresh_session_validates_against_its_embedded_schema(every_kind, recovered_copy) -> None:
    seen = set()
    for path in (every_kind, recovered_copy):
        for kind, stored, schema in messages(path):
            jsonschema.validators.validator_for(schema).check_schema(schema)
            jsonschema.validate(stored, schema)
            seen.add(kind)
    assert seen == set(EVENT_TYPES)  # SessionRecovered only in the recovered copy
    assert isinstance(next(messages(every_kind))[1]["time_ns"], str)  # the stored form the schema must accept
    v = check_session(every_kind)
    assert v.status == "intact" and v.legacy_schemas == 0, v.describe()


def test_a_schema_accepts_exactly_the_stored_integers() -> None:
    schema = stored_schema(EVENT_TYPES["JoystickSampled"])
    good = {"kind": "JoystickSampled", "time_ns": str(2**53), "t_ns": [str(NOW), 5, 2**53 - 1], "axes": [[0.5]]}
    jsonschema.validate(good, schema)
    for bad in ({"time_ns": NOW}, {"time_ns": str(2**53 - 1)}, {"time_ns": "12"}, {"time_ns": "-" + str(NOW)},
                {"time_ns": "0" + str(NOW)}, {"time_ns": str(NOW) + ".0"}, {"t_ns": ["x"]}, {"time_ns": True}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate({**good, **bad}, schema)
    # Under rule 1 an integer is a JSON integer, whatever its size.
    jsonschema.validate({**good, "time_ns": NOW, "t_ns": [NOW]}, stored_schema(EVENT_TYPES["JoystickSampled"], 1))


def test_verify_rejects_a_message_its_schema_rejects(tmp_path, every_kind) -> None:
    """A file whose embedded schema says otherwise than its (correctly hashed) messages."""
    from mcap.writer import Writer

    bad = tmp_path / "bad.mcap"
    with open(every_kind, "rb") as src, open(bad, "wb") as out:
        reader = make_reader(src)
        w = Writer(out)
        header = reader.get_header()
        w.start(profile=header.profile, library=header.library)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        ids: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            kind = channel.topic.rsplit("/", 1)[-1]
            if kind not in ids:
                data = json.loads(schema.data)
                if kind == "PolicyEvaluated":
                    data["properties"]["efficacy"] = {"type": "string"}  # a schema that misdescribes its messages
                sid = w.register_schema(name=kind, encoding="jsonschema", data=json.dumps(data).encode())
                ids[kind] = w.register_channel(topic=channel.topic, message_encoding="json", schema_id=sid)
            w.add_message(ids[kind], log_time=message.log_time, data=message.data, publish_time=message.publish_time,
                          sequence=message.sequence)
        w.finish()
    v = check_session(bad)
    assert v.status == "damaged" and "does not match its channel's JSON Schema at efficacy" in v.problem, v.describe()


def test_shipped_files_keep_verifying() -> None:
    """Rule 1 files (their schemas say integer, and integers are integers) validate as
    they are; a rule-2 file from before this version validates under its schema read
    the rule-2 way, and says so."""
    old = check_session(DATA / "golden_session.mcap")
    assert old.status == "intact" and old.legacy_schemas == 0
    example = check_session(DATA.parent.parent / "sessions" / "example.mcap")
    assert example.status == "intact" and example.legacy_schemas == example.n
    assert "read the canonical-rule-2 way" in example.describe()
