"""The gateway's real-time loop against the virtual device over a pty (issue 12).

    .venv/bin/python bench/bench_gateway.py [--seconds 60] [--rates 200,1000] [--long 600]
    .venv/bin/python bench/bench_gateway.py --quick          # 5 s each, for a smoke test

The device is ``fourphase device serve`` (the Python virtual device with the kinematic stub)
in its own process on a real pty; the gateway is :class:`gateway.runner.GatewayRunner` in
this process with the real-time self-test on.  For each rate, recording off and on run in
the same invocation, alternating, and print:

- host receive -> send latency (the loop's read of a STATE to its CMD written) p50, p99,
  p99.9, max;
- samples, answered, skipped (the host was behind), device-reported LATE, lost;
- the loop's time spent recording, per tick, as p50/p99 and as a share of the tick period
  (recording on), and the recorder child's CPU as a share of one core;
- whether every record reached the file (``/state`` messages = samples received,
  ``/cmd`` = answered), read back by the official MCAP reader.

Then a link-loss run: the device process is killed and started again; it prints the time
from the kill to the device answering again and from that to a re-armable reconnection.

Goals (issue 12, this machine): p99 <= 300 us at 1 kHz with recording on, recording <= 10 %
of the tick, no record dropped over 10 minutes at 1 kHz (``--long 600``).

    .venv/bin/python bench/bench_gateway.py --live [--seconds 30] [--rounds 3]

compares, in the same invocation and alternating, recording on with the live view off
against recording on with the live view on (issue 13) and a real Foxglove WebSocket client
(``websockets``, in its own process) subscribed to every channel; the client's message
count is printed beside.  Goal: the loop's p99 no more than 10 % worse.  (The link-loss run
is skipped with ``--live``.)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from firmware_proto.messages import Config
from gateway.controller import Controller
from gateway.link import SerialLink
from gateway.record_worker import BackgroundRecorder
from gateway.robot import load_robot
from gateway.runner import GatewayRunner, RunnerConfig
from gateway.stats import Histogram

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


def pct(values: Histogram, q: float) -> float:
    v = values.percentile(q)
    return float("nan") if v is None else v


class Device:
    def __init__(self, link: Path, max_rate: int) -> None:
        self.link, self.max_rate = link, max_rate
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> float:
        self.proc = subprocess.Popen([*FOURPHASE, "device", "serve", "--plant", "robot",
                                      "--max-rate", str(self.max_rate), "--link",
                                      str(self.link)], stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout is not None
        self.proc.stdout.readline()
        return time.monotonic()

    def kill(self) -> float:
        assert self.proc is not None
        t = time.monotonic()
        self.proc.kill()
        self.proc.wait(10)
        return t

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def count_topics(path: Path) -> dict[str, int]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    by_id = summary.statistics.channel_message_counts
    return {summary.channels[cid].topic: n for cid, n in by_id.items()}


class LiveClient:
    """A Foxglove WebSocket client in its own process, subscribed to every channel."""

    def __init__(self, url: str) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, "--client", url],
                                     stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("subscribed"):
            raise RuntimeError(f"live client did not subscribe: {line!r}")
        self.channels = int(line.split()[1])

    def finish(self) -> int:
        out, _ = self.proc.communicate(timeout=30)
        return int(out.split()[-1]) if out.strip() else -1


def live_client_main(url: str) -> int:
    """``--client URL``: subscribe to every channel, count messages until the server stops."""
    import asyncio
    import json

    import websockets

    async def watch() -> int:
        n = 0
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
            channels: list[dict[str, object]] = []
            while not channels:
                msg = json.loads(await ws.recv())
                if msg["op"] == "advertise":
                    channels = msg["channels"]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": k, "channelId": c["id"]} for k, c in enumerate(channels)]}))
            print(f"subscribed {len(channels)}", flush=True)
            try:
                async for frame in ws:
                    if isinstance(frame, bytes):
                        n += 1
            except websockets.ConnectionClosed:
                pass
        return n

    print(asyncio.run(watch()), flush=True)
    return 0


def one_run(device: Device, rate: int, seconds: float, record: bool,
            out: Path, live: bool = False) -> dict[str, object]:
    robot = dataclasses.replace(load_robot(), tick_hz=rate)
    link = SerialLink.open(str(device.link))
    log = out / f"bench-{rate}-{'on' if record else 'off'}-{time.monotonic_ns()}.mcap"
    rec = (BackgroundRecorder(log, live=("127.0.0.1", 0) if live else None) if record
           else None)
    client = LiveClient(f"ws://{rec.live_address}") if live and rec is not None else None
    cfg = RunnerConfig(duration_s=seconds, device=Config(rate_hz=rate), realtime=True,
                       miss_window=max(50, rate // 4), miss_budget=max(10, rate // 20))
    runner = GatewayRunner(link, Controller(robot), rec, cfg)
    child_cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    summary = runner.run()
    link.close()
    runner.close_log(str(log) if record else None)
    live_messages = client.finish() if client is not None else None
    child_cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    host = runner.host_us
    rec_us = runner.record_us
    row: dict[str, object] = {
        "rate": rate, "record": record, "outcome": summary.outcome,
        "stop_reason": summary.stop_reason, "wall_s": summary.wall_s,
        "stop": summary.stop_reason,
        "samples": summary.samples, "answered": summary.answered, "skipped": summary.skipped,
        "late": summary.late, "lost": summary.lost,
        "p50": pct(host, 50), "p99": pct(host, 99), "p999": pct(host, 99.9),
        "max": host.max if host.count else float("nan"),
        "rec_p50": pct(rec_us, 50), "rec_p99": pct(rec_us, 99),
        "rec_share": ((rec_us.mean or 0.0) * rate / 1e6) if rec_us.count else 0.0,
        "child_cpu": ((child_cpu1.ru_utime + child_cpu1.ru_stime)
                      - (child_cpu0.ru_utime + child_cpu0.ru_stime)) / summary.wall_s,
        "realtime": runner.realtime_report.line() if runner.realtime_report else "",
        "recorder_failure": summary.recorder_failure,
        "live": live, "live_messages": live_messages,
    }
    if record:
        counts = count_topics(log)
        row["complete"] = (counts.get("/state", 0) == summary.samples
                           and counts.get("/cmd", 0) == summary.answered)
        row["counts"] = counts
        row["mb"] = log.stat().st_size / 1e6
        log.unlink()
    return row


def link_loss_run(device: Device, out: Path) -> tuple[float, float, float]:
    """Kill the device, start it again at once; (kill -> device up, up -> reconnected, total)."""
    link = SerialLink.open(str(device.link))
    log = out / "loss.mcap"
    rec = BackgroundRecorder(log)
    cfg = RunnerConfig(duration_s=8.0, reconnect_s=20, rearm="auto", link_loss_s=0.3)
    runner = GatewayRunner(link, Controller(load_robot()), rec, cfg)
    marks: dict[str, float] = {}

    import threading

    def chaos() -> None:
        time.sleep(2.5)
        marks["kill"] = device.kill()
        marks["up"] = device.start()
        marks["up_ns"] = float(runner.now_ns())

    threading.Thread(target=chaos, daemon=True).start()
    summary = runner.run()
    runner.link.close()
    runner.close_log(str(log))
    from replay.reader import load_session

    events = load_session(log).topic("/events")
    back = next(t for t, e in events if e.get("kind") == "reconnected")
    up_to_back = (back - marks["up_ns"]) / 1e9
    assert summary.reconnects == 1, summary.stop_reason
    return marks["up"] - marks["kill"], up_to_back, summary.link_lost_s


def summarise_live(rows: list[dict[str, object]]) -> None:
    """Per rate: the medians over rounds of p50 and p99, live view off against on (rounds
    whose session did not complete, e.g. a device process stalled past its watchdog by the
    machine's load, are left out and counted)."""
    print("\nlive view off vs on (recording on in both; medians over the completed rounds):")
    for rate in sorted({int(str(r["rate"])) for r in rows}):
        done = [r for r in rows if r["rate"] == rate and r["outcome"] == "completed"]
        n_off = sum(1 for r in done if not r["live"])
        n_on = len(done) - n_off
        if not n_off or not n_on:
            print(f"  {rate:5d} Hz: not enough completed rounds")
            continue
        print(f"  {rate:5d} Hz: {n_off} rounds off, {n_on} on completed")
        for q in ("p50", "p99", "p999"):
            off = [float(str(r[q])) for r in done if not r["live"]]
            on = [float(str(r[q])) for r in done if r["live"]]
            a, b = statistics.median(off), statistics.median(on)
            print(f"  {rate:5d} Hz {q:>5}: off {a:6.0f} us, on {b:6.0f} us "
                  f"({100 * (b - a) / a:+.0f} %)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="200,1000")
    ap.add_argument("--rounds", type=int, default=1, help="off/on pairs per rate")
    ap.add_argument("--long", type=float, default=0.0,
                    help="then one recorded run this long at the highest rate")
    ap.add_argument("--quick", action="store_true", help="5 s runs")
    ap.add_argument("--live", action="store_true",
                    help="compare recording on with the live view off and on (a client "
                         "subscribed to every channel)")
    ap.add_argument("--client", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client is not None:
        return live_client_main(args.client)
    seconds = 5.0 if args.quick else args.seconds
    rates = [int(r) for r in args.rates.split(",")]
    out = Path(tempfile.mkdtemp(prefix="bench-gateway-"))
    device = Device(out / "robot", max(rates))
    device.start()
    rows = []
    try:
        pairs = ((True, False), (True, True)) if args.live else ((False, False), (True, False))
        for rate in rates:
            for _ in range(args.rounds):
                for record, live in pairs:
                    row = one_run(device, rate, seconds, record, out, live)
                    rows.append(row)
                    print(f"  {rate:5d} Hz recording {'on ' if record else 'off'}"
                          f"{', live view on' if live else ''}: "
                          f"p50 {row['p50']:.0f} us, p99 {row['p99']:.0f} us "
                          f"({row['stop_reason']})", flush=True)
        print(f"\n{rows[0]['realtime']}")
        print(f"\nreceive -> send on this machine ({seconds:g} s runs, device on a pty in its own "
              "process; os load average " + " ".join(f"{x:.2f}" for x in os.getloadavg()) + ")")
        print(f"{'rate':>6} {'rec':>4} {'live':>4} {'p50':>7} {'p99':>7} {'p99.9':>7} {'max':>8} "
              f"{'samples':>8} {'skipped':>7} {'late':>5} {'lost':>5} "
              f"{'rec p50':>8} {'rec p99':>8} {'share':>6} {'child':>6} complete  live msgs")
        for r in rows:
            share, child = float(str(r["rec_share"])), float(str(r["child_cpu"]))
            print(f"{r['rate']:>6} {'on' if r['record'] else 'off':>4} "
                  f"{'on' if r['live'] else 'off':>4} {r['p50']:>6.0f}u "
                  f"{r['p99']:>6.0f}u {r['p999']:>6.0f}u {r['max']:>7.0f}u {r['samples']:>8} "
                  f"{r['skipped']:>7} {r['late']:>5} {r['lost']:>5} "
                  + (f"{r['rec_p50']:>7.1f}u {r['rec_p99']:>7.1f}u {100 * share:>5.1f}% "
                     f"{100 * child:>5.1f}% {r['complete']!s:>8}" if r["record"] else "")
                  + (f"  {r['live_messages']}" if r["live"] else "")
                  + ("" if r["outcome"] == "completed" else f"  {r['outcome']}: {r['stop']}"))
        if args.live:
            summarise_live(rows)
        if args.long > 0:
            rate = max(rates)
            r = one_run(device, rate, args.long, True, out)
            print(f"\nlong run: {args.long:g} s asked, {r['wall_s']:.0f} s run "
                  f"({r['stop_reason']}) at {rate} Hz, recording on: {r['samples']} "
                  f"samples, answered {r['answered']}, p99 {r['p99']:.0f} us, every record in "
                  f"the file: {r['complete']} ({r['counts']})")
        if args.live:
            return 0
        t_up, t_back, lost = link_loss_run(device, out)
        print(f"\nlink loss: the device process killed and started again: it answered "
              f"{t_up:.2f} s after the kill (Python start-up); the gateway was re-armable "
              f"{1000 * t_back:.0f} ms after that ({lost:.2f} s from loss to reconnection)")
    finally:
        device.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
