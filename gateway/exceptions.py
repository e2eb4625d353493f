"""Errors of :mod:`gateway`. Every one derives from :class:`GatewayError`."""

from __future__ import annotations


class GatewayError(Exception):
    """Root of every error raised by the gateway package."""


class RobotDescriptionError(GatewayError, ValueError):
    """The robot description (TOML) is malformed: unknown, missing, mistyped or clashing keys.

    ``key`` is the dotted name of the offending key (``"legs.LF.alpha.valve"``), or ``""``
    when the whole file is at fault (unreadable, not TOML).
    """

    def __init__(self, message: str, key: str = "") -> None:
        super().__init__(message)
        self.key = key


class ControllerError(GatewayError, ValueError):
    """The controller was given input it cannot interpret (a malformed state, a bad option)."""


class LinkError(GatewayError):
    """A device link could not be opened or used (bad port, bad URL, I/O error)."""


class LinkClosedError(LinkError):
    """The link went away under us (cable pulled, USB re-enumerated, device closed)."""


class HandshakeError(GatewayError):
    """HELLO was not answered by a usable CAPS (timeout, refusal)."""


class VersionMismatchError(HandshakeError):
    """Host and device speak different protocol majors or schemas."""


class DeviceRefusedError(GatewayError):
    """The device answered a request with ERROR or a refusing ACK."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code


class DeviceResetError(GatewayError):
    """The device rebooted during a session (its boot count or session changed)."""


class RecorderError(GatewayError):
    """A session log cannot be written (exists already, unwritable, closed)."""


class RecorderWriteError(RecorderError):
    """Writing the session log failed mid-session (a full disk, an I/O error).

    ``recorded`` says, in words, how much of the session is safely in the file.
    """

    def __init__(self, message: str, recorded: str = "") -> None:
        super().__init__(message)
        self.recorded = recorded


class LinkLostError(LinkClosedError):
    """No STATE arrived for longer than the link-loss timeout: the loop stopped."""


class LinkBusyError(LinkError):
    """The port is held by another program (another gateway): one writer per robot."""


class ReconnectGaveUpError(LinkError):
    """The link was lost and did not come back within the reconnect time."""


class DeviceTakenError(GatewayError):
    """Another host opened a new session on the device while this one was running."""


class SessionStopped(GatewayError):
    """The session was asked to stop (a signal, the operator) before it could start."""
