"""``hilsim://NAME[?option=value...]``: a serial port whose far end is a virtual device.

- ``hilsim://NAME`` connects to the :class:`~hil.virtual_device.VirtualDevice` that
  :func:`register_device` registered under NAME in this process (tests register one with
  a plant they control).
- ``hilsim://stand?seed=N``: the robot lifted on a bench stand (:mod:`hil.stand`: free
  cylinders, for ``fourphase io`` and ``fourphase calibrate``).
- Otherwise a new virtual device is started with the kinematic robot model behind it,
  configured by the query: ``hilsim://robot?terrain=flat&seed=1`` (``terrain`` as for
  ``fourphase sim --terrain``; ``seed`` an integer >= 0).  ``hilsim://held`` puts a
  :class:`~hil.plant.HeldPlant` behind it instead.

The device runs in real time in a thread of this process; closing the port stops it
(unless it was registered, in which case its owner stops it).
"""

from __future__ import annotations

import threading
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from gateway.limits import seed_problem
from hil.exceptions import HilError, HilUrlError
from hil.plant import HeldPlant, Plant
from hil.virtual_device import PipeEnd, VirtualDevice

_registry: dict[str, VirtualDevice] = {}
_registry_lock = threading.Lock()


def register_device(name: str, device: VirtualDevice) -> str:
    """Make ``hilsim://NAME`` reach ``device``; returns the URL."""
    with _registry_lock:
        _registry[name] = device
    return f"hilsim://{name}"


def unregister_device(name: str) -> None:
    with _registry_lock:
        _registry.pop(name, None)


def _seed(query: dict[str, list[str]]) -> int:
    try:
        seed = int(query.get("seed", ["1"])[0])
    except ValueError:
        raise HilUrlError(f"hilsim: seed must be an integer, got {query['seed'][0]!r}") from None
    problem = seed_problem(seed)
    if problem is not None:
        raise HilUrlError(f"hilsim: seed={seed}: {problem}")
    return seed


def _robot_plant(query: dict[str, list[str]]) -> Plant:
    terrain = query.get("terrain", ["flat"])[0]
    seed = _seed(query)
    from hil.exceptions import HilError
    from hil.model.robot import RobotModel  # the kinematic stub

    try:
        return RobotModel(terrain=terrain, seed=seed)
    except (HilError, ValueError) as exc:
        raise HilUrlError(f"hilsim: {exc}") from exc


def device_for_url(url: str) -> tuple[VirtualDevice, bool]:
    """The device a ``hilsim://`` URL names, and whether the port owns it."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "hilsim":
        raise HilUrlError(f"not a hilsim:// URL: {url!r}")
    name = parts.netloc or parts.path.lstrip("/")
    query = urllib.parse.parse_qs(parts.query)
    known = {"terrain", "seed"}
    unknown = set(query) - known
    if unknown:
        raise HilUrlError(f"hilsim: unknown option(s) {sorted(unknown)}; known: {sorted(known)}")
    twice = sorted(k for k, values in query.items() if len(values) > 1)
    if twice:
        raise HilUrlError(f"hilsim: {', '.join(twice)} given more than once; give each once")
    with _registry_lock:
        if name in _registry:
            return _registry[name], False
    if name == "held":
        return VirtualDevice(HeldPlant()), True
    if name == "stand":
        from hil.stand import StandPlant

        return VirtualDevice(StandPlant(seed=_seed(query))), True
    if name in ("", "robot"):
        return VirtualDevice(_robot_plant(query)), True
    raise HilUrlError(
        f"hilsim://{name}: no virtual device registered under that name "
        "(use hilsim://robot?terrain=flat&seed=1, hilsim://stand or hilsim://held)"
    )


class Serial(SerialBase):  # type: ignore[misc]
    """pyserial port class for ``hilsim://`` (found by ``serial.serial_for_url``)."""

    is_open: bool = False
    _end: PipeEnd | None = None
    _device: VirtualDevice | None = None
    _owned = False

    def open(self) -> None:
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        try:
            self._device, self._owned = device_for_url(self.portstr)
            self._end = self._device.open_pipe()
        except HilUrlError as exc:
            raise SerialException(str(exc)) from exc
        except HilError as exc:  # a registered device another port holds
            self._device = None
            raise SerialException(f"{self.portstr}: {exc}") from exc
        self.is_open = True

    def close(self) -> None:
        if self._end is not None:
            self._end.close()
        if self._device is not None:
            self._device.close()
        self._end = None
        self._device = None
        self.is_open = False

    def _reconfigure_port(self) -> None:
        """Baud rate and framing do not matter for an in-process pipe."""

    def from_url(self, url: str) -> str:
        return url

    @property
    def in_waiting(self) -> int:
        if self._end is None:
            raise PortNotOpenError()
        return self._end.in_waiting

    def read(self, size: int = 1) -> bytes:
        if self._end is None:
            raise PortNotOpenError()
        if size <= 0:
            return b""
        timeout = self._timeout
        if timeout == 0:
            data = self._end.read(min(size, self._end.in_waiting), 0)
        else:
            data = self._end.read(size, timeout)
        if not data and self._end.device_gone:
            raise SerialException(f"{self.portstr}: the virtual device went away")
        return data

    def write(self, data: bytes | bytearray | memoryview) -> int:
        if self._end is None:
            raise PortNotOpenError()
        try:
            return self._end.write(bytes(data))
        except HilError as exc:
            raise SerialException(str(exc)) from exc

    def flush(self) -> None:
        if self._end is None:
            raise PortNotOpenError()

    def reset_input_buffer(self) -> None:
        if self._end is None:
            raise PortNotOpenError()
        self._end.reset_input()

    def reset_output_buffer(self) -> None:
        if self._end is None:
            raise PortNotOpenError()

    @property
    def device(self) -> VirtualDevice:
        """The virtual device at the far end (for tests and the sim CLI)."""
        if self._device is None:
            raise PortNotOpenError()
        return self._device


