"""``fourphase ports``: where the robot could be — serial ports, CAN interfaces, and a PING.

    fourphase ports                      # serial ports (the robot's board marked), CAN interfaces
    fourphase ports --probe              # ... and which of them answer as a fourphase device
    fourphase ports --probe /dev/pts/7 socket://host:port can://udp_multicast/239.74.163.2

Serial ports come from pyserial's ``list_ports``; a USB port whose VID:PID is an Arduino Mega
2560's (genuine or a common clone, :data:`gateway.cli_run.ROBOT_USB_IDS`) is marked as the
likely robot, which ``fourphase run --port auto`` would pick.  A pty (the virtual device,
the firmware in simavr) is never listed: name it.  CAN interfaces are what python-can's
``detect_available_configs`` finds within ``--can-wait`` seconds, printed as the
``can://`` URL that ``fourphase run --port`` takes.

``--probe`` opens each listed port (or, if ports are named, only those) exclusively, as
the gateway does, and sends PING, which a device answers in every state, even without a
session (spec.md 4): it takes nothing from the device, arms nothing and moves nothing.
A port that another program holds (a running gateway) is reported as in use and left
alone.  Opening a real Arduino's port resets the board (DTR), so a probe waits up to
``--timeout`` for its boot (it boots SAFE), sending PING again every 0.25 s until one is
answered.  Probing writes these small frames (21 bytes each; 8 to a port that never answers
within 2 s) to each port: leave out ``--probe`` where that would confuse another device.

Exit code 0, or 2 for a bad option or a port named on the command line that does not exist.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from firmware_proto import Frame
from firmware_proto.messages import Ping, Pong
from gateway.cli_run import ROBOT_USB_IDS
from gateway.exceptions import LinkBusyError, LinkError
from gateway.link import SerialLink

#: python-can interfaces not worth listing: in-process only, or serial ports shown above
_SKIP_CAN = {"virtual", "serial", "slcan", "robotell", "seeedstudio"}
#: socketcand finds servers on the network by their beacons, sent every 3 s: it needs 3.1 s
_SOCKETCAND_S = 3.2


@dataclass(frozen=True)
class PortInfo:
    """One serial port as ``list_ports`` describes it."""

    device: str
    description: str = ""
    vid: int | None = None
    pid: int | None = None
    serial_number: str | None = None

    @property
    def usb(self) -> bool:
        return self.vid is not None

    @property
    def robot(self) -> bool:
        """Its USB id is an Arduino Mega 2560's: likely the robot's board."""
        return self.vid is not None and (self.vid, self.pid) in ROBOT_USB_IDS

    def line(self) -> str:
        parts = [self.device]
        if self.description and self.description != "n/a":
            parts.append(self.description)
        if self.usb:
            parts.append(f"USB {self.vid:04x}:{self.pid or 0:04x}"
                         + (f" serial {self.serial_number}" if self.serial_number else ""))
        text = "  ".join(parts)
        return text + ("   <- Arduino Mega 2560: likely the robot" if self.robot else "")


@dataclass(frozen=True)
class ProbeResult:
    url: str
    status: str  #: "device", "silent", "busy", "error"
    text: str
    rtt_us: int | None = None


def serial_ports() -> list[PortInfo]:
    """The serial ports pyserial's ``list_ports`` sees, robot boards first."""
    from serial.tools import list_ports

    found = [PortInfo(str(p.device), str(p.description or ""), p.vid, p.pid,
                      p.serial_number) for p in list_ports.comports()]
    return sorted(found, key=lambda p: (not p.robot, not p.usb, p.device))


def serial_report(ports: list[PortInfo]) -> list[str]:
    """The lines that say which serial ports there are (pure: for any list of ports)."""
    if not ports:
        return ["serial ports: no serial ports found (is the robot's USB cable plugged in? "
                "A pty of the virtual device or of simavr is never listed: name it, "
                "e.g. fourphase ports --probe /dev/pts/N)"]
    lines = ["serial ports:"]
    usb = [p for p in ports if p.usb]
    if not usb:
        lines.append("  no USB serial ports found (the robot's Arduino Mega 2560 is a USB "
                     "device: is it plugged in?)")
    lines += [f"  {p.line()}" for p in usb]
    other = [p for p in ports if not p.usb]
    if other:
        lines.append("  not USB (built-in UARTs; the robot's board is not one of them):")
        lines += [f"    {p.line()}" for p in other]
    return lines


def can_interfaces(wait_s: float) -> tuple[list[dict[str, Any]], list[str]]:
    """python-can's detected configurations within ``wait_s`` seconds, and the interfaces
    that had not answered by then (each is searched in its own thread)."""
    try:
        import can
        from can.interfaces import VALID_INTERFACES
    except ImportError:
        return [], ["python-can is not installed"]
    skip = _SKIP_CAN | ({"socketcand"} if wait_s < _SOCKETCAND_S else set())
    names = sorted(set(VALID_INTERFACES) - skip)
    results: dict[str, list[dict[str, Any]]] = {}
    lock = threading.Lock()
    can_logger = logging.getLogger("can")
    level = can_logger.level
    can_logger.setLevel(logging.CRITICAL)  # missing vendor drivers are not news here

    def detect(name: str) -> None:
        try:
            found = [dict(c) for c in can.detect_available_configs(interfaces=[name])]
        except Exception:  # a vendor backend that fails to load: nothing found there
            found = []
        with lock:
            results[name] = found

    threads = [threading.Thread(target=detect, args=(n,), daemon=True) for n in names]
    for t in threads:
        t.start()
    deadline = time.monotonic() + wait_s
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()))
    can_logger.setLevel(level)
    with lock:
        configs = [c for n in names for c in results.get(n, [])]
        pending = [n for n in names if n not in results]
    if "socketcand" in VALID_INTERFACES and "socketcand" not in names:
        pending.append("socketcand (servers on the network: it listens 3.1 s for their "
                       "beacons)")
    return configs, pending


def can_url(config: dict[str, Any]) -> str:
    return f"can://{config['interface']}/{config['channel']}?node=1"


def can_report(configs: list[dict[str, Any]], pending: list[str], wait_s: float) -> list[str]:
    lines = ["CAN interfaces (python-can):"]
    if not configs:
        lines.append("  none found")
    for c in configs:
        note = ""
        if c["interface"] == "udp_multicast":
            note = "   (a software bus between processes over UDP multicast, not a robot)"
        lines.append(f"  {can_url(c)}{note}")
    if pending:
        lines.append(f"  not searched within {wait_s:g} s: {', '.join(pending)}"
                     f" (--can-wait {max(4.0, 2 * wait_s):g} to wait longer)")
    return lines


def probe(url: str, timeout: float, baudrate: int = 1_000_000) -> ProbeResult:
    """Open ``url`` exclusively, PING it until a PONG or ``timeout``; never takes a port
    another program holds."""
    try:
        link = SerialLink.open(url, baudrate=baudrate, timeout=0.05)
    except LinkBusyError:
        return ProbeResult(url, "busy", "in use by another program (a running fourphase "
                           "gateway?): not probed, left alone")
    except LinkError as exc:
        return ProbeResult(url, "error", str(exc))
    received = 0
    try:
        link.rx_log = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            h0 = time.monotonic_ns() // 1000
            try:
                link.send(Ping(h0), session=0)
            except LinkError as exc:
                return ProbeResult(url, "error", f"cannot write: {exc}")

            def pong(f: Frame, h0: int = h0) -> bool:
                return isinstance(f.msg, Pong) and f.msg.host_t_us == h0

            try:
                frame, _ = link.wait_for(pong, min(0.25, max(0.0, deadline - time.monotonic())))
            except LinkError as exc:
                return ProbeResult(url, "error", f"cannot read: {exc}")
            received = sum(len(c) for _, c in link.rx_log)
            if frame is not None:
                h1 = time.monotonic_ns() // 1000
                assert isinstance(frame.msg, Pong)
                rtt = (h1 - h0) - (frame.msg.device_tx_us - frame.msg.device_rx_us)
                return ProbeResult(url, "device", f"a fourphase device: answered PING, round "
                                   f"trip {rtt / 1000:.2f} ms", rtt)
    finally:
        link.close()
    heard = (f"{received} bytes came back, none a PONG: not a fourphase device, or not at "
             f"{baudrate} baud" if received else "nothing came back")
    return ProbeResult(url, "silent", f"no fourphase answer within {timeout:g} s ({heard})")


def _check_given(url: str) -> str | None:
    """Why a port named on the command line cannot be one (None if it may be)."""
    if "://" in url:
        return None  # a URL: opening it (with --probe) says more
    if not os.path.exists(url):
        return f"{url}: no such port (no such file)"
    return None


def register(sub: Any) -> None:
    p = sub.add_parser("ports", help="list serial ports and CAN interfaces; --probe PINGs them",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("urls", nargs="*", metavar="URL",
                   help="more ports to check (a pty, socket://, can://...): never listed by "
                        "list_ports")
    p.add_argument("--probe", action="store_true",
                   help="PING each listed port, or only the named ones if any are named "
                        "(answered in any state; takes nothing from a session; ports in use "
                        "are left alone)")
    p.add_argument("--timeout", type=float, default=2.0, metavar="SECONDS",
                   help="how long a probe waits for an answer (default 2: an Arduino reboots "
                        "when its port is opened)")
    p.add_argument("--can-wait", type=float, default=1.0, metavar="SECONDS",
                   help="how long to search for CAN interfaces (default 1)")
    p.add_argument("--no-can", action="store_true", help="do not search for CAN interfaces")
    p.add_argument("--baud", type=int, default=1_000_000)
    p.set_defaults(func=run_ports)


def run_ports(args: argparse.Namespace) -> int:
    for name, value in (("--timeout", args.timeout), ("--can-wait", args.can_wait)):
        if not (value == value and 0 < value <= 60):  # also refuses NaN
            print(f"fourphase ports: {name} must be within 0..60 s, got {value}",
                  file=sys.stderr)
            return 2
    bad = [why for why in (_check_given(u) for u in args.urls) if why is not None]
    ports = serial_ports()
    for line in serial_report(ports):
        print(line)
    given = [u for u in args.urls if _check_given(u) is None]
    if args.urls:
        print("named on the command line:")
        for url in given:
            print(f"  {url}")
        for why in bad:
            print(f"  {why}")
    if not args.no_can:
        configs, pending = can_interfaces(args.can_wait)
        for line in can_report(configs, pending, args.can_wait):
            print(line)
    if args.probe:
        # the ports named, if any (a test or a user who knows where to look), else every one
        candidates = _unique(given if args.urls else [p.device for p in ports])
        print("probe (PING; answered in any state, takes nothing from a session):")
        if not candidates:
            print("  nothing to probe")
        for result in _probe_all(candidates, args.timeout, args.baud):
            print(f"  {result.url}: {result.text}")
    sys.stdout.flush()
    for why in bad:
        print(f"fourphase ports: {why}", file=sys.stderr)
    return 2 if bad else 0


def _unique(items: Iterable[str]) -> list[str]:
    seen: dict[str, None] = {}
    for item in items:
        seen.setdefault(item, None)
    return list(seen)


def _probe_all(urls: list[str], timeout: float, baudrate: int) -> list[ProbeResult]:
    """Probe every port at once (each may wait for a board to boot), in the given order."""
    results: dict[str, ProbeResult] = {}

    def one(url: str) -> None:
        try:
            results[url] = probe(url, timeout, baudrate)
        except Exception as exc:  # report it with the port, never a traceback
            results[url] = ProbeResult(url, "error", f"{type(exc).__name__}: {exc}")

    threads = [threading.Thread(target=one, args=(u,), daemon=True) for u in urls]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout + 5.0)
    with contextlib.suppress(KeyError):
        return [results[u] for u in urls]
    return [results.get(u, ProbeResult(u, "error", "the probe did not finish")) for u in urls]
