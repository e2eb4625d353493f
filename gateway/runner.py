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
import queue
import secrets
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict
from typing import Any

from firmware_proto import Frame
from firmware_proto.messages import Cmd, Counters, Error, Estop, GetCounters, State
from gateway.client import DeviceClient
from gateway.clock import ClockFit
from gateway.exceptions import (
    ControllerError,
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
from gateway.loop_core import LoopCore, Stepper, StepResultLike
from gateway.operator import OperatorEndpoint
from gateway.realtime import RealtimeReport, realtime_setup
from gateway.run_config import (
    EXIT_CODES,
    OPERATOR_REQUESTS,
    Recorder,
    RunnerConfig,
    RunSummary,
    percentile,
)
from gateway.session_log import SessionLog
from gateway.signals import StopSignals
from gateway.stats import Histogram

__all__ = ["EXIT_CODES", "GatewayRunner", "RunSummary", "RunnerConfig", "StepResultLike",
           "Stepper"]  # the config and summary types live in gateway.run_config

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
        operator: OperatorEndpoint | None = None,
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
        self.operator = operator  #: the operator's console, when one is attached
        self.error: BaseException | None = None  #: the exception behind an internal error
        self.realtime_report: RealtimeReport | None = None
        self.clock = ClockFit()
        url, baud = link.url, link.baudrate
        self._reopen = reopen or (lambda: SerialLink.open(url, baudrate=baud))
        self._t0 = time.monotonic_ns()
        self._start = time.monotonic()
        self.signals = StopSignals()
        self.log = SessionLog(recorder, self.now_ns, self._t0)
        self._requests: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._side_frames: list[Frame] = []
        self._foreign_run = 0
        self._session_ids: list[int] = []
        self.host_us = Histogram()  #: host receive -> send, per answered sample
        self.steps_us = Histogram()  #: the loop core's decision (the controller's step in it)
        self.record_us = Histogram()  #: the loop's time spent recording, per batch
        self._estop_requested = False
        self._gc_prepared = False
        self._dropped_before = 0
        self._expanded_before = 0
        self._compact_dropped_before = 0
        self._side_samples = 0
        self._last_state: State | None = None
        self._last_obs: Any = None
        self._held: str | None = None  #: why the device is held SAFE, while it is
        self._link_state = "connecting"
        self._status_next = 0.0
        self._rate_mark = (time.monotonic(), 0)
        self._counters_next = 0.0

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
    def _event(self, text: str, level: str = "info", kind: str = "note",
               log_ns: int | None = None, **data: Any) -> None:
        self.log.event(text, level, kind, log_ns, **data)

    def _on_other_frame(self, frame: Frame) -> None:
        self._side_frames.append(frame)

    def _record_side_frames(self) -> None:
        """STATEs that streamed while a request waited for its answer: recorded, unanswered."""
        frames, self._side_frames = self._side_frames, []
        now = self.now_ns()
        for f in frames:
            if isinstance(f.msg, State) and f.session == self.link.session:
                self._side_samples += 1
                self.log.state(f.msg, False, self.core.segment, now)

    # ------------------------------------------------------------------ the session
    def run(self) -> RunSummary:
        """Connect, arm, loop until the duration, a stop, or a fault; always stop safely."""
        s = self.summary
        self._start = time.monotonic()
        if self.recorder is not None:
            self.link.rx_log = []
            self.link.tx_log = []
        estop = False
        with self.signals, self._realtime():
            try:
                self._setup()
                s.stop_reason = self._session()
                if self._estop_requested:
                    s.outcome, estop = "estop", True
                elif self.signals.signal is not None:
                    s.outcome = "signal"
                else:
                    s.outcome = "completed"
            except (KeyboardInterrupt, SessionStopped) as exc:
                s.outcome = "signal"
                s.stop_reason = (self.signals.text() if self.signals.signal is not None
                                 else f"interrupted ({exc})")
            except RecorderWriteError as exc:
                self.log.failed(exc)
                s.outcome, s.stop_reason = "recorder_failed", f"recording failed: {exc}"
            except _Held as exc:
                s.outcome, s.stop_reason = "fault", str(exc)
            except GatewayError as exc:
                self.error = exc
                if self.log.broke is not None:  # the recorder failed first
                    s.outcome = "recorder_failed"
                    s.stop_reason = f"recording failed: {self.log.broke}"
                else:
                    s.outcome, s.stop_reason = "fault", f"fault: {exc}"
            except Exception as exc:  # a bug: stop the robot first, report it after
                s.outcome, estop = "internal_error", True
                s.stop_reason = f"internal error: {type(exc).__name__}: {exc}"
                self.error = exc
                self._event(s.stop_reason, "error", "internal_error",
                            traceback=traceback.format_exc(limit=20))
            self.signals.stopping = True  # further signals wait for the bounded safe stop
            if self.log.broke is not None and s.outcome != "recorder_failed":
                s.stop_reason += f" (and recording failed: {self.log.broke})"
            self._event(s.stop_reason, "info" if s.outcome == "completed" else "error", "stop",
                        outcome=s.outcome)
            self._safe_stop(estop=estop)
            if self._gc_prepared:
                self._gc_prepared = False
                gc.unfreeze()
                gc.enable()
        if s.outcome == "signal":
            s.exit_code = 128 + (self.signals.signal or signal.SIGINT)
        else:
            s.exit_code = EXIT_CODES[s.outcome]
        self._finish()
        return s

    @contextlib.contextmanager
    def _realtime(self) -> Iterator[None]:
        if not self.config.realtime:
            yield
            return
        with realtime_setup(priority=self.config.rt_priority, cpu=self.config.rt_cpu,
                            freeze_gc=False) as rep:
            self.realtime_report = rep
            yield

    def _setup(self) -> None:
        self._prepare_gc()
        rep = self.realtime_report
        if rep is not None:
            rep.gc_disabled = True
            rep.gc_frozen = gc.get_freeze_count()
            self.summary.realtime = rep.to_dict()
            self._tell(rep.line())
        self.log.setup(self.config, self.summary.realtime)

    def _session(self) -> str:
        cfg = self.config
        self._connect(first=True)
        if cfg.arm_at_start:
            self._arm("armed")
        if not cfg.walk_at_start:
            self.core.standing = True
            self._event("standing until the operator walks", kind="operator", request="stand")
        interval = sys.getswitchinterval()
        sys.setswitchinterval(cfg.switch_interval_s)
        try:
            while True:
                try:
                    return self._loop()
                except _LinkDown as exc:
                    if cfg.reconnect_s <= 0:
                        raise LinkLostError(f"{self.link.url}: {exc}; link lost") from None
                    stop = self._reconnect(str(exc))
                    if stop is not None:
                        return stop
                    if cfg.rearm == "auto":
                        self._arm("re-armed automatically after reconnecting (--rearm auto)")
                    elif not cfg.operator:
                        raise _Held("link back after a loss, but the device is held SAFE: "
                                    "re-arming needs the operator (the console), or --rearm "
                                    "auto for an unattended simulated robot") from None
                    else:
                        self._held = "reconnected after a link loss"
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
        self.link.should_abort = lambda: self.signals.signal is not None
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
        if first:
            self.log.device(self.summary.caps, self.config.device)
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
        self._link_state = "up"

    def _arm(self, text: str) -> None:
        self.client.arm()
        self.core.hold()
        self._record_side_frames()
        self._event(text, kind="armed")

    def _reconnect(self, why: str) -> str | None:
        """Reopen the link with bounded backoff until a device answers, or give up; the
        stop reason if the operator quits or e-stops meanwhile."""
        cfg = self.config
        lost_at = time.monotonic()
        self._event(f"link lost: {why}", "error", "link_lost",
                    cause="timeout" if why.startswith("no STATE for") else "port")
        self._link_state = "reconnecting"
        if self.operator is not None:
            self.operator.send(self._status(time.monotonic()))
        self._tell(f"link lost ({why}); reconnecting for up to {cfg.reconnect_s:g} s")
        self._drop_link()
        delay, longest = cfg.reconnect_backoff_s
        attempts = 0
        last = ""
        while True:
            if self.signals.signal is not None:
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
                    return None
            if time.monotonic() - lost_at + delay > cfg.reconnect_s:
                raise ReconnectGaveUpError(
                    f"{self.link.url}: link lost ({why}) and not back after "
                    f"{cfg.reconnect_s:g} s ({attempts} attempts; last: {last})")
            end = time.monotonic() + delay
            while time.monotonic() < end and self.signals.signal is None:
                time.sleep(min(0.02, max(0.0, end - time.monotonic())))
                if self.operator is not None:
                    stop = self._console(time.monotonic())
                    if stop is not None:
                        return f"{stop} while reconnecting"
            delay = min(delay * 2, longest)

    def _drop_link(self) -> None:
        self._dropped_before += self.link.decoder.counters.dropped
        self._expanded_before += self.link.states.counters.expanded
        self._compact_dropped_before += self.link.states.counters.dropped
        self.log.drain_raw(self.link)
        self.link.close()

    def _adopt(self, link: SerialLink) -> None:
        self._event(f"link opened again: {link.url}", kind="link_open")  # a fresh decoder
        link.rx_log = [] if self.log.active else None
        link.tx_log = [] if self.log.active else None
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
            why = self._act(name, {})
            if why is not None:
                return why

    def _act(self, name: str, data: dict[str, Any]) -> str | None:
        """Carry out one operator action; a stop reason if it ends the session."""
        ctrl: Any = self.controller
        if name == "quit":
            return "quit by the operator"
        if name == "estop":
            self._estop_requested = True
            return "e-stop by the operator"
        if name in ("arm", "rearm") and self._link_state != "up":
            self._event(f"{name} refused: the link is down; re-arm once it is back",
                        "warning", "arm_refused")
            self._tell(f"{name}: not while the link is down (re-arm once it is back)")
        elif name in ("arm", "rearm"):
            self._arm(f"{name}ed by the operator")
            self._held = None
        elif name == "walk":
            self.core.standing = False
        elif name == "stand":
            self.core.standing = True
        elif name == "learn" and hasattr(ctrl, "learning"):
            ctrl.learning = not ctrl.learning
            self._event(f"learning {'on' if ctrl.learning else 'off'}", kind="learning",
                        learning=bool(ctrl.learning))
        elif name == "jog" and hasattr(ctrl, "jog") and self.core.armed_seen:
            # (a key held before ARM is not remembered: it must not drive after it)
            try:
                ctrl.jog(int(data.get("channel", -1)), str(data.get("mode", "")),
                         int(data.get("duty", 0)))
            except (ControllerError, TypeError, ValueError) as exc:
                self._event(f"jog refused: {exc}", "warning", "jog_refused")
        elif name == "release" and hasattr(ctrl, "release"):
            ctrl.release()
        elif name in ("go", "skip") and hasattr(ctrl, "operator"):
            ctrl.operator(name)
        return None

    def _console(self, now: float) -> str | None:
        """Poll the operator's console: its keys, and a status snapshot ~10 times a second."""
        op = self.operator
        assert op is not None
        for msg in op.poll():
            if msg.get("type") != "key":
                continue
            action = str(msg.get("action", "none"))
            key = str(msg.get("key", ""))
            if action == "estop":
                self.estop()  # on the wire first, then everything else
                t_key = msg.get("t_ns")
                if isinstance(t_key, int):
                    self.summary.estop_latency_us = (time.monotonic_ns() - t_key) / 1000
            extra = {k: v for k, v in msg.items() if k in ("channel", "mode", "duty")}
            self._event(f"key {key!r}: {action}", kind="key", key=key, action=action, **extra)
            why = self._act(action, msg)
            if why is not None:
                return why
        if op.gone:
            raise _Held("the operator's console went away: stopped safely")
        if now >= self._status_next:
            self._status_next = now + 0.1
            op.send(self._status(now))
        return None

    def _status(self, now: float) -> dict[str, Any]:
        """What the console shows: the device, the link, the loop, the controller."""
        s = self.summary
        st = self.core.stats
        last = self._last_state
        ctrl: Any = self.controller
        obs = self._last_obs
        status: dict[str, Any] = {
            "type": "status", "t": round(now - self._start, 2), "url": self.link.url,
            "link": self._link_state, "held": self._held, "segments": self.core.segment + 1,
            "reconnects": s.reconnects, "samples": st.samples, "answered": st.answered,
            "skipped": st.skipped, "late": st.late, "lost": st.lost, "degraded": st.degraded,
            "walking": not self.core.standing, "degrading": self.core.degraded,
            "rate_hz": self._rate_hz(now),
            "host_us_p99": percentile(self.host_us.recent[-1000:], 99),
            "latency_us_p99": percentile(st.latencies_us.recent[-1000:], 99),
            "link_counters": {"bytes_tx": self.link.bytes_tx,
                              "frames": self.link.decoder.counters.frames,
                              "dropped": self.link.decoder.counters.dropped,
                              "crc_errors": self.link.decoder.counters.crc_errors,
                              "foreign": s.foreign_frames},
            "device_counters": s.device_counters,
        }
        if last is not None:
            status.update(device=last.state.name, flags=int(last.flags), adc=list(last.adc),
                          di=last.di, t_us=last.t_us, applied=[[int(v.mode), v.duty]
                                                               for v in last.applied])
        if obs is not None and hasattr(obs, "legs") and hasattr(obs, "pss"):
            status.update(legs=[{"leg": leg.leg, "behaviour": leg.behaviour,
                                 "phase": leg.phase, "code": leg.code} for leg in obs.legs],
                          pss=obs.pss, wci_ms=obs.wci_ms)
        if hasattr(ctrl, "learning"):
            status["learning"] = bool(ctrl.learning)
            learner = getattr(ctrl, "learner", None)
            if learner is not None and ctrl.learning:
                status["q"] = learner.q.round(4).tolist()
                status["actions_ms"] = list(learner.actions_ms)
                status["learner_steps"] = learner.steps
        program_status = getattr(ctrl, "status", None)
        if callable(program_status):
            status["program"] = program_status()
        return status

    def _rate_hz(self, now: float) -> float:
        n = self.core.stats.samples
        prev_t, prev_n = self._rate_mark
        self._rate_mark = (now, n)
        return round((n - prev_n) / (now - prev_t), 1) if now > prev_t else 0.0

    def _loop(self) -> str:
        cfg = self.config
        s = self.summary
        core = self.core
        log = self.log
        enc = log.enc
        clock = self.clock
        signals = self.signals
        end = None if cfg.duration_s is None else self._start + cfg.duration_s
        next_progress = time.monotonic() + 1.0
        host_us, steps, record_us = self.host_us, self.steps_us, self.record_us
        requests = self._requests
        finished = getattr(self.controller, "finished", None)  # programs that end by themselves
        while True:
            now = time.monotonic()
            if log.broke is not None:
                raise log.broke
            if signals.signal is not None:
                return signals.text()
            if end is not None and now >= end:
                return "duration reached"
            if cfg.max_samples is not None and core.stats.answered >= cfg.max_samples:
                return "sample count reached"
            if finished is not None and getattr(self.controller, "finished", False):
                return "the program finished"
            if not requests.empty():
                why = self._requests_pending()
                if why is not None:
                    return why
            if self.operator is not None:
                why = self._console(now)
                if why is not None:
                    return why
                if now >= self._counters_next:  # answered in the stream, never waited for
                    self._counters_next = now + 2.0
                    with contextlib.suppress(LinkError):
                        self.link.send(GetCounters())
            link = self.link
            try:
                frames = link.receive(0.02)
            except LinkClosedError as exc:
                raise _LinkDown(str(exc)) from None
            rx_ns = self.now_ns()
            states = self._states_of(frames, rx_ns)
            if not states:
                if frames:
                    log.drain_raw(link)
                if core.link_lost(rx_ns):
                    raise _LinkDown(f"no STATE for {cfg.link_loss_s:g} s")
                continue
            self._last_state = states[-1]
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
                host_us.add((tx_ns - rx_ns) / 1000)
                steps.add(step_us)
            for st in states:
                clock.update(st.t_us, rx_ns // 1000)
            if log.active:
                t_rec = time.perf_counter_ns()
                log.drain_raw(link)
                rec = log.recorder
                assert rec is not None
                answer = d.answer
                try:
                    for st in states:
                        rec.write("/state", rx_ns, enc.state(st, st is answer, seg),
                                  st.t_us * 1000)
                    if answer is not None and seq is not None:
                        assert d.valves is not None and d.result is not None
                        pub = answer.t_us * 1000
                        rec.write("/cmd", tx_ns, enc.cmd(seq, answer.sample_seq, d.valves, seg),
                                  pub)
                        obs = d.result.observation
                        if obs is not None:
                            rec.write("/observation", tx_ns, enc.observation(obs), pub)
                        rec.write("/timing", tx_ns, enc.timing(
                            answer.sample_seq, d.ctrl_seq, seg, rx_ns // 1000, tx_ns // 1000,
                            step_us, len(d.skipped), d.degraded, d.standing,
                            clock.offset_us(answer.t_us), clock.drift_ppm))
                    for level, kind, text in d.events:
                        rec.event(rx_ns, text, level, kind)
                    rec.commit()
                except RecorderWriteError as exc:
                    log.failed(exc)
                record_us.add((time.perf_counter_ns() - t_rec) / 1000)
            if d.answer is not None and core.stats.answered % cfg.gc_every == 0:
                gc.collect(0)  # the young generation only: well under a millisecond
            if d.result is not None:
                self._last_obs = d.result.observation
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
            elif isinstance(m, Counters):
                self.summary.device_counters = asdict(m)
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
            self._held = why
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
        if s.device_counters:
            self.log.write("/counters", self.now_ns(), s.device_counters)
        self._event(f"safe stop: {s.safe_stop}", "info" if estop or "DISARM acknowledged"
                    in done else "warning", "safe_stop")
        self.log.drain_raw(link)
        self.log.commit()

    def _update_stats(self) -> None:
        s = self.summary
        st = self.core.stats
        s.samples = st.samples + self._side_samples
        s.answered, s.skipped, s.lost, s.late = st.answered, st.skipped, st.lost, st.late
        s.degraded, s.standing, s.stale = st.degraded, st.standing, st.stale
        s.latency_us_p50 = st.latencies_us.percentile(50)
        s.latency_us_p99 = st.latencies_us.percentile(99)
        s.host_us_p50 = self.host_us.percentile(50)
        s.host_us_p99 = self.host_us.percentile(99)
        s.step_us_p50 = self.steps_us.percentile(50)
        s.step_us_p99 = self.steps_us.percentile(99)
        s.record_us_p50 = self.record_us.percentile(50)
        s.record_us_p99 = self.record_us.percentile(99)

    def _finish(self) -> None:
        s = self.summary
        s.wall_s = time.monotonic() - self._start
        s.decoder_dropped = self._dropped_before + self.link.decoder.counters.dropped
        s.compact_expanded = self._expanded_before + self.link.states.counters.expanded
        s.compact_dropped = self._compact_dropped_before + self.link.states.counters.dropped
        s.recorder_failure = self.log.failure
        self._update_stats()

    def close_log(self, log: str | None = None) -> str | None:
        """Write the summary (stamped with the session's end) and the index, close the
        recorder; returns what failed, if anything."""
        if self.recorder is None:
            return None
        self.summary.log = log
        self.summary.recorder_failure = self.log.close(self.summary.to_dict(), self.now_ns())
        return self.summary.recorder_failure
