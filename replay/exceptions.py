"""Errors of :mod:`replay`. Every one derives from :class:`ReplayError`."""

from __future__ import annotations


class ReplayError(Exception):
    """Root of every error raised by the replay package."""


class SessionFileError(ReplayError):
    """A session file cannot be read: missing, not MCAP, not a fourphase session."""


class ReplayMismatchError(ReplayError):
    """A re-run did not reproduce the recorded commands bit for bit."""
