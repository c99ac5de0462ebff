"""Settings files: a session's learner and guidance settings as TOML, both ways.

The form is the header's: a ``[learner]`` and a ``[guidance]`` table whose keys are the
fields of ``learner.settings.LearnerSettings`` and ``GuidanceSettings`` (``lfdlog info
FILE --settings`` prints a session's, so they can be re-used as they are). A key left out
keeps the learner's default, or, where a command starts from a recorded session
(``rescore``), the session's. Every refusal is an ``InvalidInputError`` sentence that
names the file and the key.
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from learner.settings import GuidanceSettings, LearnerSettings, SettingsError

from .errors import InvalidInputError

MAX_SETTINGS_BYTES = 64 * 1024  # a full settings file is under 1 KiB
TABLES: dict[str, type[BaseModel]] = {"learner": LearnerSettings, "guidance": GuidanceSettings}


def read_settings_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """The ``[learner]`` and ``[guidance]`` tables of a settings file (each may be absent:
    then empty), their keys checked against the settings' fields (values are checked when
    the settings are built, ``settings_with``)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise InvalidInputError(f"--settings {path}: cannot be read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        what = "a folder" if stat.S_ISDIR(st.st_mode) else "a named pipe" if stat.S_ISFIFO(st.st_mode) else "not a regular file"
        raise InvalidInputError(f"--settings {path} is {what}: give a TOML file of [learner] and [guidance] settings")
    if st.st_size > MAX_SETTINGS_BYTES:
        raise InvalidInputError(f"--settings {path} has {st.st_size} bytes: a settings file is at most {MAX_SETTINGS_BYTES} bytes")
    # Opened without blocking and checked again: the path may have changed since the stat.
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            raise InvalidInputError(f"--settings {path} is not a regular file")
        data = fh.read(MAX_SETTINGS_BYTES + 1)
    if len(data) > MAX_SETTINGS_BYTES:
        raise InvalidInputError(f"--settings {path} is over {MAX_SETTINGS_BYTES} bytes")
    try:
        tables = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise InvalidInputError(f"--settings {path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"--settings {path}: not valid TOML: {exc}") from None
    out: dict[str, dict[str, Any]] = {}
    for name, value in tables.items():
        if name not in TABLES:
            raise InvalidInputError(f"--settings {path}: unknown table or key {name!r}: a settings file holds [learner] and [guidance]")
        if not isinstance(value, dict):
            raise InvalidInputError(f"--settings {path}: {name!r} must be a table ([{name}]), got {type(value).__name__}")
        fields = TABLES[name].model_fields
        for key in value:
            if key not in fields:
                raise InvalidInputError(f"--settings {path}: unknown key {key!r} in [{name}]: the keys are {', '.join(fields)}")
        out[name] = dict(value)
    return {name: out.get(name, {}) for name in TABLES}


def settings_with(base: BaseModel, *layers: dict[str, Any], where: str = "") -> Any:
    """``base`` with each layer's fields over it in turn (a file's table, then the
    command line's flags), checked; ``InvalidInputError`` naming the key (``where``:
    e.g. "--settings s.toml [learner]")."""
    data = base.model_dump()
    for layer in layers:
        data.update(layer)
    try:
        return type(base)(**data)
    except SettingsError as exc:
        raise InvalidInputError(f"{where}: {exc}" if where else str(exc)) from None


def settings_toml(learner: LearnerSettings, guidance: GuidanceSettings) -> str:
    """The settings as a settings file (what ``read_settings_file`` reads back)."""
    import tomli_w

    return tomli_w.dumps({"learner": learner.model_dump(mode="json"), "guidance": guidance.model_dump(mode="json")})
