"""Errors of :mod:`hil`. Every one derives from :class:`HilError`."""

from __future__ import annotations


class HilError(Exception):
    """Root of every error raised by the hardware-in-the-loop package."""


class HilUrlError(HilError, ValueError):
    """A ``hilsim://`` URL that cannot be understood."""


class TerrainSpecError(HilError, ValueError):
    """A terrain specification (``flat``, ``slope:DEG``, ``obstacles:MM`` ...) that is not valid."""


class ModelError(HilError, ValueError):
    """The kinematic robot model was given input it cannot use (a bad drive, time going back)."""


class ClosedLoopError(HilError, RuntimeError):
    """The in-process closed loop cannot run (a bad option, a controller that misbehaves)."""


class SimavrError(HilError, RuntimeError):
    """The simavr board harness cannot be built, started or talked to."""


class AnalysisError(HilError, ValueError):
    """Behaviour codes or a series that cannot be analysed (wrong shape, too short, constant)."""
