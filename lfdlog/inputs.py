"""Reading a file someone named: what it is and how big, checked before it is read.

Every file lfdlog reads because a user or a plan named it (keys, plans, sweep specs,
task files, settings, joystick scripts, session files) goes through here first, so a
FIFO never hangs a command, a device (``/dev/zero``) never fills the memory and a
directory never ends in a bare ``[Errno 21]``: each gets a sentence naming what it is.

``read_bounded`` opens without blocking (a FIFO swapped in after the check does not
hang the open), checks the open file (``fstat``: what was checked is what is read)
and reads at most ``limit + 1`` bytes, so a file that grows, or a ``/proc`` file that
says it is empty, is still bounded.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import InvalidInputError

KIB, MIB, GIB = 1 << 10, 1 << 20, 1 << 30
# Limits per kind of file (bytes): generous for what each legitimately holds.
MAX_KEY_BYTES = 64 * KIB  # a PEM ed25519 key is ~120 bytes, a public key file 65
MAX_PLAN_BYTES = 4 * MIB  # a study plan (TOML): thousands of participants fit
MAX_SPEC_BYTES = 4 * MIB  # a sweep spec
MAX_TASK_BYTES = 4 * MIB  # a task file
MAX_SETTINGS_BYTES = 4 * MIB  # answer files and other settings files
MAX_SCRIPT_BYTES = 256 * MIB  # a joystick script: JSON lines, ~60 bytes a sample (hours at 100 Hz)
MAX_SESSION_BYTES = 16 * GIB  # a session file (MCAP), read in blocks


def kind_of(mode: int) -> str | None:
    """What a non-regular file is, in words (None: a regular file)."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _size_words(n: int) -> str:
    for unit, size in (("GiB", GIB), ("MiB", MIB), ("KiB", KIB)):
        if n >= size:
            return f"{n / size:.4g} {unit}"
    return f"{n} bytes"


def _refuse(path: Path, what: str, mode: int, size: int, limit: int) -> None:
    kind = kind_of(mode)
    if kind is not None:
        raise InvalidInputError(f"{what} {path} is {kind}, not a regular file: give the file itself")
    if size > limit:
        raise InvalidInputError(f"{what} {path} is {_size_words(size)}, more than the {_size_words(limit)} a {what} may have")


def check_regular(path: str | Path, limit: int, what: str, refuse_pseudo: bool = False) -> int:
    """The size of ``path`` if it is a regular file of at most ``limit`` bytes, else
    ``InvalidInputError`` with a sentence (missing, unreadable, special, too big). For
    files read later by a library (MCAP sessions), without opening them; with
    ``refuse_pseudo`` a file that says 0 bytes is opened and probed (a /proc file is refused:
    the library would read it as an empty file, where ``read_bounded`` bounds what it reads)."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InvalidInputError(f"{what} {p}: no such file") from None
    except OSError as exc:
        raise InvalidInputError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    _refuse(p, what, st.st_mode, st.st_size, limit)
    if refuse_pseudo and st.st_size == 0:
        _refuse_pseudo(p, what)
    return st.st_size


def _refuse_pseudo(p: Path, what: str) -> None:
    """A regular file that says it is empty but is not (``/proc/self/mem``, ``/sys``
    files: their size is 0 whatever they hold) is refused; a truly empty file passes."""
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InvalidInputError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    try:
        data = os.read(fd, 1)
    except OSError as exc:  # /proc/self/mem at offset 0: EIO
        raise InvalidInputError(f"{what} {p} is no ordinary file (reading it fails: {exc.strerror or exc}): give the file itself") from None
    finally:
        os.close(fd)
    if data:
        raise InvalidInputError(f"{what} {p} says it is empty but holds data (a /proc or /sys file?), not a regular file: give the file itself")


def read_bounded(path: str | Path, limit: int, what: str) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them; anything else
    (missing, unreadable, a directory, FIFO, device or socket, a larger file) is an
    ``InvalidInputError`` saying which, before more than ``limit + 1`` bytes are read."""
    p = Path(path)
    if str(path) == "":
        raise InvalidInputError(f"{what}: an empty name (an unset variable?): give a file")
    check_regular(p, limit, what)  # before opening: opening a FIFO for reading blocks
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InvalidInputError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        _refuse(p, what, st.st_mode, st.st_size, limit)  # the file opened, not the one checked
        chunks, got = [], 0
        while got <= limit:
            block = os.read(fd, min(1 * MIB, limit + 1 - got))
            if not block:
                break
            chunks.append(block)
            got += len(block)
    except OSError as exc:
        raise InvalidInputError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if got > limit:
        raise InvalidInputError(f"{what} {p} holds more than the {_size_words(limit)} a {what} may have")
    return b"".join(chunks)


def read_text_bounded(path: str | Path, limit: int, what: str) -> str:
    """``read_bounded`` as UTF-8 text (a sentence if it is not)."""
    data = read_bounded(path, limit, what)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInputError(f"{what} {path} is not UTF-8 text (byte {exc.start})") from None


__all__ = [
    "MAX_KEY_BYTES",
    "MAX_PLAN_BYTES",
    "MAX_SCRIPT_BYTES",
    "MAX_SESSION_BYTES",
    "MAX_SETTINGS_BYTES",
    "MAX_SPEC_BYTES",
    "MAX_TASK_BYTES",
    "check_regular",
    "kind_of",
    "read_bounded",
    "read_text_bounded",
]
