"""What the reader commands say about a file that is not intact: one warning on stderr.

``warn_unless_intact(path, command)`` runs the whole-session check
(``store.check_session``) and, for a cut-off or damaged file, prints what it is and how
far the command's output goes; the command then reads with ``SessionReader(...,
warn=False)`` so the warning is said once.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..store import DAMAGED, INTACT, Verdict, check_session


def warn_unless_intact(path: str | Path, command: str) -> Verdict:
    """The file's ``Verdict``, warned about on stderr unless it is intact."""
    v = check_session(path)
    if v.status == DAMAGED:
        print(f"lfdlog {command}: warning: {path} is {v.describe()}; what follows is read from a damaged file "
              f"(run 'lfdlog verify {path}')", file=sys.stderr)
    elif v.status != INTACT:
        print(f"lfdlog {command}: warning: {path} is {v.describe()}; what follows ends at seq {v.n - 1}", file=sys.stderr)
    return v
