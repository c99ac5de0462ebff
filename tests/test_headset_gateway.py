"""The headset gateway without a browser: its HTTP pages and its websocket protocol
(``bridges/headset/PROTOCOL.md``) against a real session service over real Zenoh."""

from __future__ import annotations

import asyncio
import json
import socket
import urllib.error
import urllib.request

import pytest

from bridges.headset.gateway import HeadsetGateway
from bridges.headset.messages import parse_resume
from bridges.keys import Keys
from bridges.net import open_session
from bridges.service import SessionService

from .waiting import GENEROUS_S, wait_until


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def gateway(tmp_path, maze_libraries):
    task = maze_libraries[0]
    port = _free_port()
    keys = Keys("gw000001")
    zs_service = open_session([f"tcp/127.0.0.1:{port}"])
    zs_gateway = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    service = SessionService(zs_service, keys, tmp_path / "gw.mcap", task)
    gw = HeadsetGateway(zs_gateway, keys, port=0)
    gw.start(catch_up_timeout_s=5)
    assert gw.follower.caught_up.wait(GENEROUS_S)
    closed: list[bool] = []
    try:
        yield gw, service, closed
    finally:
        gw.close()
        if not closed:
            service.close()
        zs_gateway.close()
        zs_service.close()


def test_pages_and_not_found(gateway) -> None:
    gw, _, _ = gateway
    with urllib.request.urlopen(gw.url, timeout=5) as r:
        assert r.status == 200 and r.headers["Content-Type"].startswith("text/html") and b"lfdlog headset" in r.read()
    with urllib.request.urlopen(gw.url + "headset.js", timeout=5) as r:
        assert r.headers["Content-Type"].startswith("text/javascript")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(gw.url + "../../etc/passwd", timeout=5)
    assert err.value.code == 404
    err.value.close()


def test_resume_protocol(gateway) -> None:
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    gw, service, closed = gateway
    ws_url = f"ws://127.0.0.1:{gw.port}/ws"

    async def talk() -> None:
        async with connect(ws_url) as ws:
            hello = json.loads(await ws.recv())
            assert hello == {"type": "hello", "v": 1, "session_id": "gw000001", "n_known": 1}
            await ws.send(json.dumps({"type": "resume", "after": -1}))
            first = json.loads(await ws.recv())
            assert (first["n"], first["seq"], first["kind"]) == (0, 0, "SessionStarted") and first["display"] == "heatmap"
            assert first["entropy_max"] > 0 and isinstance(first["time_ns"], str)
        async with connect(ws_url) as ws:  # resumes after the one it had: nothing more yet
            await ws.recv()
            await ws.send(json.dumps({"type": "resume", "after": 0}))
            with pytest.raises(TimeoutError):
                await asyncio.wait_for(ws.recv(), 1.0)
            service.close("stopped by the test")  # SessionEnded arrives live, as n = 1
            closed.append(True)
            end = json.loads(await asyncio.wait_for(ws.recv(), GENEROUS_S))
            assert (end["n"], end["kind"], end["reason"]) == (1, "SessionEnded", "stopped by the test")
        async with connect(ws_url) as ws:
            await ws.recv()
            await ws.send("not json")
            with pytest.raises(ConnectionClosed) as refused:
                await asyncio.wait_for(ws.recv(), 5.0)
            assert refused.value.rcvd.code == 1008

    asyncio.run(talk())
    assert gw.ended.is_set()


@pytest.mark.parametrize("text", ['{"type": "resume", "after": true}', '{"type": "resume", "after": -2}', '[1]', '{"type": "x"}', "\xff"])
def test_bad_resume_requests(text) -> None:
    with pytest.raises(ValueError):
        parse_resume(text)
    assert parse_resume('{"type": "resume"}') == -1


def test_reports_through_the_gateway_flood_and_oversize(tmp_path, maze_libraries) -> None:
    """A client's reports over the websocket: a calibration is signed, recorded and comes
    back as an event; a flood is cut by the gateway's rate bound (the rest the service
    refuses: those drawings name no evaluation); an oversize frame closes only that
    connection; the gateway and the session go on."""
    import threading
    import time

    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    from lfdlog.events import HeadsetCalibrated
    from lfdlog.signing import HostKey
    from lfdlog.store.reader import SessionReader

    task = maze_libraries[0]
    port, keys, key = _free_port(), Keys("gw000002"), HostKey.generate()
    zs_service, zs_gateway = open_session([f"tcp/127.0.0.1:{port}"]), open_session(connect=[f"tcp/127.0.0.1:{port}"])
    service = SessionService(zs_service, keys, tmp_path / "gw2.mcap", task, headset_key=key.public_key, log=lambda m: None)
    runner = threading.Thread(target=service.run, daemon=True)
    runner.start()
    gw = HeadsetGateway(zs_gateway, keys, port=0, key=key, log=lambda m: None)
    gw.start(catch_up_timeout_s=5)
    assert gw.follower.caught_up.wait(GENEROUS_S)
    calibration = {"type": "calibrated", "method": "hit-test", "position": [0.1, 0.7, -0.4], "orientation": [0, 0.6, 0, 0.8]}
    flood = {"type": "drew", "seq": 0, "display": "outcomes", "evaluation_seq": 0}

    async def intrude() -> list[dict]:
        """Pages without the headset's link: another site's (refused at the handshake),
        one without the token and one with a wrong token (they only watch)."""
        from websockets.exceptions import InvalidStatus

        with pytest.raises(InvalidStatus) as refused:
            async with connect(f"ws://127.0.0.1:{gw.port}/ws?token={gw.report_token}", origin="http://evil.example"):
                pass
        assert refused.value.response.status_code == 403
        out = []
        for path in ("/ws", "/ws?token=" + "x" * len(gw.report_token)):
            async with connect(f"ws://127.0.0.1:{gw.port}{path}") as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "resume", "after": -1}))
                await ws.recv()
                await ws.send(json.dumps(calibration))
                out.append(json.loads(await asyncio.wait_for(ws.recv(), GENEROUS_S)))
        return out

    took = {}

    async def talk() -> list[dict]:
        t0 = time.monotonic()
        async with connect(f"ws://127.0.0.1:{gw.port}/ws?token={gw.report_token}") as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "resume", "after": -1}))
            assert json.loads(await ws.recv())["kind"] == "SessionStarted"
            await ws.send(json.dumps(calibration))
            back = json.loads(await asyncio.wait_for(ws.recv(), GENEROUS_S))
            assert back["kind"] == "HeadsetCalibrated" and back["position"] == calibration["position"] and back["n"] == 1
            for _ in range(100):
                await ws.send(json.dumps(flood))
            refusals = []
            while len(refusals) < 60:
                refusals.append(json.loads(await asyncio.wait_for(ws.recv(), GENEROUS_S)))
            await ws.send("x" * 5000)
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    await asyncio.wait_for(ws.recv(), GENEROUS_S)
            assert closed.value.rcvd.code == 1009  # message too big
            took["s"] = time.monotonic() - t0  # the connection's bucket lived no longer than this
        async with connect(f"ws://127.0.0.1:{gw.port}/ws") as ws:  # still serving
            assert json.loads(await ws.recv())["n_known"] == 2
        return refusals

    try:
        watchers = asyncio.run(intrude())
        assert [(r["type"], r["reason"]) for r in watchers] == [("refused", "not_headset")] * 2, watchers
        assert gw.reports_sent["calibrated"] == 0
        refusals = asyncio.run(talk())
        assert {r["reason"] for r in refusals} == {"rate_limited"}
        wait_until(lambda: service.dropped_by_reason.get("refused", 0) >= gw.reports_sent["drew"], "the service's refusals of the forwarded drawings")
        deadline = time.monotonic() + GENEROUS_S  # the gateway sends its refusal counts when they changed
        while time.monotonic() < deadline and service.headset_refused != dict(sorted(gw.reports_refused.items())):
            time.sleep(0.05)
    finally:
        service.stop()
        runner.join(10)
        gw.close()
        service.close()
        zs_gateway.close()
        zs_service.close()
    # The calibration took one of the burst of 30; the flood refills at 10/s while it is read.
    assert 29 <= gw.reports_sent["drew"] <= 29 + 10 * took["s"] + 1, (gw.reports_sent["drew"], took)
    assert gw.reports_refused["rate_limited"] == 100 - gw.reports_sent["drew"]
    assert gw.reports_refused["not_headset"] == 2
    assert dict(service.dropped_by_reason) == {"refused": gw.reports_sent["drew"]}
    assert sum(isinstance(e, HeadsetCalibrated) for e in SessionReader(tmp_path / "gw2.mcap").events()) == 1
    # The gateway's refusals are in the session's end event, by reason (signed by the headset host).
    ended = list(SessionReader(tmp_path / "gw2.mcap").events(kinds=["SessionEnded"]))[0]
    assert ended.headset_refused_by_reason == {"not_headset": 2, "rate_limited": gw.reports_refused["rate_limited"]}


@pytest.mark.parametrize("text, reason", [
    ('{"type": ["calibrated"]}', "invalid"), ('{"type": {"a": 1}}', "invalid"), ("[]", "not_object"), ("\xff\xfe", "not_json"),
    ('{"type": "calibrated", "method": "hit-test", "position": [0, 0, 0], "orientation": [0, 0, 0, 1], "signature": "' + "0" * 128 + '"}', "invalid"),
    ('{"type": "drew", "seq": 1, "display": "outcomes", "evaluation_seq": 1, "x": ' + "[" * 50 + "]" * 50 + "}", "too_deep"),
    ('{"type": "calibrated", "method": "hit-test", "position": [0, 0, 1e999], "orientation": [0, 0, 0, 1]}', "non_finite"),
])
def test_hostile_report_frames(text, reason) -> None:
    from bridges.headset.messages import parse_report
    from lfdlog.wire import WireError

    with pytest.raises(WireError) as err:
        parse_report(text, 1)
    assert err.value.reason.value == reason, str(err.value)


def test_a_reporting_gateway_beyond_this_machine_needs_https() -> None:
    """The report token would cross the network in clear (and WebXR needs https beyond
    localhost): a gateway with a key refuses to bind beyond loopback without TLS; a
    watch-only gateway, or loopback, is fine."""
    from bridges.endpoints import is_loopback
    from lfdlog.errors import InvalidInputError
    from lfdlog.signing import HostKey

    key = HostKey.generate()
    for host in ("0.0.0.0", "192.168.1.20", "::", "headset.lab"):
        with pytest.raises(InvalidInputError, match="over plain http: its report token"):
            HeadsetGateway(None, Keys("gw000009"), host=host, key=key)
        HeadsetGateway(None, Keys("gw000009"), host=host)  # watch only: nothing to sign
    for host in ("", "0", "::", "127.1", "localhost.evil", "::ffff:10.0.0.1"):
        assert not is_loopback(host), host
    for host in ("127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost", "LOCALHOST", "localhost.", "::ffff:127.0.0.1"):
        assert is_loopback(host)
        HeadsetGateway(None, Keys("gw000009"), host=host, key=key)


def test_of_two_pages_with_the_headsets_link_the_one_opened_last_reports() -> None:
    """A laptop that previews the headset's link takes reporting over while it is open and
    hands it back when it closes; a page's reconnect keeps its place (two open pages do not
    take turns); a page that names no id is a new page each time."""
    from websockets.asyncio.client import connect

    from lfdlog.signing import HostKey

    port, keys = _free_port(), Keys("gw000010")
    zs = open_session([f"tcp/127.0.0.1:{port}"])
    gw = HeadsetGateway(zs, keys, port=0, key=HostKey.generate(), log=lambda m: None)
    gw.start(catch_up_timeout_s=1)
    calibration = {"type": "calibrated", "method": "hit-test", "position": [0.1, 0.7, -0.4], "orientation": [0, 0.6, 0, 0.8]}

    async def page(page_id: str | None):
        n = gw._n_connections_reporting
        ws = await connect(f"ws://127.0.0.1:{gw.port}/ws?token={gw.report_token}")
        await ws.recv()  # hello
        await ws.send(json.dumps({"type": "resume", "after": -1} | ({"page": page_id} if page_id else {})))
        while gw._n_connections_reporting == n:  # the gateway has taken its resume
            await asyncio.sleep(0.01)
        return ws

    async def reports(ws) -> str:
        """Send a calibration: 'sent', or the refusal's reason."""
        before = gw.reports_sent["calibrated"]
        await ws.send(json.dumps(calibration))
        try:
            return json.loads(await asyncio.wait_for(ws.recv(), 1.0))["reason"]
        except TimeoutError:
            assert gw.reports_sent["calibrated"] == before + 1
            return "sent"

    async def scenario() -> list[str]:
        out = []
        headset = await page("headset1")
        laptop = await page("laptop1")
        out += [await reports(headset), await reports(laptop)]  # the laptop, opened later, reports
        await laptop.close()
        await asyncio.sleep(0.2)
        out.append(await reports(headset))  # handed back
        other = await page("other1")
        await headset.close()
        headset = await page("headset1")  # the headset reconnects: it keeps its earlier place
        out += [await reports(headset), await reports(other)]
        anonymous = await page(None)
        out.append(await reports(other))  # a page without an id is the newest
        for ws in (headset, other, anonymous):
            await ws.close()
        return out

    try:
        got = asyncio.run(scenario())
    finally:
        gw.close()
        zs.close()
    assert got == ["superseded", "sent", "sent", "superseded", "sent", "superseded"], got
    assert gw.reports_refused["superseded"] == 3 and gw.reports_sent["calibrated"] == 3


@pytest.mark.parametrize("text", ['{"type": "resume", "page": "a/b"}', '{"type": "resume", "page": 5}', '{"type": "resume", "page": "' + "x" * 65 + '"}'])
def test_a_resume_with_a_bad_page_id_is_refused(text) -> None:
    from bridges.headset.messages import parse_resume_request

    with pytest.raises(ValueError, match="page must be"):
        parse_resume_request(text)


def test_a_deep_resume_frame_is_refused_before_parsing(gateway, caplog) -> None:
    """A 1,900-deep frame (within the 4 KiB a frame may have) is counted deep before any
    parser sees it: the page is told why (1008), no RecursionError reaches the log."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    gw, _, _ = gateway
    deep = '{"type": "resume", "x": ' + "[" * 1900 + "]" * 1900 + "}"
    assert len(deep) < 4096

    async def talk() -> tuple[int, str]:
        async with connect(f"ws://127.0.0.1:{gw.port}/ws") as ws:
            await ws.recv()
            await ws.send(deep)
            with pytest.raises(ConnectionClosed) as refused:
                await asyncio.wait_for(ws.recv(), 10.0)
            return refused.value.rcvd.code, refused.value.rcvd.reason

    with caplog.at_level("DEBUG"):
        code, reason = asyncio.run(talk())
    assert code == 1008 and "deep" in reason, (code, reason)
    assert "RecursionError" not in caplog.text
