"""Bring-up: one valve channel at a time, driven only while the operator holds its key.

:class:`JogProgram` stands in for the walking controller in ``fourphase io``: every channel
is in its safe mode, except the one the operator jogs.  A terminal sends no key-release
events, only the key's auto-repeat, so *holding* is a dead-man's handle: each jog request
keeps the channel driven until ``hold_ms`` of device time after it (``first_hold_ms``
after the first one, longer than the terminal's repeat delay); when the repeats stop — the
key was released, the terminal lost, the console gone — the channel returns to its safe
mode within that time.  A request for another channel or mode ends the current jog first:
never two channels at once.  Device time going back (the device rebooted) ends the jog.

Sans-I/O and deterministic: requests take effect at the next sample, and time is the
samples' device time (``t_us``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from firmware_proto.messages import N_VALVES, State, Valve, ValveMode
from gateway.exceptions import ControllerError
from gateway.robot import RobotDescription

__all__ = ["Jog", "JogProgram", "JogResult"]


@dataclass(frozen=True, slots=True)
class Jog:
    """The jog in force: ``channel`` driven ``mode`` at ``duty`` until device time ``until_us``."""

    channel: int
    mode: ValveMode
    duty: int
    until_us: int


@dataclass(frozen=True, slots=True)
class JogResult:
    command: tuple[Valve, ...]
    observation: None = None


class JogProgram:
    """Every channel safe but the one held; see the module docstring.

    Parameters
    ----------
    robot
        For the channel names and the pot calibrations shown in the status.
    safe_modes
        The device's safe mode per channel (the CONFIG's ``safe_modes``; default LOCK).
    """

    def __init__(self, robot: RobotDescription | None = None, *,
                 safe_modes: tuple[ValveMode, ...] | None = None, hold_ms: int = 150,
                 first_hold_ms: int = 650, max_duty: int = 100) -> None:
        if not 0 < hold_ms <= first_hold_ms <= 2000:
            raise ControllerError("need 0 < hold_ms <= first_hold_ms <= 2000")
        self.robot = robot
        modes = safe_modes or (ValveMode.LOCK,) * N_VALVES
        self.safe = tuple(Valve(m, 0 if m == ValveMode.LOCK else 100) for m in modes)
        self.hold_us = hold_ms * 1000
        self.first_hold_us = first_hold_ms * 1000
        self.max_duty = max_duty
        self.active: Jog | None = None
        self._request: tuple[int, ValveMode, int] | None = None
        self._release = False
        self._t_us = 0
        self.jogs = 0  #: jogs started
        self._channels = self.channels()

    # ------------------------------------------------------------------ the operator
    def jog(self, channel: int, mode: str, duty: int) -> None:
        """The operator holds the key for ``channel`` (``EXTEND``/``CONTRACT``, ``duty`` %)."""
        if not 0 <= channel < N_VALVES:
            raise ControllerError(f"jog: channel {channel} outside 0..{N_VALVES - 1}")
        try:
            m = ValveMode[mode]
        except KeyError:
            raise ControllerError(f"jog: mode {mode!r} is not EXTEND or CONTRACT") from None
        if m == ValveMode.LOCK:
            raise ControllerError("jog: LOCK is what releasing the key does")
        self._request = (channel, m, max(0, min(int(duty), self.max_duty)))

    def release(self) -> None:
        """The key was released (when the terminal can tell): back to safe at once."""
        self._request = None
        self._release = True

    # ------------------------------------------------------------------ the step
    def step(self, state: State) -> JogResult:
        t = state.t_us
        went_back = t < self._t_us  # the device restarted (a reboot): its clock did too
        self._t_us = t
        req, self._request = self._request, None
        if self._release or went_back:
            self._release = False
            self.active = None  # a jog's end is in the old clock's time: it ends here
        if req is not None:
            ch, mode, duty = req
            a = self.active
            if a is not None and (a.channel, a.mode, a.duty) == (ch, mode, duty):
                self.active = Jog(ch, mode, duty, max(a.until_us, t + self.hold_us))
            else:
                self.active = Jog(ch, mode, duty, t + self.first_hold_us)
                self.jogs += 1
        if self.active is not None and t >= self.active.until_us:
            self.active = None  # the key is no longer held: the channel is safe again
        if self.active is None:
            return JogResult(self.safe)
        cmd = list(self.safe)
        cmd[self.active.channel] = Valve(self.active.mode, self.active.duty)
        return JogResult(tuple(cmd))

    # ------------------------------------------------------------------ the console
    def channel_names(self) -> list[str]:
        return [c["name"] for c in self.channels()]

    def channels(self) -> list[dict[str, Any]]:
        """Per valve channel: the cylinder it drives, the A/D channel of that cylinder's pot,
        and the pot's calibration ``[raw_min, raw_max]`` in the robot file (None without one)."""
        out: list[dict[str, Any]] = [{"name": f"valve {k}", "adc": k, "cal": None}
                                     for k in range(N_VALVES)]
        if self.robot is not None:
            for leg in self.robot.legs:
                for cyl_name, cyl in zip(("alpha", "beta", "gamma", "delta"), leg.cylinders,
                                         strict=True):
                    out[cyl.valve] = {"name": f"{leg.name} {cyl_name}", "adc": cyl.adc,
                                      "cal": [cyl.raw_min, cyl.raw_max]}
        return out

    def status(self) -> dict[str, Any]:
        a = self.active
        return {"program": "io",
                "jog": None if a is None else {"channel": a.channel, "mode": a.mode.name,
                                               "duty": a.duty,
                                               "left_ms": max(0, (a.until_us - self._t_us)
                                                              // 1000)},
                "names": self.channel_names(), "channels": self._channels}
