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
    gw.follower.caught_up.wait(10)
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
            end = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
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
