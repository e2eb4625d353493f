"""Benchmarks of the ATmega2560 firmware in simavr (issues 3 and 16).

    .venv/bin/python bench/bench_firmware.py [--quick] [--no-before] [--no-wall]

Everything but the last part runs in simulated AVR time only, with the harness's scripted
host (``fp_simavr --host``: no pty, no wall clock), so the figures are the same on any
machine, every run:

1. codec cycles per frame on the AVR (``avr/codec_bench.c``, interrupts off);
2. last command byte -> first coil pin moving, p50/p99 (the command's last byte ends on
   the line as simavr clocks it: 11 bits a byte), idle (STATE at 10 Hz, a command every
   ~6 ms) and while streaming at the full rate (500 Hz at 1 Mbaud, the host answering
   every STATE 300 us after its last byte);
3. the PING round trip while streaming at 200 Hz (PING on the line, the device, PONG on
   the line; no host software in it);
4. fresh 16-channel scans per second and bytes on the wire per scan at 57600, 115200 and
   1 000 000 baud, at the rate CAPS reports for each (protocol 1.1: STATE_COMPACT; 1.0:
   full STATE), the host answering every sample (scans/s: the rate of the samples received,
   by the device's own clock, when none is lost or dropped, which each line shows);
5. main-loop load (busy cycles / cycles) in each of those runs;
6. the same for the firmware as it was before issue 16 (built from git, protocol 1.0),
   so that "before" and "after" come from one harness;
7. the PING round trip in wall-clock time over the pty (real-time harness), as issue 3
   measured it: it includes the host's Python, the pty and the harness's pacing, and is
   noisy on a loaded machine.

StandardFirmata 2.5.9 cannot be rebuilt here (no network): its figures are quoted from
issue 16, which measured it in the same simavr UART bridge.  Goals (issue 16): command to
pin p99 <= 100 us idle, <= 300 us streaming at the full rate; PING p99 <= 2 ms at 200 Hz;
more fresh scans per byte than Firmata, and at least its scans/s at every baud.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import serial

from firmware_proto import SCHEMA_HASHES, FrameDecoder, encode
from firmware_proto.messages import Config, Hello, Ping, Pong
from hil.simavr.board import FIRMWARE_DIR, HARNESS_BIN, SimavrBoard, ensure_built

REPO = FIRMWARE_DIR.parent.parent
BEFORE_COMMIT = "0cfae9b"  #: main before issue 16 (protocol 1.0 firmware)
CYC_PER_US = 16
#: StandardFirmata 2.5.9 in the same simavr bridge, as issue 16 reports it.
FIRMATA = {"scans_57600": 111, "scans_115200": 222, "scans_1000000": 390, "bytes_per_scan": 48,
           "idle_p50": 43, "idle_p99": 52, "stream_p50": 1077, "stream_p99": 2593}
#: Our firmware before issue 16, as issue 16 reports it (its own harness).
ISSUE_BEFORE = {"scans_57600": 57, "scans_115200": 118, "scans_1000000": 499.5,
                "bytes_per_scan": 90, "idle_p50": 474, "idle_p99": 521, "stream_p50": 1038,
                "stream_p99": 1290, "ping_p99": "2.18-2.53 ms"}


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


@dataclass
class HostRun:
    """One ``fp_simavr --host`` run: the harness's stats, the host's summary, the timings."""

    stats: dict[str, float]
    host: dict[str, float]
    cmd_us: list[float]  #: from the command's last byte on the line (the line modelled)
    cmd_rxc_us: list[float]  #: from the UART's receive-complete of that byte
    ping_us: list[float]

    @property
    def load(self) -> float:
        return self.stats["load"]


def _kv(line: str) -> dict[str, float]:
    out = {}
    for item in line.split()[1:]:
        k, _, v = item.partition("=")
        if v.replace(".", "", 1).replace("-", "", 1).isdigit():
            out[k] = float(v)
    return out


def host_run(elf: Path, spec: str) -> HostRun:
    with tempfile.NamedTemporaryFile("r", suffix=".txt") as timing:
        proc = subprocess.run(
            [str(HARNESS_BIN), "--elf", str(elf), "--host", spec, "--timing", timing.name],
            capture_output=True, text=True, timeout=600, check=True)
        lines = Path(timing.name).read_text().splitlines()
    out = proc.stdout.splitlines()
    stats = _kv(next(s for s in out if s.startswith("stats ")))
    host = _kv(next(s for s in out if s.startswith("host ")))
    cmd_lines = [ln.split() for ln in lines if ln.startswith("cmd ")]
    cmd = [int(f[2]) / CYC_PER_US for f in cmd_lines]
    rxc = [int(f[5]) / CYC_PER_US for f in cmd_lines if len(f) > 5 and int(f[5]) >= 0]
    ping = [int(ln.split()[2]) / CYC_PER_US for ln in lines if ln.startswith("ping ")]
    return HostRun(stats, host, cmd, rxc, ping)


def _make(*targets: str, build: Path | None = None, extra: str = "", baud: int | None = None,
          directory: Path = FIRMWARE_DIR) -> None:
    args = ["make", "-s", "-C", str(directory)]
    if build is not None:
        args.append(f"BUILD={build}")
    if extra:
        args.append(f"EXTRA_CFLAGS={extra}")
    if baud is not None:
        args.append(f"BAUD={baud}")
    subprocess.run([*args, *targets], check=True)


def build_variants(tmp: Path) -> dict[int, Path]:
    """The firmware at each baud rate (1 Mbaud is the default build)."""
    elves = {1_000_000: FIRMWARE_DIR / "build" / "firmware.elf"}
    for baud in (57600, 115200):
        _make("all", build=tmp / f"fw{baud}", baud=baud)
        elves[baud] = tmp / f"fw{baud}" / "firmware.elf"
    return elves


def build_before(tmp: Path) -> Path | None:
    """The firmware of BEFORE_COMMIT, from git (None if git cannot give it)."""
    src = tmp / "before"
    src.mkdir()
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", BEFORE_COMMIT,
                                  "firmware_proto/firmware"], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(src)], input=archive.stdout, check=True)
        fw = src / "firmware_proto" / "firmware"
        _make("all", directory=fw)
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        print(f"  (the firmware before issue 16 could not be built from git: {exc})")
        return None
    return fw / "build" / "firmware.elf"


# ---------------------------------------------------------------------------- parts
def bench_codec() -> None:
    _make("bench-elf")
    elf = FIRMWARE_DIR / "build" / "codec_bench.elf"
    with SimavrBoard(elf=elf, lockstep=True) as board:
        time.sleep(0.3)
        s = board.stats()
    names = {"sample": "encode STATE frame (78 B payload)", "rxframe": "decode CMD frame",
             "rxbyte": "CRC-32C of 88 bytes"}
    print(f"1. codec cycles on the ATmega2560 (min over {s.section('sample')[0]} runs):")
    for key, label in names.items():
        lo = s.section(key)[1]
        print(f"   {label:36s} {lo:6d} cycles = {lo / 16:7.1f} us at 16 MHz")


IDLE = "rate=10,t1=2000,t2=9000,answer_us=-1,cmd_every_us=6000"
STREAM = "rate=0,answer_us=300"
PING200 = "rate=200,answer_us=300,ping_ms=10"


def latency_line(label: str, r: HostRun) -> str:
    line = (f"   {label:44s} p50 {pct(r.cmd_us, 0.5):7.1f} us  p99 {pct(r.cmd_us, 0.99):7.1f} us"
            f"  max {max(r.cmd_us):7.1f} us  ({len(r.cmd_us)} commands, load "
            f"{r.load * 100:4.1f} %)")
    if r.cmd_rxc_us:
        line += (f"\n   {'':44s} p50 {pct(r.cmd_rxc_us, 0.5):7.1f} us  p99 "
                 f"{pct(r.cmd_rxc_us, 0.99):7.1f} us  max {max(r.cmd_rxc_us):7.1f} us  "
                 "(from the UART's receive-complete)")
    return line


def bench_latency(elf: Path, secs: int, minor: int, who: str) -> dict[str, HostRun]:
    runs = {
        "idle": host_run(elf, f"minor={minor},{IDLE},seconds={secs}"),
        "stream": host_run(elf, f"minor={minor},{STREAM},seconds={secs}"),
    }
    rate = int(runs["stream"].host["rate"])
    print(latency_line(f"{who}, idle (STATE at 10 Hz)", runs["idle"]))
    print(latency_line(f"{who}, streaming at {rate} Hz (full rate)", runs["stream"]))
    return runs


def bench_ping(elf: Path, secs: int, minor: int, who: str) -> HostRun:
    r = host_run(elf, f"minor={minor},{PING200},seconds={secs}")
    wire = 21 * 11  # the PING's 21 bytes (with the host's leading delimiter) on the line
    rtt = [p + wire for p in r.ping_us]
    print(f"   {who}, PING round trip streaming 200 Hz     p50 {pct(rtt, 0.5) / 1e3:5.2f} ms  "
          f"p99 {pct(rtt, 0.99) / 1e3:5.2f} ms  ({len(rtt)} PINGs, one every 10 ms; command p99 "
          f"{pct(r.cmd_us, 0.99):.0f} us meanwhile, load {r.load * 100:4.1f} %)")
    return r


def bench_scans(elves: dict[int, Path], secs: int, minors: tuple[int, ...],
                who: str) -> dict[tuple[int, int], HostRun]:
    out = {}
    for baud, elf in elves.items():
        for minor in minors:
            r = host_run(elf, f"minor={minor},{STREAM},seconds={secs}")
            h, st = r.host, r.stats
            kind = "STATE_COMPACT" if minor else "full STATE   "
            cap = int(h["caps_max_rate"])
            print(f"   {who} {baud:>7d} baud, 1.{minor} {kind}: CAPS max {cap:3d} Hz"
                  f" -> {h['device_hz']:6.1f} fresh scans/s, {h['bytes_per_state']:5.1f} B/scan,"
                  f" lost {int(h['lost'])}, dropped {int(st['tx_dropped'])}, load "
                  f"{r.load * 100:4.1f} %")
            out[baud, minor] = r
    return out


def bench_rtt_wall(count: int) -> None:
    with SimavrBoard() as board:
        port = serial.serial_for_url(board.url, baudrate=1_000_000, timeout=0.01)
        dec = FrameDecoder()
        seq = 0

        def send(msg: object) -> None:
            nonlocal seq
            port.write(b"\x00" + encode(msg, 3, seq))  # type: ignore[arg-type]
            seq += 1

        send(Hello(1, 1, 3, SCHEMA_HASHES[1]))
        send(Config(rate_hz=200))
        time.sleep(0.2)
        port.reset_input_buffer()
        board.stats()
        rtts: list[float] = []
        for i in range(count):
            h0 = time.perf_counter()
            send(Ping(i))
            got = False
            while not got and time.perf_counter() - h0 < 1.0:
                got = any(isinstance(f.msg, Pong)
                          for f in dec.feed(port.read(port.in_waiting or 1)))
            if got:
                rtts.append((time.perf_counter() - h0) * 1e3)
            time.sleep(0.002)
        slips = board.stats().values["slips"]
    print(f"   PING round trip over the pty, streaming 200 Hz: p50 {pct(rtts, 0.5):5.2f} ms  "
          f"p99 {pct(rtts, 0.99):5.2f} ms  ({len(rtts)}/{count}; the harness fell behind real "
          f"time {slips:.0f} times: the machine's load, not the firmware)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--no-before", action="store_true", help="skip the pre-issue-16 firmware")
    ap.add_argument("--no-wall", action="store_true", help="skip the wall-clock PING")
    args = ap.parse_args()
    secs = 1 if args.quick else 3
    ensure_built()
    bench_codec()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        elves = build_variants(tmp)
        before = None if args.no_before else build_before(tmp)
        fw = elves[1_000_000]
        print("2. last command byte -> first coil pin, 1 Mbaud, simulated time; first line from\n"
              "   the byte's end on the line (an ideal line: conservative, it includes simavr's\n"
              "   receive pacing, which clocks each byte from the read of the one before), second\n"
              "   line from the receive-complete of that byte in simavr's UART:")
        now = bench_latency(fw, secs, 1, "now   ")
        was = bench_latency(before, secs, 0, "before") if before else None
        print(f"   issue 16 (its harness): before p50/p99 {ISSUE_BEFORE['idle_p50']}/"
              f"{ISSUE_BEFORE['idle_p99']} us idle, {ISSUE_BEFORE['stream_p50']}/"
              f"{ISSUE_BEFORE['stream_p99']} us streaming; StandardFirmata {FIRMATA['idle_p50']}/"
              f"{FIRMATA['idle_p99']} us idle, {FIRMATA['stream_p50']}/{FIRMATA['stream_p99']} us "
              "streaming (quoted, not rebuilt)")
        print("   goal: p99 <= 100 us idle, <= 300 us streaming at the full rate")
        print("3. PING round trip, simulated time (PING and PONG on the line + the device):")
        bench_ping(fw, secs, 1, "now   ")
        if before:
            bench_ping(before, secs, 0, "before")
        print(f"   goal: p99 <= 2 ms (issue 16: before {ISSUE_BEFORE['ping_p99']}, wall clock)")
        print("4./5. fresh 16-channel scans per second at the CAPS rate, host answering, and "
              "main-loop load:")
        scans = bench_scans(elves, secs, (1, 0), "now   ")
        if before:
            bench_scans({1_000_000: before}, secs, (0,), "before")
        print("   StandardFirmata (quoted from issue 16, not rebuilt): "
              f"{FIRMATA['scans_57600']} / {FIRMATA['scans_115200']} / "
              f"{FIRMATA['scans_1000000']} scans/s at 57600 / 115200 / 1M, "
              f"{FIRMATA['bytes_per_scan']} B/scan")
        print(f"   issue 16, ours before: {ISSUE_BEFORE['scans_57600']} / "
              f"{ISSUE_BEFORE['scans_115200']} / {ISSUE_BEFORE['scans_1000000']} scans/s, "
              f"{ISSUE_BEFORE['bytes_per_scan']} B/scan")
        best = {b: scans[b, 1].host["device_hz"] for b in (57600, 115200, 1_000_000)}
        beats = all(best[b] >= FIRMATA[f"scans_{b}"] for b in best)
        per_byte = scans[57600, 1].host["bytes_per_state"] < FIRMATA["bytes_per_scan"]
        print(f"   => at least Firmata's scans/s at every baud: {'yes' if beats else 'NO'}; "
              f"more scans per byte: {'yes' if per_byte else 'NO'}")
        print("   main-loop load, 1 Mbaud: idle "
              f"{now['idle'].load * 100:.1f} %, 500 Hz answered {now['stream'].load * 100:.1f} %"
              + (f" (before: idle {was['idle'].load * 100:.1f} %, 500 Hz "
                 f"{was['stream'].load * 100:.1f} %)" if was else ""))
    if not args.no_wall:
        print("7. wall clock:")
        bench_rtt_wall(100 if args.quick else 300)


if __name__ == "__main__":
    main()
