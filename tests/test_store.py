"""The MCAP store: round trips, durability, cut-off files, tampering, refusals."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from lfdlog.codec import canonical, decode, digest, encode, raw
from lfdlog.errors import InvalidInputError, NewerVersionError, NotASessionError, WriterBusyError
from lfdlog.events import GENESIS_HASH, JoystickSampled, PhaseChanged, SessionStarted
from lfdlog.store.file_format import FORMAT_VERSION
from lfdlog.store.reader import SessionReader
from lfdlog.store.recovery import recover
from lfdlog.store.verdict import verify
from lfdlog.store.writer import SessionWriter

ROOT = Path(__file__).resolve().parents[1]


def header() -> SessionStarted:
    return SessionStarted(tool_version="test", task={"name": "t"}, seed=3)


def write_session(path: Path, n_phases: int = 5, n_samples: int = 20) -> list:
    """Header, phase events, then joystick samples; returns the sealed non-sample events."""
    out = []
    with SessionWriter(path, "s1") as w:
        out.append(w.append(header(), time_ns=1_000))
        for i in range(n_phases):
            out.append(w.append(PhaseChanged(phase="training", reason=f"step {i}"), time_ns=2_000 + i))
        for i in range(n_samples):
            w.add_sample("JoystickSampled", 10_000 + i, sample_number=i, axes=(i / 10, -i / 10), buttons=(i % 2,))
    return out


def test_round_trip_and_chain(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    written = write_session(path)
    read = list(SessionReader(path).events())
    assert read[: len(written)] == written
    assert [e.seq for e in read] == list(range(len(read)))
    batches = read[len(written) :]
    assert batches and all(b.kind == "JoystickSampled" for b in batches)
    assert [t for b in batches for t in b.t_ns] == [10_000 + i for i in range(20)]
    assert [a for b in batches for a in b.axes] == [(i / 10, -i / 10) for i in range(20)]
    assert read[0].prev_hash == GENESIS_HASH
    assert all(b.prev_hash == a.hash for a, b in zip(read, read[1:]))
    assert all(e.hash == digest(e.model_dump(mode="json")) for e in read)
    assert verify(path)[1] is None
    # The plain mcap reader opens it, with a JSON Schema per channel and our metadata.
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == {"/lfdlog/SessionStarted", "/lfdlog/PhaseChanged", "/lfdlog/JoystickSampled"}
        assert all(s.encoding == "jsonschema" and b'"type": "object"' in s.data for s in summary.schemas.values())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["lfdlog"]["format_version"] == str(FORMAT_VERSION) and meta["lfdlog"]["session_id"] == "s1"
        assert reader.get_header().profile == "lfdlog"
        assert sum(1 for _ in reader.iter_messages()) == len(read)


def test_filters(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    write_session(path)
    r = SessionReader(path)
    assert [e.kind for e in r.events(kinds=["PhaseChanged"])] == ["PhaseChanged"] * 5
    assert [e.seq for e in r.events(seq=(3, 6))] == [3, 4, 5, 6]
    assert [e.seq for e in r.events(time_ns=(1_000, 2_001))] == [0, 1, 2]


def test_codec_is_canonical_and_refuses_nan() -> None:
    e = PhaseChanged(phase="training")
    from lfdlog.codec import seal

    sealed = seal(e, 0, "s", 5, GENESIS_HASH)
    data = encode(sealed)
    assert data == canonical(raw(data)) and decode(data) == sealed
    with pytest.raises(ValueError, match="NaN"):
        seal(JoystickSampled(t_ns=(1,), axes=((float("nan"),),)), 1, "s", 6, sealed.hash)


def test_one_writer_and_no_overwrite(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    with SessionWriter(path, "s1") as w:
        w.append(header())
        with pytest.raises(WriterBusyError, match="another writer"):
            SessionWriter(path, "s1")
    with pytest.raises(InvalidInputError, match="never rewritten"):
        SessionWriter(path, "s1")


def test_first_event_must_be_the_header(tmp_path) -> None:
    with SessionWriter(tmp_path / "s.mcap", "s1") as w:
        with pytest.raises(InvalidInputError, match="first event"):
            w.append(PhaseChanged(phase="training"))
        w.append(header())
        with pytest.raises(InvalidInputError, match="one SessionStarted"):
            w.append(header())
        with pytest.raises(InvalidInputError, match="device samples"):
            w.add_sample("PhaseChanged", 0, reason="x")
        w.add_sample("RobotStateSampled", 5, position=(0.1, 0.2))
        with pytest.raises(InvalidInputError, match="same fields"):
            w.add_sample("RobotStateSampled", 6, position=(0.1, 0.2), velocity=(0.0, 0.0))
    assert verify(tmp_path / "s.mcap")[1] is None


def test_joint_samples_carry_their_joints_names_per_batch(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    with SessionWriter(path, "s1") as w:
        w.append(header())
        with pytest.raises(InvalidInputError, match="joints' names"):
            w.add_sample("JointStateSampled", 1, position=(0.1,), velocity=(0.0,))
        with pytest.raises(InvalidInputError, match="distinct"):
            w.add_sample("JointStateSampled", 1, name=("a", "a"), position=(0.1, 0.2))
        with pytest.raises(InvalidInputError, match="no joint names"):
            w.add_sample("RobotStateSampled", 1, name=("a",), position=(0.1, 0.2))
        w.add_sample("JointStateSampled", 2, name=("a", "b"), position=(0.1, 0.2), velocity=(0.0, 0.5))
        w.add_sample("JointStateSampled", 3, name=("a", "b"), position=(0.2, 0.3), velocity=(0.0, 0.5))
        w.add_sample("JointStateSampled", 4, name=("c",), position=(1.0,), velocity=(0.0,))  # other joints: a new batch
    batches = [e for e in SessionReader(path).events() if e.kind == "JointStateSampled"]
    assert [(b.name, b.t_ns, b.position) for b in batches] == [
        (("a", "b"), (2, 3), ((0.1, 0.2), (0.2, 0.3))),
        (("c",), (4,), ((1.0,),)),
    ]
    assert verify(path)[1] is None


def test_samples_reach_the_disk_within_100ms(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    with SessionWriter(path, "s1") as w:
        w.append(header())
        w.add_sample("JoystickSampled", 1, axes=(0.5,))
        size_before = path.stat().st_size
        time.sleep(0.25)  # no further sample: the background flusher must write it
        n = sum(1 for _ in SessionReader(path).stored())
        assert n == 2 and path.stat().st_size > size_before


def test_killed_writer_loses_nothing_it_appended(tmp_path) -> None:
    path = tmp_path / "killed.mcap"
    log = tmp_path / "appended.txt"
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from lfdlog.store.writer import SessionWriter
        from lfdlog.events import SessionStarted, PhaseChanged
        w = SessionWriter({str(path)!r}, "k1")
        with open({str(log)!r}, "w") as log:
            e = w.append(SessionStarted(tool_version="t", task={{}}))
            log.write(f"{{e.seq}}\\n"); log.flush()
            i = 0
            while True:
                e = w.append(PhaseChanged(phase="training", reason="x" * (i % 300)))
                log.write(f"{{e.seq}}\\n"); log.flush()
                i += 1
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.time() + 30
        while time.time() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 200):
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    appended = [int(x) for x in log.read_text().split()]
    assert len(appended) >= 200
    reader = SessionReader(path)
    seqs = [e.seq for e in reader.events()]
    assert seqs[: len(appended)] == appended  # every event whose append returned is there
    assert reader.end is not None and not reader.end.complete
    n, problem, _ = verify(path)
    assert n >= len(appended)
    fixed = tmp_path / "fixed.mcap"
    copied, _, _ = recover(path, fixed)
    assert copied == len(seqs)
    assert verify(fixed)[1] is None
    with open(fixed, "rb") as fh:  # the plain reader opens the recovered file
        assert sum(1 for _ in make_reader(fh).iter_messages()) == copied + 1  # and its SessionRecovered record
    copy = list(SessionReader(fixed).events())
    assert [e.hash for e in copy[:copied]] == [e.hash for e in SessionReader(path).events()]
    assert [e.kind for e in copy[copied:]] == ["SessionRecovered"]  # the chain says it is a recovered copy (unsigned: no key given)


def rewrite(src: Path, dst: Path, order, chunked: bool = True) -> None:
    """Copy src's messages into dst in the given order of message indices (raw bytes kept)."""
    with open(src, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = list(reader.iter_messages())
    with open(dst, "wb") as out:
        w = Writer(out) if chunked else Writer(out, compression=CompressionType.NONE, use_chunking=False)
        w.start(profile="lfdlog", library="test")
        ids = {}
        for cid, ch in summary.channels.items():
            sc = summary.schemas[ch.schema_id]
            ids[cid] = w.register_channel(ch.topic, "json", w.register_schema(sc.name, sc.encoding, sc.data))
        for i in order:
            _, ch, m = msgs[i]
            w.add_message(ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def test_verify_names_where_a_file_was_tampered(tmp_path) -> None:
    src = tmp_path / "s.mcap"
    write_session(src, n_phases=8, n_samples=0)
    n = 9
    same = tmp_path / "same.mcap"
    rewrite(src, same, range(n))
    assert verify(same)[1] is None
    dropped = tmp_path / "dropped.mcap"
    rewrite(src, dropped, [i for i in range(n) if i != 4])
    assert verify(dropped)[1] == "expected seq 4, found seq 5"
    swapped = tmp_path / "swapped.mcap"
    rewrite(src, swapped, [0, 1, 2, 5, 4, 3, 6, 7, 8])
    assert verify(swapped)[1] == "expected seq 3, found seq 5"
    # Flip one byte inside an event: an unchunked copy (no chunk CRC), so only the hash can tell.
    plain = tmp_path / "plain.mcap"
    rewrite(src, plain, range(n), chunked=False)
    blob = bytearray(plain.read_bytes())
    at = blob.find(b"step 6")
    blob[at + 5] = ord("9")  # "step 6" -> "step 9" in seq 7
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(blob))
    n_ok, problem, _ = verify(flipped)
    assert n_ok == 7 and problem is not None and problem.startswith("seq 7")
    # A byte flipped inside a compressed chunk breaks the chunk: named by the last good seq.
    blob = bytearray(src.read_bytes())
    # Inside the compressed bytes of a chunk that holds events (not in a header field or an
    # index, which a run's other time stamps can move len // 3 into: the test was flaky).
    chunks = [r.data for r in StreamReader(io.BytesIO(bytes(blob)), emit_chunks=True).records if isinstance(r, Chunk) and len(r.data) > 64]
    at = blob.find(chunks[0])
    blob[at + len(chunks[0]) // 2] ^= 0xFF
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(blob))
    n_ok, problem, _ = verify(broken)
    assert problem is not None and n_ok < n and problem.startswith(f"seq {n_ok}")


def test_refusals_with_clear_messages(tmp_path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(NotASessionError, match="not an lfdlog session"):
        list(SessionReader(junk).events())
    other = tmp_path / "other.mcap"
    with open(other, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="x")
        sid = w.register_schema("A", "jsonschema", b"{}")
        w.add_message(w.register_channel("/camera", "json", sid), 0, b"{}", 0)
        w.finish()
    with pytest.raises(NotASessionError, match="not an lfdlog channel"):
        list(SessionReader(other).events())
    newer = tmp_path / "newer.mcap"
    with open(newer, "wb") as fh:
        w = Writer(fh)
        w.start(profile="lfdlog", library="future")
        w.add_metadata("lfdlog", {"format_version": str(FORMAT_VERSION + 1)})
        w.finish()
    with pytest.raises(NewerVersionError, match="upgrade lfdlog"):
        list(SessionReader(newer).events())
    with pytest.raises(InvalidInputError, match="no such session"):
        SessionReader(tmp_path / "missing.mcap")


def test_an_event_of_a_newer_schema_is_refused_as_newer_not_called_damaged(tmp_path, monkeypatch, capsys) -> None:
    """A header written by a newer lfdlog (schema version 4 here) is not damage: ``verify``
    says to upgrade (exit 2), as for a newer file format, and never "DAMAGED"."""
    from learner.tasks import builtin_task
    from lfdlog.cli import main
    from lfdlog.events import SessionEnded, SessionStarted
    from lfdlog.mapping import session_header
    from lfdlog.store.verdict import check_session

    path = tmp_path / "future.mcap"
    with monkeypatch.context() as m:
        m.setattr(SessionStarted, "SCHEMA_VERSION", 4)  # what a newer lfdlog would write
        with SessionWriter(path, "future01") as w:
            w.append(session_header(builtin_task("maze")), time_ns=1)
            w.append(SessionEnded(reason="done", n_demos=0), time_ns=2)
    with pytest.raises(NewerVersionError, match=r"future.mcap: seq 0: SessionStarted schema version 4 is newer"):
        check_session(path)
    capsys.readouterr()
    assert main(["verify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "newer than this lfdlog reads" in err and "upgrade lfdlog" in err and "DAMAGED" not in err.upper()
