"""Headless Chromium for the browser test and the figure script: Debian's ``chromium``
driven by selenium through Debian's ``chromedriver`` (matched versions, no download)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

CHROME_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
)


def browser_paths() -> tuple[str | None, str | None]:
    """Chromium's and chromedriver's paths (None where missing)."""
    return shutil.which("chromium") or shutil.which("chromium-browser"), shutil.which("chromedriver")


def open_browser(profile: Path, size: tuple[int, int] = (1280, 900), extra: tuple[str, ...] = (), network_log: bool = False):
    """A headless Chromium with a new empty profile in ``profile`` (the machine's network
    is closed, so nothing may phone home); ``network_log``: keep the DevTools performance
    log (``driver.get_log("performance")``: every request the page makes)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = browser_paths()
    if chromium is None or driver is None:
        raise FileNotFoundError(f"chromium {chromium!r}, chromedriver {driver!r}: apt-get install -y chromium chromium-driver")
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROME_FLAGS + (f"--window-size={size[0]},{size[1]}", f"--user-data-dir={profile}") + extra:
        options.add_argument(flag)
    if network_log:
        options.set_capability("goog:loggingPrefs", {"performance": "ALL"})
    return webdriver.Chrome(options=options, service=Service(executable_path=driver))


def wait_for(driver, script: str, timeout_s: float, what: str):
    """Run ``script`` in the page until it returns something true; its value."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
