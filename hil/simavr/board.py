"""The real firmware in simavr, as a board: a serial URL, a plant behind it, a reset line.

:class:`SimavrBoard` builds what is missing (``make``), starts the C harness
(``hil/simavr/build/fp_simavr``), reads the pty path from its first line of output, and
serves the plant socket from a thread: every millisecond of AVR time it turns the coil
on-times into a :class:`~hil.plant.Plant` drive, advances the plant and answers with its
A/D counts (as millivolts) and digital inputs.

    with SimavrBoard(plant=HeldPlant()) as board:
        port = serial.serial_for_url(board.url, baudrate=1_000_000, timeout=0.1)
"""

from __future__ import annotations

import contextlib
import os
import queue
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import firmware_proto
from hil.exceptions import SimavrError
from hil.plant import Plant
from hil.simavr.plant_wire import OUT_RECORD, DriveAverager, pack_in, unpack_out

FIRMWARE_DIR = Path(firmware_proto.__file__).resolve().parent / "firmware"
HARNESS_DIR = Path(__file__).resolve().parent
FIRMWARE_ELF = FIRMWARE_DIR / "build" / "firmware.elf"
HARNESS_BIN = HARNESS_DIR / "build" / "fp_simavr"


#: ``e_machine`` of an Atmel AVR ELF (the ELF specification's EM_AVR)
EM_AVR = 83


def elf_problem(path: Path) -> str | None:
    """What keeps ``path`` from being a firmware ELF simavr can run, or None.

    Checked before simavr starts (which otherwise fails on a directory or another file with
    a crash report): it must exist, be a regular file, readable, and carry a 32-bit
    little-endian ELF header for the AVR (``e_machine`` 83), as ``avr-gcc`` writes it.
    """
    if not path.exists():
        return f"firmware ELF {path} does not exist"
    if path.is_dir():
        return f"firmware ELF {path} is a directory, not an ELF file"
    if not path.is_file():
        return f"firmware ELF {path} is not a regular file"
    try:
        with path.open("rb") as f:
            head = f.read(20)
    except OSError as exc:
        return f"firmware ELF {path} cannot be read: {exc.strerror or exc}"
    if head[:4] != b"\x7fELF":
        return f"firmware ELF {path} is not an ELF file (no ELF header)"
    machine = int.from_bytes(head[18:20], "little" if head[5:6] == b"\x01" else "big")
    if head[4:5] != b"\x01" or head[5:6] != b"\x01" or machine != EM_AVR:
        return (f"firmware ELF {path} is an ELF file for another processor (e_machine "
                f"{machine}), not for the AVR (83)")
    return None


def tools_missing() -> list[str]:
    """The external tools the board needs that are not on PATH (empty if all are)."""
    return [t for t in ("make", "cc", "avr-gcc", "simavr") if shutil.which(t) is None]


def _make(directory: Path, *targets: str) -> None:
    proc = subprocess.run(
        ["make", "-s", "-C", str(directory), *targets],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise SimavrError(
            f"make {' '.join(targets) or 'all'} in {directory} failed:\n"
            f"{proc.stdout}{proc.stderr}"
        )


def ensure_built(elf: Path | None = None) -> tuple[Path, Path]:
    """Build the harness, and the firmware unless ``elf`` is given; returns both paths."""
    missing = tools_missing()
    if missing:
        raise SimavrError(
            f"the simavr board needs {', '.join(missing)} "
            "(apt-get install make gcc gcc-avr avr-libc simavr libsimavr-dev libelf-dev)"
        )
    _make(HARNESS_DIR)
    if elf is None:
        _make(FIRMWARE_DIR, "all")
        elf = FIRMWARE_ELF
    elif (problem := elf_problem(elf)) is not None:
        raise SimavrError(problem)
    return elf, HARNESS_BIN


@dataclass(frozen=True, slots=True)
class HarnessStats:
    """One ``stats`` line of the harness: the window since the previous one.

    ``load`` is the fraction of AVR cycles not spent sleeping; ``sections`` maps each
    firmware-marked section (``sample``, ``rxframe``, ``rxbyte``) to
    ``(count, min, mean, max)`` cycles.
    """

    values: dict[str, float]

    @property
    def load(self) -> float:
        return self.values["load"]

    @property
    def cycles(self) -> int:
        return int(self.values["cycles"])

    def section(self, name: str) -> tuple[int, int, float, int]:
        v = self.values
        return (int(v[f"{name}_n"]), int(v[f"{name}_cyc_min"]), v[f"{name}_cyc_mean"],
                int(v[f"{name}_cyc_max"]))

    @classmethod
    def parse(cls, line: str) -> HarnessStats:
        fields = line.split()
        if not fields or fields[0] != "stats":
            raise SimavrError(f"not a stats line: {line!r}")
        values: dict[str, float] = {}
        for item in fields[1:]:
            key, _, val = item.partition("=")
            values[key] = float(val)
        return cls(values)


class SimavrBoard:
    """The firmware ELF running in simavr, reachable at :attr:`url`.

    Parameters
    ----------
    elf
        Firmware to run; default: build and run ``firmware_proto/firmware``.
    lockstep
        Run as fast as possible, each millisecond waiting for the plant; default: real
        time (AVR time tracks the wall clock).
    plant
        What stands behind the A/D, digital inputs and coils; ``None``: the harness holds
        every A/D input at mid-scale (512 counts) and every switch open.
    drive_window_ms
        Average the coil drive over this many milliseconds before handing it to the plant
        (see :class:`~hil.simavr.plant_wire.DriveAverager`).
    extra_args
        More harness options (``--stats-ms N``, ``--stock-uart-pty``, ``--profile F``).
    """

    def __init__(
        self,
        elf: str | Path | None = None,
        lockstep: bool = False,
        plant: Plant | None = None,
        *,
        drive_window_ms: int = 1,
        extra_args: tuple[str, ...] = (),
        start_timeout: float = 30.0,
    ) -> None:
        self.elf = Path(elf) if elf is not None else None
        self.lockstep = lockstep
        self.plant = plant
        self.drive_window_ms = drive_window_ms
        self.extra_args = extra_args
        self.start_timeout = start_timeout
        self._proc: subprocess.Popen[str] | None = None
        self._tmp: str | None = None
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lines: queue.Queue[str] = queue.Queue()
        self._plant_error: BaseException | None = None
        self._url: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> SimavrBoard:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def url(self) -> str:
        """The pty path of UART0 (open it with ``serial.serial_for_url``)."""
        if self._url is None:
            raise SimavrError("the board is not started")
        return self._url

    def start(self) -> None:
        """Build what is missing and start the harness; returns once the pty exists."""
        if self._proc is not None:
            raise SimavrError("the board is already started")
        elf, harness = ensure_built(self.elf)
        self._tmp = tempfile.mkdtemp(prefix="fp_simavr_")
        args = [str(harness), "--elf", str(elf), *self.extra_args]
        if self.lockstep:
            args.append("--lockstep")
        if self.plant is not None:
            path = os.path.join(self._tmp, "plant.sock")
            self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self._listener.bind(path)
            self._listener.listen(1)
            self._listener.settimeout(self.start_timeout)
            args += ["--plant", path]
        stderr_path = os.path.join(self._tmp, "stderr.log")
        with open(stderr_path, "w") as err:
            self._proc = subprocess.Popen(
                args, stdout=subprocess.PIPE, stderr=err, text=True, bufsize=1
            )
        try:
            if self._listener is not None:
                try:
                    self._conn, _ = self._listener.accept()
                except TimeoutError:
                    what = "never connected to the plant socket"
                    raise SimavrError(self._failure(what)) from None
                self._conn.settimeout(0.5)
            self._start_reader()
            try:
                line = self._lines.get(timeout=self.start_timeout)
            except queue.Empty:
                raise SimavrError(self._failure("printed no pty path")) from None
            if not line.startswith("/"):
                raise SimavrError(self._failure(f"printed {line!r} instead of a pty path"))
            self._url = line
            if self._conn is not None:
                t = threading.Thread(target=self._serve_plant, name="simavr-plant", daemon=True)
                t.start()
                self._threads.append(t)
        except BaseException:
            self.close()
            raise

    def _failure(self, what: str) -> str:
        log = ""
        if self._tmp is not None:
            with contextlib.suppress(OSError):
                log = Path(self._tmp, "stderr.log").read_text()[-2000:]
        code = self._proc.poll() if self._proc is not None else None
        return f"simavr harness {what} (exit code {code}); its stderr:\n{log}"

    def _start_reader(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        stdout = proc.stdout

        def read() -> None:
            for line in stdout:
                self._lines.put(line.rstrip("\n"))
            self._lines.put("")  # EOF

        t = threading.Thread(target=read, name="simavr-stdout", daemon=True)
        t.start()
        self._threads.append(t)

    def _serve_plant(self) -> None:
        conn, plant = self._conn, self.plant
        assert conn is not None and plant is not None
        averager = DriveAverager(self.drive_window_ms)
        size = OUT_RECORD.size
        buf = bytearray()
        try:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(65536)
                except TimeoutError:
                    continue
                if not chunk:
                    return
                buf += chunk
                n = len(buf) // size
                if n == 0:
                    continue
                replies = bytearray()
                for k in range(n):
                    rec = unpack_out(bytes(buf[k * size : (k + 1) * size]))
                    plant.advance(rec.t_us, averager.push(rec))
                    adc, di = plant.sense()
                    replies += pack_in(adc, di)
                del buf[: n * size]
                conn.sendall(bytes(replies))
        except OSError as exc:
            if not self._stop.is_set():
                self._plant_error = exc
        except Exception as exc:
            self._plant_error = exc

    def _wait_line(self, prefix: str, timeout: float) -> str:
        while True:
            try:
                line = self._lines.get(timeout=timeout)
            except queue.Empty:
                raise SimavrError(self._failure(f"did not answer with {prefix!r}")) from None
            if line == "":
                raise SimavrError(self._failure("exited"))
            if line.startswith(prefix):
                return line

    def _signal(self, sig: signal.Signals) -> None:
        if self._proc is None or self._proc.poll() is not None:
            raise SimavrError(self._failure("is not running"))
        if self._plant_error is not None:
            raise SimavrError(f"the plant thread failed: {self._plant_error!r}")
        self._proc.send_signal(sig)

    def reset(self, timeout: float = 5.0) -> None:
        """Pulse the AVR's reset line (MCUSR reports EXTERNAL); returns once it rebooted."""
        self._signal(signal.SIGUSR1)
        self._wait_line("reset", timeout)

    def stats(self, timeout: float = 5.0) -> HarnessStats:
        """The harness statistics since the previous call (or the start)."""
        self._signal(signal.SIGUSR2)
        return HarnessStats.parse(self._wait_line("stats", timeout))

    def close(self) -> None:
        """Stop the harness and the plant thread, and remove the temporary files."""
        self._stop.set()
        proc, self._proc = self._proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
        for s in (self._conn, self._listener):
            if s is not None:
                s.close()
        self._conn = self._listener = None
        for t in self._threads:
            t.join(timeout=2)
        self._threads.clear()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
        self._url = None
