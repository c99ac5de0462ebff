"""The root of lfdlog's errors. Each subclass also inherits the builtin that fits, and
its message says what was wrong and what to do."""

from __future__ import annotations


class LfdlogError(Exception):
    """Root of every error lfdlog raises on purpose; the CLI catches it once, at the edge."""


class InvalidInputError(LfdlogError, ValueError):
    """Input that lfdlog refuses (nothing was recorded for it)."""


class CorruptEventError(LfdlogError, ValueError):
    """A stored event that cannot be decoded."""


class UnknownKindError(CorruptEventError):
    """An event kind this version does not know."""


class NewerVersionError(LfdlogError, ValueError):
    """A file or event written by a newer lfdlog."""


class NotASessionError(LfdlogError, ValueError):
    """A file that is not an lfdlog session."""


class WriterBusyError(LfdlogError, RuntimeError):
    """A second writer for a session file."""


class OutputError(LfdlogError, OSError):
    """An output file that could not be written (a full disk, a failing library writer);
    nothing of it was left behind."""
