"""The web viewer ``lfdlog view --serve`` starts, in Chromium: no request of the page
leaves 127.0.0.1 (Chromium's DevTools performance log: a request to any other host is
blocked by the page's Content-Security-Policy before it is sent)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
from urllib.parse import urlsplit

import pytest

from .browser import browser_paths, open_browser
from .conftest import DATA
from .test_bridges import free_port

LOCAL_SCHEMES = ("data", "blob", "chrome", "about")


def until(condition, timeout_s: float, what: str) -> None:
    deadline = time.time() + timeout_s
    while not condition():
        assert time.time() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(0.2)


def test_the_web_viewer_sends_no_request_beyond_loopback(tmp_path) -> None:
    if None in browser_paths():
        pytest.skip("chromium/chromedriver not installed (apt-get install -y chromium chromium-driver)")
    port, grpc = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "lfdlog.cli", "view", str(DATA / "golden_session.mcap"), "--serve", "--web-port", str(port), "--grpc-port", str(grpc)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    driver = None
    try:
        line = ""
        while "web viewer: open" not in line:
            line = proc.stdout.readline()
            assert line, f"view --serve printed no address: {proc.stderr.read()}"
        address = line.split("open ", 1)[1].split()[0]

        def page_up() -> bool:
            try:
                with urllib.request.urlopen(address, timeout=2) as r:
                    return "connect-src 'self' http://127.0.0.1:" in (r.headers.get("Content-Security-Policy") or "")
            except OSError:
                return False

        until(page_up, 60, "the web viewer's page with its policy")
        driver = open_browser(tmp_path / "profile", extra=("--enable-unsafe-swiftshader",), network_log=True)
        driver.get(address)
        requests: dict[str, str] = {}
        blocked: dict[str, str | None] = {}

        def read_log() -> bool:
            for entry in driver.get_log("performance"):
                m = json.loads(entry["message"])["message"]
                if m["method"] == "Network.requestWillBeSent":
                    requests[m["params"]["requestId"]] = m["params"]["request"]["url"]
                elif m["method"] == "Network.loadingFailed":
                    blocked[m["params"]["requestId"]] = m["params"].get("blockedReason")
            # The viewer is running once it reads the recording from the data server.
            return any(urlsplit(u).port == grpc and "ReadMessages" in u for u in requests.values())

        until(read_log, 120, "the web viewer reading its data")
        read_log()
        left = {u: blocked.get(i) for i, u in requests.items()
                if urlsplit(u).scheme not in LOCAL_SCHEMES and urlsplit(u).hostname != "127.0.0.1"}
        assert all(reason == "csp" for reason in left.values()), f"requests that left 127.0.0.1: {left}"
        print(f"{len(requests)} requests; to other hosts, each blocked before it was sent: {sorted(left)}")
    finally:
        if driver is not None:
            driver.quit()
        proc.terminate()
        proc.wait(timeout=20)
