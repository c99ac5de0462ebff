"""Checks of a host's options made before any host process starts (``lfdlog live``, a
study run live) and again by the host itself: a bad value is one sentence, not a host
that fails midway."""

from __future__ import annotations

import json
import math
from pathlib import Path

from lfdlog.errors import InvalidInputError


def check_script(path: str) -> int:
    """A joystick script's sample count, or ``InvalidInputError`` naming the first bad
    line: JSON lines ``{"axes": [x, y], "buttons": [0/1, ...]}`` (axes finite in [-1, 1],
    at most 8 buttons)."""
    import math

    from lfdlog.errors import InvalidInputError

    from lfdlog.inputs import MAX_SCRIPT_BYTES, read_text_bounded

    lines = read_text_bounded(path, MAX_SCRIPT_BYTES, "joystick script").splitlines()  # /dev/zero, a FIFO: a sentence
    n = 0
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError as exc:
            raise InvalidInputError(f"joystick script {path}, line {i}: not JSON ({exc})") from None
        axes, buttons = (row.get("axes"), row.get("buttons", [0, 0, 0])) if isinstance(row, dict) else (None, None)
        if not (isinstance(axes, list) and len(axes) == 2 and all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                                                   and math.isfinite(a) and -1 <= a <= 1 for a in axes)):
            raise InvalidInputError(f"joystick script {path}, line {i}: axes must be two numbers in [-1, 1], got {str(row)[:80]}")
        if not (isinstance(buttons, list) and len(buttons) <= 8 and all(b in (0, 1) for b in buttons)):
            raise InvalidInputError(f"joystick script {path}, line {i}: buttons must be up to 8 of 0/1, got {str(buttons)[:80]}")
        n += 1
    if n == 0:
        raise InvalidInputError(f"joystick script {path}: holds no samples")
    return n


def check_port(value: object, option: str) -> int:
    """A TCP port (0: any free one), else a sentence naming ``option``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65535:
        raise InvalidInputError(f"{option}: a port is a whole number from 0 to 65535 (0: any free one), got {value}")
    return value


def check_time_scale(value: object, option: str = "--time-scale") -> float:
    """A finite time scale > 0 (< 1 runs the joystick faster than real time)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise InvalidInputError(f"{option}: the time scale must be a finite number > 0 (< 1 runs faster than real time), got {value}")
    return float(value)


def check_seconds(value: object, option: str) -> float:
    """A finite number of seconds >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
        raise InvalidInputError(f"{option}: seconds must be a finite number >= 0, got {value}")
    return float(value)


def check_joystick_script(path: str, option: str = "--script") -> int:
    """``check_script`` with the option named (every line read, bounded, before any host starts)."""
    try:
        return check_script(path)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{option}: {exc}") from None


def plain_page_problem(host: str) -> str:
    """Why a signed headset page may not be served on ``host`` over plain http."""
    return (f"the headset page on {host} over plain http: its report token (the link that lets a page report in the "
            "headset's name) would cross the network in clear, and a headset's browser offers WebXR only over https "
            "beyond localhost; give --tls DIR (lfdlog tls init DIR), or bind 127.0.0.1")


def check_page_bind(host: str, tls: bool, option: str = "--headset-host") -> None:
    """A headset page beyond this machine needs TLS (``lfdlog live`` always signs its reports)."""
    from .endpoints import is_loopback

    if not tls and not is_loopback(host):
        raise InvalidInputError(f"{option} {host}: {plain_page_problem(host)}")


def check_endpoint(endpoint: str, option: str = "--connect") -> None:
    """A Zenoh endpoint ``proto/host:port``."""
    from .endpoints import endpoint_host

    try:
        endpoint_host(endpoint)
    except ValueError as exc:
        raise InvalidInputError(f"{option}: {exc}") from None


def check_new_file(path: str, option: str) -> None:
    """A file a host will create: new, in a folder that exists (nothing is overwritten)."""
    from lfdlog.output import refuse_existing

    try:
        refuse_existing(Path(path))
    except InvalidInputError as exc:
        raise InvalidInputError(f"{option}: {exc}") from None
