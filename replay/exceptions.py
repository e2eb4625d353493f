"""Errors of :mod:`replay`. Every one derives from :class:`ReplayError`."""

from __future__ import annotations


class ReplayError(Exception):
    """Root of every error raised by the replay package."""


class SessionFileError(ReplayError):
    """A session file cannot be read: missing, not MCAP, not a fourphase session."""


class ReplayMismatchError(ReplayError):
    """A re-run did not reproduce the recorded commands bit for bit."""


class ExperimentError(ReplayError):
    """An experiment cannot run as asked: a bad option, an unwritable output folder, an
    unreachable Dask scheduler, a run that failed in a worker."""
