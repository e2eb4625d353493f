"""What a gateway session is asked to do and what it reports: its config and its summary.

:class:`RunnerConfig` is recorded in the session metadata (``runner``), :class:`RunSummary`
on ``/summary`` (its JSON Schema is ``gateway.schemas.SUMMARY_PROPERTIES``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from firmware_proto.messages import Config
from gateway.loop_core import LoopPolicy

__all__ = ["EXIT_CODES", "OPERATOR_REQUESTS", "Recorder", "RunSummary", "RunnerConfig",
           "percentile"]

#: outcome -> process exit code (a signal N gives 128 + N)
EXIT_CODES = {"completed": 0, "fault": 1, "recorder_failed": 3, "internal_error": 4,
              "estop": 5}
OPERATOR_REQUESTS = ("arm", "rearm", "walk", "stand", "learn", "quit", "estop", "go", "skip")


class Recorder(Protocol):
    """What the runner needs of a session recorder (in-process or in a child process)."""

    failure: str | None

    def write(self, topic: str, log_ns: int, data: dict[str, Any] | bytes,
              publish_ns: int | None = None) -> None: ...
    def event(self, log_ns: int, text: str, level: str = ..., kind: str = ...,
              **data: Any) -> None: ...
    def add_metadata(self, name: str, data: dict[str, Any]) -> None: ...
    def add_attachment(self, name: str, media_type: str, data: bytes,
                       log_ns: int = ...) -> None: ...
    def commit(self) -> None: ...
    def recorded(self) -> str: ...
    def close(self, summary: dict[str, Any] | None = ..., log_ns: int | None = ...) -> None: ...


@dataclass(frozen=True)
class RunnerConfig:
    """How one session runs.  Every field is recorded in the session metadata."""

    session: int | None = None  #: the first connection's session id (None: random)
    device: Config = field(default_factory=Config)
    duration_s: float | None = 10.0
    max_samples: int | None = None
    miss_window: int = 50  #: answered samples in the sliding window
    miss_budget: int = 10  #: skipped + late samples in the window before degrading
    link_loss_s: float = 0.5
    handshake_timeout_s: float = 2.0
    switch_interval_s: float = 0.0005  #: GIL hand-over bound while the loop runs
    gc_every: int = 20  #: answered samples between the loop's own young-generation collections
    reconnect_s: float = 0.0  #: how long to try to get a lost link back (0: do not)
    reconnect_backoff_s: tuple[float, float] = (0.05, 1.0)  #: first and longest retry delay
    rearm: str = "operator"  #: after a reconnect or a watchdog trip: "operator" or "auto"
    operator: bool = False  #: an operator is present (a console): it arms, re-arms, stops
    arm_at_start: bool = True
    walk_at_start: bool = True
    realtime: bool = False  #: run the real-time self-test (SCHED_FIFO, mlockall, ...)
    rt_priority: int = 50
    rt_cpu: int | None = None
    stop_timeout_s: float = 0.3  #: per request of the safe stop
    pings: int = 3  #: PING/PONG exchanges at each connection (clock offset, round trip)

    def __post_init__(self) -> None:
        if self.session is not None and not 1 <= self.session <= 0xFFFF:
            raise ValueError(f"session must be 1..65535, got {self.session}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ValueError(f"duration_s must be a finite number > 0, got {self.duration_s}")
        if self.rearm not in ("operator", "auto"):
            raise ValueError(f"rearm must be 'operator' or 'auto', got {self.rearm!r}")
        if not (math.isfinite(self.reconnect_s) and self.reconnect_s >= 0):
            raise ValueError(f"reconnect_s must be a finite number >= 0, got {self.reconnect_s}")
        rate, t2 = self.device.rate_hz, self.device.t2_watchdog_ms
        if rate * t2 <= 1000:  # one command per sample: a sample period >= T2 trips it
            raise ValueError(f"a sample rate of {rate} Hz (robot.tick_hz) is too slow for the "
                             f"device's watchdog: a command only every {1000 / max(rate, 1):g} ms"
                             f" lets T2 = {t2} ms latch it SAFE; give more than {1000 // t2} Hz")

    def policy(self) -> LoopPolicy:
        return LoopPolicy(self.miss_window, self.miss_budget, self.link_loss_s,
                          self.device.rate_hz)


def percentile(values: list[float] | list[int], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    k = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return float(s[k])


@dataclass
class RunSummary:
    """What happened in one session."""

    url: str
    stop_reason: str = ""
    outcome: str = ""  #: completed, fault, recorder_failed, internal_error, estop, signal
    exit_code: int = 0
    wall_s: float = 0.0
    samples: int = 0  #: STATE frames of this session received
    answered: int = 0
    skipped: int = 0  #: received but not answered (the host was behind)
    lost: int = 0  #: sample_seq numbers never received
    late: int = 0  #: samples the device flagged LATE
    degraded: int = 0  #: answered samples commanded Stand by the miss budget
    standing: int = 0  #: answered samples commanded Stand by the operator
    stale: int = 0  #: samples not newer than the last answered one (reordered, duplicated)
    segments: int = 0  #: connections (1 + successful reconnections)
    reconnects: int = 0
    link_lost_s: float = 0.0  #: time from link loss to a re-armable reconnection, summed
    foreign_frames: int = 0  #: frames of another session (ignored)
    latency_us_p50: float | None = None  #: device-measured STATE -> CMD applied
    latency_us_p99: float | None = None
    step_us_p50: float | None = None
    step_us_p99: float | None = None
    host_us_p50: float | None = None  #: host-measured receive -> send
    host_us_p99: float | None = None
    record_us_p50: float | None = None  #: the loop's time spent recording per batch
    record_us_p99: float | None = None
    device_counters: dict[str, int] = field(default_factory=dict)
    decoder_dropped: int = 0
    #: protocol 1.1: compact STATEs expanded, and those that could not be verified (dropped)
    compact_expanded: int = 0
    compact_dropped: int = 0
    caps: dict[str, int] = field(default_factory=dict)
    log: str | None = None
    recorder_failure: str | None = None
    safe_stop: str = ""  #: what the safe stop did
    last_observation: dict[str, Any] | None = None
    realtime: dict[str, Any] | None = None
    estop_latency_us: float | None = None  #: the operator's e-stop key to the ESTOP written

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
