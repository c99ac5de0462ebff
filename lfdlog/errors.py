"""The root of lfdlog's errors. Each subclass also inherits the builtin that fits."""

from __future__ import annotations


class LfdlogError(Exception):
    """Root of every error lfdlog raises on purpose; the CLI catches it once, at the edge."""


class InvalidInputError(LfdlogError, ValueError):
    """Input that lfdlog refuses; the message says what was wrong."""
