"""The real-time loop's I/O shell: bring a device up, answer every STATE, record it, stop safely.

The device clocks the loop (spec.md 6): it streams STATE at the configured rate and the
host answers each with the controller's command.  What to answer, and when to degrade or
stop, is decided by the sans-I/O :class:`~gateway.loop_core.LoopCore`; this module does the
I/O around it: the port, the handshake, the recorder, signals, reconnects and the one
safe-stop path.

**Every exit goes through the same stop** (``docs/safety.md``): a signal (SIGINT, SIGTERM,
SIGHUP), the duration, the operator, a fault of the link, the device, the recorder, or any
exception anywhere in the loop.  The stop sends DISARM (ESTOP after an internal error or
the operator's e-stop), each request bounded in time, then reads the device's counters;
:attr:`RunSummary.outcome` and :attr:`RunSummary.exit_code` say what happened.  A failing
recorder never takes the safe stop with it: recording stops, the device is disarmed, the
summary says what failed and how much was recorded.

**Link loss** (no STATE for ``link_loss_s``, the port vanishing, read/write errors) is
recorded; with ``reconnect_s > 0`` the runner reopens the port with bounded backoff,
repeats HELLO (a fresh random session id), CONFIG, and holds the device SAFE (CONFIGURED,
not armed) until it is re-armed: by the operator (:meth:`GatewayRunner.request`) or, when
asked for, automatically (``rearm="auto"``).  The session and its log continue across the gap.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import queue
import secrets
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from firmware_proto import Frame
from firmware_proto.messages import Cmd, Config, Error, Estop, State
from gateway.client import DeviceClient
from gateway.clock import ClockFit
from gateway.exceptions import (
    DeviceResetError,
    DeviceTakenError,
    GatewayError,
    LinkBusyError,
    LinkClosedError,
    LinkError,
    LinkLostError,
    ReconnectGaveUpError,
    RecorderWriteError,
    SessionStopped,
)
from gateway.link import SerialLink
from gateway.loop_core import LoopCore, LoopPolicy, Stepper, StepResultLike
from gateway.realtime import RealtimeReport, realtime_setup
from gateway.schemas import JsonEncoder

__all__ = ["EXIT_CODES", "GatewayRunner", "RunSummary", "RunnerConfig", "StepResultLike",
           "Stepper"]

#: outcome -> process exit code (a signal N gives 128 + N)
EXIT_CODES = {"completed": 0, "fault": 1, "recorder_failed": 3, "internal_error": 4,
              "estop": 5}
OPERATOR_REQUESTS = ("arm", "rearm", "walk", "stand", "quit", "estop")
_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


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

    def policy(self) -> LoopPolicy:
        return LoopPolicy(self.miss_window, self.miss_budget, self.link_loss_s,
                          self.device.rate_hz)


def _percentile(values: list[float] | list[int], q: float) -> float | None:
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
    device_counters: dict[str, int] = field(default_factory=dict)
    decoder_dropped: int = 0
    caps: dict[str, int] = field(default_factory=dict)
    log: str | None = None
    recorder_failure: str | None = None
    safe_stop: str = ""  #: what the safe stop did
    last_observation: dict[str, Any] | None = None
    realtime: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _LinkDown(Exception):
    """The link is gone (internal: the session reconnects or ends)."""


class _Held(Exception):
    """The device is SAFE and nobody may re-arm it (internal: the session ends)."""


def _obs_dict(obs: Any) -> dict[str, Any]:
    to_dict = getattr(obs, "to_dict", None)
    if callable(to_dict):
        result: dict[str, Any] = to_dict()
        return result
    return {"value": repr(obs)}


class GatewayRunner:
    """One session of the real-time loop over ``link``, driven by ``controller``.

    Parameters
    ----------
    link
        The open link to the device.
    controller
        Stepped once per answered sample.
    recorder
        Where the session is recorded (None: not recorded).
    reopen
        Opens the link again after a loss (default: the same URL and baud rate).
    progress
        Called about once a second with the summary so far.
    announce
        Called with each line worth telling a user at once (the real-time self-test,
        link loss, reconnection).
    """

    def __init__(
        self,
        link: SerialLink,
        controller: Stepper,
        recorder: Recorder | None = None,
        config: RunnerConfig | None = None,
        *,
        reopen: Callable[[], SerialLink] | None = None,
        progress: Callable[[RunSummary], None] | None = None,
        announce: Callable[[str], None] | None = None,
    ) -> None:
        self.link = link
        self.controller = controller
        self.recorder = recorder
        self.config = config or RunnerConfig()
        self.core = LoopCore(controller, self.config.policy())
        self.client = DeviceClient(link, timeout=self.config.handshake_timeout_s)
        self.client.on_other_frame = self._on_other_frame
        self.summary = RunSummary(url=link.url)
        self.progress = progress
        self.announce = announce
        self.error: BaseException | None = None  #: the exception behind an internal error
        self.realtime_report: RealtimeReport | None = None
        self.clock = ClockFit()
        url, baud = link.url, link.baudrate
        self._reopen = reopen or (lambda: SerialLink.open(url, baudrate=baud))
        self._t0 = time.monotonic_ns()
        self._start = time.monotonic()
        self._signal: int | None = None
        self._requests: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._side_frames: list[Frame] = []
        self._foreign_run = 0
        self._session_ids: list[int] = []
        self._host_us: list[float] = []
        self._steps: list[float] = []
        self._enc = JsonEncoder()
        self._estop_requested = False
        self._gc_prepared = False
        self._dropped_before = 0
        self._recording = recorder is not None
        self._recorder_broke: RecorderWriteError | None = None
        self._side_samples = 0
        self._stopping = False

    # ------------------------------------------------------------------ public
    def now_ns(self) -> int:
        """Host time since the session started (the log time of its records), ns."""
        return time.monotonic_ns() - self._t0

    def request(self, name: str) -> None:
        """Ask the loop (from any thread) for ``arm``, ``rearm``, ``walk``, ``stand``,
        ``quit`` or ``estop``; it acts on it within one loop iteration."""
        if name not in OPERATOR_REQUESTS:
            raise ValueError(f"unknown request {name!r}; known: {', '.join(OPERATOR_REQUESTS)}")
        self._requests.put(name)

    def estop(self) -> None:
        """E-stop now, from any thread: an ESTOP frame goes on the wire at once, then the
        loop takes the safe-stop path."""
        self._estop_requested = True
        with contextlib.suppress(LinkError):
            self.link.send(Estop())
        self._requests.put("estop")

    # ------------------------------------------------------------------ recording
    def _rec(self, topic: str, log_ns: int, data: dict[str, Any] | bytes,
             publish_ns: int | None = None) -> None:
        """Record one message off the hot path; a failing recorder stops recording and is
        raised by the loop at its next iteration (never here, mid-request)."""
        if self._recording:
            assert self.recorder is not None
            try:
                self.recorder.write(topic, log_ns, data, publish_ns)
            except RecorderWriteError as exc:
                self._recorder_failed(exc)

    def _event(self, text: str, level: str = "info", kind: str = "note",
               log_ns: int | None = None, **data: Any) -> None:
        if self._recording:
            assert self.recorder is not None
            try:
                self.recorder.event(self.now_ns() if log_ns is None else log_ns, text, level,
                                    kind, **data)
            except RecorderWriteError as exc:
                self._recorder_failed(exc)

    def _drain_raw(self, now: int) -> None:
        link = self.link
        if self._recording:
            for chunk in link.rx_log or ():
                self._rec("/link/rx", now, chunk)
            for frame in link.tx_log or ():
                self._rec("/link/tx", now, frame)
        if link.rx_log:
            link.rx_log.clear()
        if link.tx_log:
            link.tx_log.clear()

    def _recorder_failed(self, exc: RecorderWriteError) -> None:
        """Stop recording (the safe stop must not depend on it) and keep the reason."""
        self._recording = False
        if self._recorder_broke is None:
            self._recorder_broke = exc
        if self.summary.recorder_failure is None:
            self.summary.recorder_failure = (f"{exc}; {exc.recorded}" if exc.recorded
                                             else str(exc))

    def _on_other_frame(self, frame: Frame) -> None:
        self._side_frames.append(frame)

    def _record_side_frames(self) -> None:
        """STATEs that streamed while a request waited for its answer: recorded, unanswered."""
        frames, self._side_frames = self._side_frames, []
        now = self.now_ns()
        for f in frames:
            if isinstance(f.msg, State) and f.session == self.link.session:
                self._side_samples += 1
                self._rec("/state", now, self._enc.state(f.msg, False, self.core.segment),
                          f.msg.t_us * 1000)

    # ------------------------------------------------------------------ the session
    def run(self) -> RunSummary:
        """Connect, arm, loop until the duration, a stop, or a fault; always stop safely."""
        s = self.summary
        self._start = time.monotonic()
        if self.recorder is not None:
            self.link.rx_log = []
            self.link.tx_log = []
        estop = False
        with self._signals(), self._realtime():
            try:
                self._record_setup()
                s.stop_reason = self._session()
                if self._estop_requested:
                    s.outcome, estop = "estop", True
                elif self._signal is not None:
                    s.outcome = "signal"
                else:
                    s.outcome = "completed"
            except (KeyboardInterrupt, SessionStopped) as exc:
                s.outcome = "signal"
                s.stop_reason = self._signal_text() if self._signal else f"interrupted ({exc})"
            except RecorderWriteError as exc:
                self._recorder_failed(exc)
                s.outcome, s.stop_reason = "recorder_failed", f"recording failed: {exc}"
            except _Held as exc:
                s.outcome, s.stop_reason = "fault", str(exc)
            except GatewayError as exc:
                self.error = exc
                if self._recorder_broke is not None:  # the recorder failed first
                    s.outcome = "recorder_failed"
                    s.stop_reason = f"recording failed: {self._recorder_broke}"
                else:
                    s.outcome, s.stop_reason = "fault", f"fault: {exc}"
            except Exception as exc:  # a bug: stop the robot first, report it after
                s.outcome, estop = "internal_error", True
                s.stop_reason = f"internal error: {type(exc).__name__}: {exc}"
                self.error = exc
                self._event(s.stop_reason, "error", "internal_error",
                            traceback=traceback.format_exc(limit=20))
            self._stopping = True  # further signals wait for the (bounded) safe stop
            if self._recorder_broke is not None and s.outcome != "recorder_failed":
                s.stop_reason += f" (and recording failed: {self._recorder_broke})"
            self._event(s.stop_reason, "info" if s.outcome == "completed" else "error", "stop",
                        outcome=s.outcome)
            self._safe_stop(estop=estop)
            if self._gc_prepared:
                self._gc_prepared = False
                gc.unfreeze()
                gc.enable()
        if s.outcome == "signal":
            s.exit_code = 128 + (self._signal or signal.SIGINT)
        else:
            s.exit_code = EXIT_CODES[s.outcome]
        self._finish()
        return s

    def _signal_text(self) -> str:
        assert self._signal is not None
        return f"stopped by {signal.Signals(self._signal).name}"

    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        """SIGINT/SIGTERM/SIGHUP ask the loop to stop (first) or break out at once (second)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, _frame: Any) -> None:
            if self._stopping:
                return  # the safe stop is under way and bounded: let it finish
            if self._signal is not None:
                raise KeyboardInterrupt(f"second {signal.Signals(signum).name}")
            self._signal = signum

        old = {sig: signal.signal(sig, handler) for sig in _SIGNALS}
        try:
            yield
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)

    @contextlib.contextmanager
    def _realtime(self) -> Iterator[None]:
        if not self.config.realtime:
            yield
            return
        with realtime_setup(priority=self.config.rt_priority, cpu=self.config.rt_cpu,
                            freeze_gc=False) as rep:
            self.realtime_report = rep
            yield

    def _record_setup(self) -> None:
        cfg = self.config
        self._prepare_gc()
        if self.realtime_report is not None:
            rep = self.realtime_report
            rep.gc_disabled = True
            rep.gc_frozen = gc.get_freeze_count()
            self.summary.realtime = rep.to_dict()
            if self.announce is not None:
                self.announce(rep.line())
        if self.recorder is None:
            return
        runner = {k: (list(v) if isinstance(v, tuple) else v)
                  for k, v in asdict(cfg).items() if k != "device"}
        self.recorder.add_metadata("runner", runner)
        self.recorder.add_metadata("clock", {
            "host_wall_ns_at_t0": time.time_ns() - self.now_ns(),
            "description": "log_time = host monotonic ns since t0; host_wall_ns_at_t0 + "
                           "log_time = wall clock; /timing clock_offset_us maps device t_us "
                           "onto log_time"})
        if self.realtime_report is not None:
            self.recorder.add_metadata("realtime", self.realtime_report.to_dict())

    def _session(self) -> str:
        cfg = self.config
        self._connect(first=True)
        if cfg.arm_at_start:
            self._arm("armed")
        if not cfg.walk_at_start:
            self.core.standing = True
        interval = sys.getswitchinterval()
        sys.setswitchinterval(cfg.switch_interval_s)
        try:
            while True:
                try:
                    return self._loop()
                except _LinkDown as exc:
                    if cfg.reconnect_s <= 0:
                        raise LinkLostError(f"{self.link.url}: {exc}; link lost") from None
                    self._reconnect(str(exc))
                    if cfg.rearm == "auto":
                        self._arm("re-armed automatically after reconnecting (--rearm auto)")
                    elif not cfg.operator:
                        raise _Held("link back after a loss, but the device is held SAFE: "
                                    "re-arming needs the operator (the console), or --rearm "
                                    "auto for an unattended simulated robot") from None
                    else:
                        self._tell("link back: the device is held SAFE until you re-arm it")
        finally:
            sys.setswitchinterval(interval)

    def _prepare_gc(self) -> None:
        # A full collection can stop Python for tens of ms: do it now (before ARM starts
        # the device's watchdog), freeze what setup made, and collect only the young
        # generation, in the loop's own slack.
        if self._gc_prepared:
            return
        gc.collect()
        gc.freeze()
        gc.disable()
        self._gc_prepared = True

    def _tell(self, text: str) -> None:
        if self.announce is not None:
            self.announce(text)

    # ------------------------------------------------------------------ connecting
    def _new_session_id(self, first: bool) -> int:
        if first and self.config.session is not None:
            sid = self.config.session
        else:
            sid = secrets.randbelow(0xFFFF) + 1
            while self._session_ids and sid == self._session_ids[-1]:
                sid = secrets.randbelow(0xFFFF) + 1
        self._session_ids.append(sid)
        return sid

    def _connect(self, first: bool) -> None:
        """HELLO (a fresh session), CAPS, CONFIG, clock pings; the device is CONFIGURED."""
        client = self.client
        self.link.should_abort = lambda: self._signal is not None
        sid = self._new_session_id(first)
        try:
            caps = client.hello(sid)
        except DeviceResetError as exc:
            assert client.caps is not None
            caps = client.caps
            self._event(str(exc), "warning", "device_reset", boot_count=caps.boot_count)
            self._tell(f"device rebooted: {exc}")
        self.summary.caps = asdict(caps)
        self._event(f"handshake: session {sid}, {caps}", kind="handshake", session=sid)
        if self.recorder is not None and first:
            self.recorder.add_metadata("firmware_caps", self.summary.caps)
            dev = {k: (v if not isinstance(v, tuple) else [int(m) for m in v])
                   for k, v in asdict(self.config.device).items()}
            self.recorder.add_metadata("device_config", dev)
            self.recorder.add_attachment("device_config.json", "application/json",
                                         json.dumps(dev, indent=2).encode(), self.now_ns())
        client.configure(self.config.device)
        t = self.now_ns()
        self.core.new_segment(t)
        self._event(f"segment {self.core.segment} starts", kind="segment", log_ns=t,
                    segment=self.core.segment, session=sid)
        self.clock.reset()
        for _ in range(self.config.pings):
            with contextlib.suppress(GatewayError):
                sample = client.ping()
                self._event(f"ping: round trip {sample.rtt_us} us", kind="ping",
                            rtt_us=sample.rtt_us, offset_us=sample.offset_us)
        self._record_side_frames()
        self.summary.segments = self.core.segment + 1

    def _arm(self, text: str) -> None:
        self.client.arm()
        self.core.hold()
        self._record_side_frames()
        self._event(text, kind="armed")

    def _reconnect(self, why: str) -> None:
        """Reopen the link with bounded backoff until a device answers, or give up."""
        cfg = self.config
        lost_at = time.monotonic()
        self._event(f"link lost: {why}", "error", "link_lost")
        self._tell(f"link lost ({why}); reconnecting for up to {cfg.reconnect_s:g} s")
        self._drop_link()
        delay, longest = cfg.reconnect_backoff_s
        attempts = 0
        last = ""
        while True:
            if self._signal is not None:
                raise SessionStopped("stopped while reconnecting")
            attempts += 1
            try:
                link = self._reopen()
            except LinkBusyError:
                raise
            except LinkError as exc:
                last = str(exc)
            else:
                self._adopt(link)
                try:
                    self._connect(first=False)
                except (LinkError, GatewayError) as exc:
                    if isinstance(exc, SessionStopped):
                        raise
                    last = str(exc)
                    self._drop_link()
                else:
                    took = time.monotonic() - lost_at
                    self.summary.reconnects += 1
                    self.summary.link_lost_s += took
                    self._event(f"link back after {took:.2f} s ({attempts} attempts): "
                                "device CONFIGURED, held SAFE until re-armed", "warning",
                                "reconnected", after_s=round(took, 3), attempts=attempts)
                    return
            if time.monotonic() - lost_at + delay > cfg.reconnect_s:
                raise ReconnectGaveUpError(
                    f"{self.link.url}: link lost ({why}) and not back after "
                    f"{cfg.reconnect_s:g} s ({attempts} attempts; last: {last})")
            end = time.monotonic() + delay
            while time.monotonic() < end and self._signal is None:
                time.sleep(min(0.02, max(0.0, end - time.monotonic())))
            delay = min(delay * 2, longest)

    def _drop_link(self) -> None:
        self.summary.decoder_dropped += self.link.decoder.counters.dropped
        self._dropped_before += self.link.decoder.counters.dropped
        self._drain_raw(self.now_ns())
        self.link.close()

    def _adopt(self, link: SerialLink) -> None:
        link.rx_log = [] if self.recorder is not None else None
        link.tx_log = [] if self.recorder is not None else None
        self.link = link
        self.client.link = link

    # ------------------------------------------------------------------ the loop
    def _requests_pending(self) -> str | None:
        """Act on the operator's requests; returns a stop reason if one ends the session."""
        while True:
            try:
                name = self._requests.get_nowait()
            except queue.Empty:
                return None
            self._event(f"operator: {name}", kind="operator", request=name)
            if name == "quit":
                return "quit by the operator"
            if name == "estop":
                self._estop_requested = True
                return "e-stop by the operator"
            if name in ("arm", "rearm"):
                self._arm(f"{name}ed by the operator")
            elif name == "walk":
                self.core.standing = False
            elif name == "stand":
                self.core.standing = True

    def _loop(self) -> str:
        cfg = self.config
        s = self.summary
        core = self.core
        enc = self._enc
        clock = self.clock
        end = None if cfg.duration_s is None else self._start + cfg.duration_s
        next_progress = time.monotonic() + 1.0
        host_us, steps = self._host_us, self._steps
        requests = self._requests
        while True:
            now = time.monotonic()
            if self._recorder_broke is not None:
                raise self._recorder_broke
            if self._signal is not None:
                return self._signal_text()
            if end is not None and now >= end:
                return "duration reached"
            if cfg.max_samples is not None and core.stats.answered >= cfg.max_samples:
                return "sample count reached"
            if not requests.empty():
                why = self._requests_pending()
                if why is not None:
                    return why
            link = self.link
            try:
                frames = link.receive(0.02)
            except LinkClosedError as exc:
                raise _LinkDown(str(exc)) from None
            rx_ns = self.now_ns()
            states = self._states_of(frames, rx_ns)
            if not states:
                if frames and self._recording:
                    self._drain_raw(rx_ns)
                if core.link_lost(rx_ns):
                    raise _LinkDown(f"no STATE for {cfg.link_loss_s:g} s")
                continue
            t_step = time.perf_counter_ns()
            d = core.on_states(states, rx_ns)
            step_us = (time.perf_counter_ns() - t_step) // 1000
            seg = core.segment
            seq = None
            if d.answer is not None:
                assert d.valves is not None and d.result is not None
                try:
                    seq = link.send(Cmd(d.answer.sample_seq, d.valves))
                except LinkClosedError as exc:
                    raise _LinkDown(str(exc)) from None
                tx_ns = self.now_ns()
                core.sent(seq, d.answer)
                host_us.append((tx_ns - rx_ns) / 1000)
                steps.append(step_us)
            for st in states:
                clock.update(st.t_us, rx_ns // 1000)
            if self._recording:
                self._drain_raw(rx_ns)
                rec = self.recorder
                assert rec is not None
                answer = d.answer
                for st in states:
                    rec.write("/state", rx_ns, enc.state(st, st is answer, seg), st.t_us * 1000)
                if answer is not None and seq is not None:
                    assert d.valves is not None and d.result is not None
                    pub = answer.t_us * 1000
                    rec.write("/cmd", tx_ns, enc.cmd(seq, answer.sample_seq, d.valves, seg), pub)
                    rec.write("/observation", tx_ns, enc.observation(d.result.observation), pub)
                    off = clock.offset_us(answer.t_us)
                    drift = clock.drift_ppm
                    rec.write("/timing", tx_ns, (
                        f'{{"sample_seq":{answer.sample_seq},"ctrl_seq":{d.ctrl_seq},'
                        f'"segment":{seg},"rx_us":{rx_ns // 1000},"tx_us":{tx_ns // 1000},'
                        f'"step_us":{step_us},"skipped":{len(d.skipped)},'
                        f'"degraded":{"true" if d.degraded else "false"},'
                        f'"stand":{"true" if d.standing else "false"},'
                        f'"clock_offset_us":{"null" if off is None else round(off, 1)},'
                        f'"clock_drift_ppm":{"null" if drift is None else round(drift, 3)}}}'
                    ).encode())
                for level, kind, text in d.events:
                    rec.event(rx_ns, text, level, kind)
                rec.commit()
            if d.answer is not None and core.stats.answered % cfg.gc_every == 0:
                gc.collect(0)  # the young generation only: well under a millisecond
            if d.stop is not None:
                self._device_not_armed(d.stop)
            if now >= next_progress:
                next_progress = now + 1.0
                if d.result is not None:
                    s.last_observation = _obs_dict(d.result.observation)
                self._update_stats()
                s.wall_s = now - self._start
                if self.progress is not None:
                    self.progress(s)

    def _states_of(self, frames: list[Frame], rx_ns: int) -> list[State]:
        """This session's STATEs; device errors become events, other sessions are counted."""
        if not frames:
            return []
        states: list[State] = []
        own = self.link.session
        for f in frames:
            m = f.msg
            if f.session != own:
                if isinstance(m, State):
                    self.summary.foreign_frames += 1
                    self._foreign_run += 1
                    if self._foreign_run > 50:
                        raise DeviceTakenError(
                            f"{self.link.url}: the device streams for session {f.session}, "
                            f"not ours ({own}): another host opened a session on it; "
                            "stopping rather than fighting over the robot")
                continue
            if isinstance(m, State):
                states.append(m)
            elif isinstance(m, Error):
                self._event(f"device error {m.code}: {m.text}", "warning", "device_error")
        if states:
            self._foreign_run = 0
        return states

    def _device_not_armed(self, why: str) -> None:
        """The device left ARMED by itself: stop, or wait for whoever may re-arm it."""
        cfg = self.config
        if "watchdog" in why and cfg.rearm == "auto":
            self._arm(f"re-armed automatically after: {why} (--rearm auto)")
            return
        if cfg.operator:
            self.core.hold()
            self._tell(f"{why}: the device is held SAFE until you re-arm it")
            return
        raise _Held(why)

    # ------------------------------------------------------------------ stopping
    def _safe_stop(self, *, estop: bool) -> None:
        """DISARM (ESTOP if ``estop``), bounded in time, then the device's counters."""
        s = self.summary
        link = self.link
        link.should_abort = None
        t = self.config.stop_timeout_s
        done: list[str] = []
        try:
            if estop:
                self.client.estop(timeout=t)
                done.append("ESTOP acknowledged")
            else:
                try:
                    self.client.disarm(timeout=t)
                except GatewayError:
                    self.client.disarm(timeout=t)  # one more try
                done.append("DISARM acknowledged")
        except GatewayError as exc:
            with contextlib.suppress(LinkError):
                link.send(Estop())
                done.append("ESTOP sent unacknowledged")
            done.append(f"the device did not acknowledge ({exc}); its watchdog makes it "
                        f"safe within {self.config.device.t2_watchdog_ms} ms")
        try:
            counters = self.client.counters(timeout=t)
            s.device_counters = asdict(counters)
        except GatewayError:
            pass
        s.safe_stop = "; ".join(done)
        self._record_side_frames()
        with contextlib.suppress(RecorderWriteError):
            if s.device_counters:
                self._rec("/counters", self.now_ns(), s.device_counters)
            self._event(f"safe stop: {s.safe_stop}", "info" if estop or "DISARM acknowledged"
                        in done else "warning", "safe_stop")
            self._drain_raw(self.now_ns())
            if self._recording:
                assert self.recorder is not None
                self.recorder.commit()

    def _update_stats(self) -> None:
        s = self.summary
        st = self.core.stats
        s.samples = st.samples + self._side_samples
        s.answered, s.skipped, s.lost, s.late = st.answered, st.skipped, st.lost, st.late
        s.degraded, s.standing = st.degraded, st.standing
        s.latency_us_p50 = _percentile(st.latencies_us, 50)
        s.latency_us_p99 = _percentile(st.latencies_us, 99)
        s.host_us_p50 = _percentile(self._host_us, 50)
        s.host_us_p99 = _percentile(self._host_us, 99)

    def _finish(self) -> None:
        s = self.summary
        s.wall_s = time.monotonic() - self._start
        s.decoder_dropped = self._dropped_before + self.link.decoder.counters.dropped
        self._update_stats()

    def close_log(self, log: str | None = None) -> str | None:
        """Write the summary and the index and close the recorder; returns what failed.

        The summary is stamped with the log time of the session's end.
        """
        rec = self.recorder
        if rec is None:
            return None
        self.summary.log = log
        try:
            rec.close(self.summary.to_dict(), self.now_ns())
        except RecorderWriteError as exc:
            if self.summary.recorder_failure is None:
                self.summary.recorder_failure = (f"{exc}; {exc.recorded}" if exc.recorded
                                                 else str(exc))
        except OSError as exc:
            self.summary.recorder_failure = f"closing the session log failed: {exc}"
        return self.summary.recorder_failure
