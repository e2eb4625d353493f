"""The real-time loop: bring a device up, answer every STATE with a CMD, record it all.

The device clocks the loop (spec.md 6): it streams STATE at the configured rate and the
host answers each with the controller's command.  The host never catches up: when
several STATEs are waiting it answers only the newest and records the others as skipped
(the controller sees the jump in ``sample_seq``).  Over a miss budget (skipped slots plus
device-reported LATE samples in a sliding window) it degrades to Stand — every channel
locked — until the window is clean again.  No STATE for ``link_loss_s`` stops the loop.
Every exit path disarms the device (best effort; its watchdog makes it safe anyway).
"""

from __future__ import annotations

import gc
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from firmware_proto.messages import (
    LOCKED,
    Cmd,
    Config,
    DeviceState,
    Error,
    State,
    StateFlags,
    Valve,
)
from gateway.client import DeviceClient
from gateway.exceptions import GatewayError, LinkLostError
from gateway.link import SerialLink
from gateway.recorder import SessionRecorder
from gateway.schemas import cmd_to_json, state_to_json


class StepResultLike(Protocol):
    @property
    def command(self) -> tuple[Valve, ...]: ...

    @property
    def observation(self) -> Any: ...


class Stepper(Protocol):
    """Anything with the controller's ``step(state) -> result`` shape."""

    def step(self, state: State) -> StepResultLike: ...


@dataclass(frozen=True)
class RunnerConfig:
    session: int = 1
    device: Config = field(default_factory=Config)
    duration_s: float | None = 10.0
    max_samples: int | None = None
    miss_window: int = 50  #: answered samples in the sliding window
    miss_budget: int = 10  #: skipped + late samples in the window before degrading
    link_loss_s: float = 0.5
    handshake_timeout_s: float = 2.0
    switch_interval_s: float = 0.0005  #: GIL hand-over bound while the loop runs
    gc_every: int = 20  #: answered samples between the loop's own young-generation collections


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    k = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return s[k]


@dataclass
class RunSummary:
    """What happened in one session."""

    url: str
    stop_reason: str = ""
    wall_s: float = 0.0
    samples: int = 0  #: STATE frames received
    answered: int = 0
    skipped: int = 0  #: received but not answered (the host was behind)
    lost: int = 0  #: sample_seq numbers never received
    late: int = 0  #: samples the device flagged LATE
    degraded: int = 0  #: answered samples commanded Stand by the miss budget
    latency_us_p50: float = float("nan")  #: device-measured STATE -> CMD applied
    latency_us_p99: float = float("nan")
    step_us_p50: float = float("nan")
    step_us_p99: float = float("nan")
    device_counters: dict[str, int] = field(default_factory=dict)
    decoder_dropped: int = 0
    caps: dict[str, int] = field(default_factory=dict)
    log: str | None = None
    last_observation: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _obs_json(obs: Any) -> dict[str, Any]:
    to_dict = getattr(obs, "to_dict", None)
    if callable(to_dict):
        result: dict[str, Any] = to_dict()
        return result
    return {"value": repr(obs)}


class GatewayRunner:
    """One session of the real-time loop over ``link``, driven by ``controller``."""

    def __init__(
        self,
        link: SerialLink,
        controller: Stepper,
        recorder: SessionRecorder | None = None,
        config: RunnerConfig | None = None,
        *,
        progress: Callable[[RunSummary], None] | None = None,
    ) -> None:
        self.link = link
        self.controller = controller
        self.recorder = recorder
        self.config = config or RunnerConfig()
        self.client = DeviceClient(link, timeout=self.config.handshake_timeout_s)
        self.summary = RunSummary(url=link.url)
        self.progress = progress
        self._t0 = time.monotonic_ns()
        self._latencies: list[float] = []
        self._steps: list[float] = []

    def _now_ns(self) -> int:
        return time.monotonic_ns() - self._t0

    def _event(self, text: str, level: str = "info") -> None:
        if self.recorder is not None:
            self.recorder.event(self._now_ns(), text, level)

    def _drain_raw(self) -> None:
        log = self.link.rx_log
        if log and self.recorder is not None:
            now = self._now_ns()
            for chunk in log:
                self.recorder.write("/link/rx", now, chunk)
        if log is not None:
            log.clear()

    def run(self) -> RunSummary:
        """Handshake, ARM, loop until the duration, a stop condition, or a fault."""
        cfg = self.config
        s = self.summary
        start = time.monotonic()
        if self.recorder is not None:
            self.link.rx_log = []
        try:
            caps = self.client.hello(cfg.session)
            s.caps = asdict(caps)
            self._event(f"handshake: {caps}")
            if self.recorder is not None:
                self.recorder.add_metadata("firmware_caps", s.caps)
                self.recorder.add_metadata("device_config", {
                    k: (v if not isinstance(v, tuple) else [int(m) for m in v])
                    for k, v in asdict(cfg.device).items()})
            self.client.configure(cfg.device)
            # A full collection can stop Python for tens of ms, longer with a big heap: do
            # it now, before ARM starts the device's watchdog, freeze what setup made,
            # and turn automatic collection off; the loop collects the young generation
            # itself in the slack right after each CMD is sent (see _loop).
            gc.collect()
            gc.freeze()
            gc_was_enabled = gc.isenabled()
            gc.disable()
            # Port reader threads (CAN, an in-process device) get the GIL within
            # switch_interval_s instead of CPython's 5 ms, a whole period at 200 Hz.
            interval = sys.getswitchinterval()
            sys.setswitchinterval(cfg.switch_interval_s)
            try:
                self.client.arm()
                self._event("armed")
                s.stop_reason = self._loop(start)
            finally:
                sys.setswitchinterval(interval)
                if gc_was_enabled:
                    gc.enable()
                gc.unfreeze()
        except GatewayError as exc:
            s.stop_reason = f"fault: {exc}"
            self._event(s.stop_reason, "error")
            self._safe_stop()
            raise
        except KeyboardInterrupt:
            s.stop_reason = "interrupted"
            self._safe_stop()
            raise
        else:
            self._safe_stop()
        finally:
            s.wall_s = time.monotonic() - start
            s.decoder_dropped = self.link.decoder.counters.dropped
            self._finish_stats(self._latencies, self._steps)
            self._drain_raw()
        return s

    def _safe_stop(self) -> None:
        try:
            self.client.disarm()
            self._event("disarmed")
            self.summary.device_counters = asdict(self.client.counters())
            if self.recorder is not None:
                self.recorder.write("/counters", self._now_ns(), self.summary.device_counters)
        except GatewayError as exc:
            self._event(f"could not disarm cleanly ({exc}); the device watchdog makes it safe",
                        "warning")

    def _loop(self, start: float) -> str:
        cfg = self.config
        s = self.summary
        rec = self.recorder
        window: deque[int] = deque(maxlen=cfg.miss_window)
        pending: dict[int, int] = {}  # our CMD seq -> t_us of the STATE it answered
        latencies = self._latencies
        steps = self._steps
        last_seq: int | None = None
        last_rx = time.monotonic()
        degraded = False
        armed_seen = False
        next_progress = start + 1.0
        while True:
            now = time.monotonic()
            if cfg.duration_s is not None and now - start >= cfg.duration_s:
                return "duration reached"
            if cfg.max_samples is not None and s.answered >= cfg.max_samples:
                return "sample count reached"
            frames = self.link.receive(0.02)
            rx_ns = self._now_ns()
            self._drain_raw()
            states: list[State] = []
            for f in frames:
                if isinstance(f.msg, State):
                    if not armed_seen and f.msg.state == DeviceState.CONFIGURED:
                        # sampled before our ARM took effect: nothing to answer, no miss
                        if rec is not None:
                            rec.write("/state", rx_ns, state_to_json(f.msg, answered=False),
                                      f.msg.t_us * 1000)
                        last_rx = time.monotonic()
                        continue
                    armed_seen = True
                    states.append(f.msg)
                elif isinstance(f.msg, Error):
                    self._event(f"device error {f.msg.code}: {f.msg.text}", "warning")
            if not states:
                if time.monotonic() - last_rx > cfg.link_loss_s:
                    raise LinkLostError(
                        f"{self.link.url}: no STATE for {cfg.link_loss_s:.2f} s; link lost")
                continue
            last_rx = time.monotonic()
            for st in states:
                s.samples += 1
                if last_seq is not None and st.sample_seq > last_seq + 1:
                    s.lost += st.sample_seq - last_seq - 1
                last_seq = st.sample_seq
                if StateFlags.LATE in st.flags:
                    s.late += 1
                t = pending.pop(st.cmd_seq, None)
                if t is not None:
                    latencies.append(st.cmd_t_us - t)
            newest = states[-1]
            skipped = len(states) - 1
            s.skipped += skipped
            if rec is not None:
                for st in states[:-1]:
                    rec.write("/state", rx_ns, state_to_json(st, answered=False), st.t_us * 1000)
                rec.write("/state", rx_ns, state_to_json(newest), newest.t_us * 1000)
            if newest.state == DeviceState.SAFE and StateFlags.LATCHED in newest.flags:
                why = "ESTOP" if StateFlags.ESTOP in newest.flags else "watchdog"
                self._event(f"device latched SAFE ({why}); stopping", "error")
                return f"device latched SAFE ({why})"
            late_now = sum(1 for st in states if StateFlags.LATE in st.flags)
            window.append(skipped + late_now)
            misses = sum(window)
            if not degraded and misses > cfg.miss_budget:
                degraded = True
                self._event(f"miss budget exceeded ({misses} in {len(window)}): Stand", "warning")
            elif degraded and len(window) == window.maxlen and misses == 0:
                degraded = False
                self._event("miss window clean again: resuming")
            t_step = time.perf_counter_ns()
            result = self.controller.step(newest)
            step_us = (time.perf_counter_ns() - t_step) / 1000
            valves = LOCKED if degraded else result.command
            cmd = Cmd(newest.sample_seq, valves)
            seq = self.link.send(cmd)
            tx_ns = self._now_ns()
            pending[seq] = newest.t_us
            if len(pending) > 64:
                pending.pop(next(iter(pending)))
            s.answered += 1
            s.degraded += int(degraded)
            if s.answered % cfg.gc_every == 0:
                gc.collect(0)  # the young generation only: well under a millisecond
            steps.append(step_us)
            if rec is not None:
                rec.write("/cmd", tx_ns, cmd_to_json(cmd, seq), newest.t_us * 1000)
                obs = _obs_json(result.observation)
                rec.write("/observation", tx_ns, obs, newest.t_us * 1000)
                rec.write("/timing", tx_ns, {
                    "sample_seq": newest.sample_seq, "rx_us": rx_ns // 1000,
                    "tx_us": tx_ns // 1000, "step_us": round(step_us),
                    "skipped": skipped, "degraded": degraded})
            if now >= next_progress:
                next_progress = now + 1.0
                s.last_observation = _obs_json(result.observation)
                s.wall_s = now - start
                self._finish_stats(latencies, steps)
                if self.progress is not None:
                    self.progress(s)

    def _finish_stats(self, latencies: list[float], steps: list[float]) -> None:
        s = self.summary
        s.latency_us_p50 = _percentile(latencies, 50)
        s.latency_us_p99 = _percentile(latencies, 99)
        s.step_us_p50 = _percentile(steps, 50)
        s.step_us_p99 = _percentile(steps, 99)
