"""Benchmarks of the ATmega2560 firmware in simavr (issue 3).

    .venv/bin/python bench/bench_firmware.py [--quick]

Prints:

1. codec cycles per frame on the AVR (encode STATE, decode CMD, CRC of a STATE body),
   measured with simavr's cycle counter on ``avr/codec_bench.c`` (interrupts off);
2. the main-loop load (busy cycles / all cycles, simavr's cycle counter) while streaming
   at 200 Hz and 500 Hz with a host answering every STATE with a CMD;
3. the highest STATE rate sustained at 1 Mbaud with the 16-channel scan and no frame
   lost (a firmware variant built with a higher ``max_rate_hz`` is swept upwards);
4. the host → firmware → host round trip over the pty (PING/PONG, and the CMD latency
   the device measures, ``cmd_t_us`` − answered ``t_us``), p50/p99, with our UART bridge
   and with simavr's stock ``uart_pty`` part.

Targets (issue 3): 500 Hz sustained, load <= 50 % at 200 Hz, round trip p99 <= 2 ms.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import serial

from firmware_proto import SCHEMA_HASH, FrameDecoder, encode
from firmware_proto.messages import (
    Arm,
    Cmd,
    Config,
    Hello,
    Ping,
    Pong,
    State,
    StateFlags,
    Valve,
    ValveMode,
)
from hil.simavr.board import FIRMWARE_DIR, SimavrBoard, ensure_built

SESSION = 9
VALVES = tuple(Valve(ValveMode(1 + i % 2), (i * 13) % 101) for i in range(16))


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


class Host:
    def __init__(self, url: str) -> None:
        self.port = serial.serial_for_url(url, baudrate=1_000_000, timeout=0.01)
        self.decoder = FrameDecoder()
        self.seq = 0

    def send(self, msg: object) -> None:
        self.port.write(encode(msg, SESSION, self.seq))  # type: ignore[arg-type]
        self.seq = (self.seq + 1) & 0xFFFF

    def open(self, rate_hz: int, arm: bool) -> None:
        self.send(Hello(1, 0, SESSION, SCHEMA_HASH))
        self.send(Config(rate_hz=rate_hz))
        time.sleep(0.1)
        self.port.reset_input_buffer()
        self.decoder = FrameDecoder()
        if arm:  # last: the T2 watchdog (100 ms) runs from here
            self.send(Arm())


@dataclass
class StreamResult:
    states: int
    lost: int
    late: int
    device_rate_hz: float
    latency_us: list[float]


def stream(host: Host, seconds: float, answer: bool) -> StreamResult:
    """Receive STATE for ``seconds`` (answering each with a CMD if ``answer``)."""
    seqs: list[int] = []
    t_us: dict[int, int] = {}
    dropped0: int | None = None  # the first frame may have been cut by reset_input_buffer
    lat: list[float] = []
    late = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for f in host.decoder.feed(host.port.read(host.port.in_waiting or 1)):
            m = f.msg
            if dropped0 is None:
                dropped0 = host.decoder.counters.dropped
            if not isinstance(m, State):
                continue
            seqs.append(m.sample_seq)
            t_us[m.sample_seq] = m.t_us
            late += StateFlags.LATE in m.flags
            if StateFlags.CMD_APPLIED in m.flags and m.sample_seq - 1 in t_us:
                lat.append(m.cmd_t_us - t_us[m.sample_seq - 1])
            if answer:
                host.send(Cmd(m.sample_seq, VALVES))
    lost = (seqs[-1] - seqs[0] + 1 - len(seqs)) if seqs else 0
    first, last = seqs[0], seqs[-1]
    rate = (last - first) / ((t_us[last] - t_us[first]) / 1e6) if last > first else 0.0
    dropped = host.decoder.counters.dropped - (dropped0 or 0)
    return StreamResult(len(seqs), lost + dropped, late, rate, lat)


def bench_codec() -> None:
    _make("bench-elf")
    elf = FIRMWARE_DIR / "build" / "codec_bench.elf"
    with SimavrBoard(elf=elf, lockstep=True) as board:
        time.sleep(0.3)
        s = board.stats()
    names = {"sample": "encode STATE frame (78 B payload)", "rxframe": "decode CMD frame",
             "rxbyte": "CRC-32C of 88 bytes"}
    print(f"codec cycles on the ATmega2560 (min over {s.section('sample')[0]} runs):")
    for key, label in names.items():
        lo = s.section(key)[1]
        print(f"  {label:36s} {lo:6d} cycles = {lo / 16:7.1f} us at 16 MHz")


def _make(*targets: str, build: Path | None = None, extra: str = "") -> None:
    args = ["make", "-s", "-C", str(FIRMWARE_DIR)]
    if build is not None:
        args.append(f"BUILD={build}")
    if extra:
        args.append(f"EXTRA_CFLAGS={extra}")
    subprocess.run([*args, *targets], check=True)


def bench_load(seconds: float) -> None:
    print("main-loop load (busy cycles / cycles), host answering every STATE:")
    with SimavrBoard() as board:
        host = Host(board.url)
        s = board.stats()
        time.sleep(0.5)
        s = board.stats()
        print(f"  no session (idle)      load {s.load * 100:5.1f} %")
        for rate in (200, 500):
            host.open(rate, arm=True)
            board.stats()
            r = stream(host, seconds, answer=True)
            s = board.stats()
            mean = s.section("sample")[2]
            print(f"  {rate} Hz armed+answered load {s.load * 100:5.1f} %   "
                  f"(STATE sample+encode {mean:.0f} cycles mean, late {r.late}/{r.states}, "
                  f"slips {s.values['slips']:.0f})")


def bench_max_rate(seconds: float) -> None:
    print("highest STATE rate at 1 Mbaud, 16-channel scan, no frame lost:")
    with tempfile.TemporaryDirectory() as tmp:
        build = Path(tmp)
        _make("all", build=build, extra="-DFP_MAX_RATE_HZ=2000")
        best = 0
        with SimavrBoard(elf=build / "firmware.elf") as board:
            host = Host(board.url)
            for rate in (500, 600, 700, 800, 900, 1000):
                host.open(rate, arm=False)
                board.stats()
                r = stream(host, seconds, answer=False)
                s = board.stats()
                ok = r.lost == 0 and abs(r.device_rate_hz - rate) <= 0.01 * rate
                print(f"  {rate:5d} Hz: {r.states} STATE, lost {r.lost}, device rate "
                      f"{r.device_rate_hz:7.1f} Hz, load {s.load * 100:5.1f} %, link "
                      f"{rate * 95 / 1e5 * 100:4.0f} %  {'ok' if ok else 'FAIL'}")
                if ok:
                    best = rate
                else:
                    break
    print(f"  => sustained up to {best} Hz (the shipped firmware caps max_rate_hz at 500: "
          "a 16-channel scan takes 1.66 ms, so above ~600 Hz a STATE mixes two scans)")


def bench_rtt(count: int, stock: bool) -> None:
    label = "stock uart_pty + simavr sleep" if stock else "own UART bridge"
    extra: tuple[str, ...] = ("--stock-uart-pty", "--stock-sleep") if stock else ()
    with SimavrBoard(extra_args=extra) as board:
        host = Host(board.url)
        for streaming in (False, True):
            if streaming:
                host.open(200, arm=False)
            rtts: list[float] = []
            for i in range(count):
                h0 = time.perf_counter()
                host.send(Ping(i))
                got = False
                while not got and time.perf_counter() - h0 < 1.0:
                    for f in host.decoder.feed(host.port.read(host.port.in_waiting or 1)):
                        got = got or isinstance(f.msg, Pong)
                if got:
                    rtts.append((time.perf_counter() - h0) * 1e3)
                time.sleep(0.002)
            what = "while streaming 200 Hz" if streaming else "idle link"
            print(f"  PING round trip, {label:29s} {what:22s} p50 {pct(rtts, 0.5):5.2f} ms  "
                  f"p99 {pct(rtts, 0.99):5.2f} ms  ({len(rtts)}/{count})")
        host.open(200, arm=True)
        r = stream(host, 2.0, answer=True)
        if r.latency_us:
            print(f"  CMD latency at the device, {label:22s} p50 "
                  f"{statistics.median(r.latency_us) / 1e3:5.2f} ms  p99 "
                  f"{pct(r.latency_us, 0.99) / 1e3:5.2f} ms  (late {r.late}/{r.states}; "
                  "includes 0.95 ms STATE + 0.35 ms CMD on the wire)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args()
    secs = 1.0 if args.quick else 3.0
    ensure_built()
    bench_codec()
    bench_load(secs)
    bench_max_rate(1.0 if args.quick else 2.0)
    print("round trips over the pty:")
    n = 100 if args.quick else 300
    bench_rtt(n, stock=False)
    bench_rtt(n // 3, stock=True)


if __name__ == "__main__":
    main()
