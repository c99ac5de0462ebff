"""What the study's derived outputs (report, catalogue) stand on: the audit first.

``audit_for(study, what, include_damaged)`` runs ``verify_study`` and refuses
(``InvalidInputError``) a study with problems, unless ``include_damaged``: then the
output is made and marks what the audit named. ``StudyAudit.by_file`` holds each
file's problems (the audit's lines that start with the file's name), ``general`` the
rest (missing files, an edited plan, the manifest).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InvalidInputError
from .plan import SESSIONS_DIR
from .verify import verify_study


@dataclass
class StudyAudit:
    problems: list[str]
    notes: list[str]
    by_file: dict[str, list[str]] = field(default_factory=dict)
    general: list[str] = field(default_factory=list)

    def of(self, name: str) -> str:
        """One file's verdict as text: ``ok``, or its problems."""
        return "; ".join(self.by_file.get(name, [])) or "ok"

    def as_dict(self) -> dict[str, Any]:
        return {"problems": self.problems, "files": self.by_file, "general": self.general}


def audit_for(study: str | Path, what: str, include_damaged: bool = False) -> StudyAudit:
    """The study's audit; refused with a sentence when it has problems, unless ``include_damaged``."""
    folder = Path(study)
    problems, notes = verify_study(folder)
    names = {p.name for p in (folder / SESSIONS_DIR).iterdir()} if (folder / SESSIONS_DIR).is_dir() else set()
    a = StudyAudit(problems, notes)
    for p in problems:
        name = p.split(": ", 1)[0]
        if name in names:
            a.by_file.setdefault(name, []).append(p.split(": ", 1)[1])
        else:
            a.general.append(p)
    if problems and not include_damaged:
        raise InvalidInputError(f"{folder} fails its audit ({len(problems)} problem(s); the first: {problems[0]}): {what} is not made "
                                f"from it. Run 'lfdlog study verify {folder}' to see them all; --include-damaged makes {what} anyway, "
                                "with the damaged inputs marked")
    return a
