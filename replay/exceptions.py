"""Errors of :mod:`replay`. Every one derives from :class:`ReplayError`."""

from __future__ import annotations


class ReplayError(Exception):
    """Root of every error raised by the replay package."""


class SessionFileError(ReplayError):
    """A session file cannot be read: missing, not MCAP, not a fourphase session."""


class SessionContentError(SessionFileError):
    """A message of a readable session cannot be used (bad JSON, a missing field).

    ``topic`` and ``index`` name the message; ``usable`` says how many messages of that
    topic before it were usable.
    """

    def __init__(self, text: str, topic: str = "", index: int = -1, usable: int = 0) -> None:
        super().__init__(text)
        self.topic = topic
        self.index = index
        self.usable = usable


class ReplayMismatchError(ReplayError):
    """A re-run did not reproduce the recorded commands bit for bit."""


class VersionMismatchError(ReplayError):
    """The session was recorded by another code version or robot description (``--strict``)."""


class TraceError(ReplayError):
    """A trace (a session's recorded inputs) cannot be built or written."""


class CheckError(ReplayError):
    """``fourphase check`` cannot run (no session, a bad option, an unknown property)."""


class ExperimentError(ReplayError):
    """An experiment cannot run as asked: a bad option, an unwritable output folder, an
    unreachable Dask scheduler, a run that failed in a worker."""
