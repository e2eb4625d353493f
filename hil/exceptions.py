"""Errors of :mod:`hil`. Every one derives from :class:`HilError`."""

from __future__ import annotations


class HilError(Exception):
    """Root of every error raised by the hardware-in-the-loop package."""


class HilUrlError(HilError, ValueError):
    """A ``hilsim://`` URL that cannot be understood."""
