"""Writing a command's output files: never over an existing file, never half-written.

``staged_new(path)`` gives a temporary path beside ``path``; when the block ends without
an error the file is linked into place (``os.link`` fails if ``path`` appeared
meanwhile: nothing is overwritten, even by a racing writer) and the temporary name is
removed; on an error, or a full disk, only the temporary file existed and it is removed.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import InvalidInputError


def refuse_existing(path: str | Path) -> Path:
    """``path`` as a Path; ``InvalidInputError`` if it exists."""
    target = Path(path)
    if target.exists() or target.is_symlink():
        raise InvalidInputError(f"{target} already exists: lfdlog never overwrites a file, choose a new name")
    return target


@contextmanager
def staged_new(path: str | Path) -> Iterator[Path]:
    """A temporary file beside ``path`` that becomes ``path`` when the block succeeds."""
    target = refuse_existing(path)
    tmp = target.with_name(f".{target.name}.partial-{os.getpid()}{target.suffix}")
    try:
        yield tmp
        try:
            os.link(tmp, target)
        except FileExistsError:
            raise InvalidInputError(f"{target} appeared while it was being written: left it alone") from None
    finally:
        tmp.unlink(missing_ok=True)


def write_new_text(path: str | Path, text: str) -> None:
    """Write ``text`` to the new file ``path`` (see ``staged_new``)."""
    with staged_new(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
