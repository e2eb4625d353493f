"""The real-time loop's decisions, sans-I/O: which sample to answer, with what, and when to stop.

:class:`LoopCore` is the runner's brain without the port, the clock or the recorder.  The
I/O shell (:mod:`gateway.runner`) hands it every batch of STATE frames it read, with the
host time it read them at, and sends what it decides; :mod:`replay` hands it the batches a
session recorded and must get the same decisions back, bit for bit.

The rules (``firmware_proto/spec.md`` 6 and ``docs/safety.md``):

- **Answer the newest, skip the rest.** Of a batch, only the newest STATE is answered; the
  older ones are *skipped* (the controller sees the jump in ``sample_seq``).  The host never
  queues answers to old samples.
- **Only an armed device is commanded.** A STATE whose device state is not ARMED or STALE is
  never answered.  CONFIGURED samples before our ARM took effect are expected and free; a
  device that reports latched SAFE (ESTOP, watchdog) or CONFIGURED (someone disarmed it)
  after it was armed ends the segment: :attr:`Decision.stop` says why.
- **Degrade on a miss budget.** Skipped slots plus device-reported LATE samples in a sliding
  window of answered samples; above the budget every channel is commanded LOCK (Stand)
  until a whole window is clean again.
- **Stand on request.** The operator's Stop (:attr:`LoopCore.standing`) commands LOCK too.
  In both cases the controller is still stepped, so its time keeps up with the robot's.
- **Never an old sample.** A STATE whose ``sample_seq`` is not newer than the last one
  answered in this segment (a duplicated or reordered frame) is not answered, and counted
  in :attr:`LoopStats.stale`: the controller's time only moves forward.
- **Link loss.** No STATE of this session for ``link_loss_s`` of host time.
- **One controller time across reconnects.** A new HELLO restarts ``sample_seq`` at 0, but
  the controller must see time move forward: each segment maps the device's ``sample_seq``
  onto the controller's sequence (``ctrl_seq``), continuing from the previous segment by
  the host time that passed in between, quantised to sample periods.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from firmware_proto.messages import LOCKED, DeviceState, State, StateFlags, Valve
from gateway.stats import Histogram

__all__ = ["Decision", "LoopCore", "LoopPolicy", "LoopStats", "StepResultLike", "Stepper"]

_SEQ_MOD = 1 << 32
_ANSWERABLE = (DeviceState.ARMED, DeviceState.STALE)


class StepResultLike(Protocol):
    @property
    def command(self) -> tuple[Valve, ...]: ...

    @property
    def observation(self) -> Any: ...


class Stepper(Protocol):
    """Anything with the controller's ``step(state) -> result`` shape."""

    def step(self, state: State) -> StepResultLike: ...


@dataclass(frozen=True)
class LoopPolicy:
    """The loop's thresholds (all of them recorded in the session metadata)."""

    miss_window: int = 50  #: answered samples in the sliding window
    miss_budget: int = 10  #: skipped + late samples in the window before degrading
    link_loss_s: float = 0.5  #: no STATE for this long (host time) = link lost
    rate_hz: int = 200  #: the configured sample rate (quantises a reconnection gap)

    def __post_init__(self) -> None:
        if self.miss_window < 1:
            raise ValueError(f"miss_window must be >= 1, got {self.miss_window}")
        if not 0 <= self.miss_budget <= self.miss_window:
            raise ValueError(f"miss_budget must be within 0..miss_window, got {self.miss_budget}")
        if not self.link_loss_s > 0:
            raise ValueError(f"link_loss_s must be > 0, got {self.link_loss_s}")
        if self.rate_hz < 1:
            raise ValueError(f"rate_hz must be >= 1, got {self.rate_hz}")


@dataclass
class LoopStats:
    """What the loop saw, summed over every segment of a session."""

    samples: int = 0  #: STATE frames of this session received (answerable or not)
    answered: int = 0
    skipped: int = 0  #: answerable but not answered (the host was behind)
    lost: int = 0  #: sample_seq numbers never received
    late: int = 0  #: samples the device flagged LATE
    degraded: int = 0  #: answered samples commanded LOCK by the miss budget
    standing: int = 0  #: answered samples commanded LOCK by the operator's Stop
    stale: int = 0  #: answerable samples not newer than the last answered one (not answered)
    latencies_us: Histogram = field(default_factory=Histogram)  #: device-measured STATE -> CMD


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do with one batch of STATE frames.

    ``answer`` is the STATE to answer (None: send nothing), ``valves`` the block to send and
    ``result`` the controller's step on ``ctrl_seq``.  ``skipped`` are answerable states not
    answered; ``unanswered`` states that are not to be answered (device not armed).
    ``events`` are ``(level, kind, text)`` for ``/events``; ``stop`` ends the segment.
    """

    answer: State | None = None
    valves: tuple[Valve, ...] | None = None
    result: StepResultLike | None = None
    ctrl_seq: int | None = None
    skipped: tuple[State, ...] = ()
    unanswered: tuple[State, ...] = ()
    degraded: bool = False
    standing: bool = False
    events: tuple[tuple[str, str, str], ...] = ()
    stop: str | None = None


class LoopCore:
    """The decisions of the real-time loop, fed batch by batch.

    Parameters
    ----------
    controller
        Stepped once per answered sample.
    policy
        Thresholds; see :class:`LoopPolicy`.
    """

    def __init__(self, controller: Stepper, policy: LoopPolicy | None = None) -> None:
        self.controller = controller
        self.policy = policy or LoopPolicy()
        self.stats = LoopStats()
        self.standing = False  #: the operator asked for Stand (valves locked)
        self.segment = -1  #: index of the current connection (0 = the first)
        self._window: deque[int] = deque(maxlen=self.policy.miss_window)
        self._degraded = False
        self._armed_seen = False
        self._last_seq: int | None = None
        self._last_answered: int | None = None  # sample_seq last answered in this segment
        self._last_rx_ns: int | None = None
        self._pending: dict[int, int] = {}  # our CMD seq -> t_us of the STATE it answered
        self._ctrl_base: int | None = None  # ctrl_seq = base + sample_seq in this segment
        self._last_ctrl: int | None = None
        self._last_ctrl_rx_ns: int | None = None
        self._segment_start_ns = 0

    # ------------------------------------------------------------------ segments
    def new_segment(self, now_ns: int) -> None:
        """A (re)connection's HELLO was answered at host time ``now_ns``: start afresh.

        The miss window, the arming gate and the sequence mapping restart; the statistics,
        the operator's Stand and the controller carry over.
        """
        self.segment += 1
        self._window.clear()
        self._degraded = False
        self._armed_seen = False
        self._last_seq = None
        self._last_answered = None
        self._last_rx_ns = now_ns
        self._pending.clear()
        self._ctrl_base = None
        self._segment_start_ns = now_ns

    def hold(self) -> None:
        """The device is (being) armed again on this connection: answer nothing until its
        samples say ARMED, and judge misses afresh."""
        self._armed_seen = False
        self._window.clear()
        self._degraded = False

    @property
    def degraded(self) -> bool:
        return self._degraded

    @property
    def armed_seen(self) -> bool:
        """An ARMED or STALE sample arrived in this segment."""
        return self._armed_seen

    def link_lost(self, now_ns: int) -> bool:
        """True when no STATE of this session arrived for ``link_loss_s`` before ``now_ns``."""
        last = self._last_rx_ns if self._last_rx_ns is not None else self._segment_start_ns
        return now_ns - last > self.policy.link_loss_s * 1e9

    def sent(self, seq: int, answered: State) -> None:
        """The CMD answering ``answered`` went out with header ``seq`` (for the latency)."""
        pending = self._pending
        pending[seq] = answered.t_us
        if len(pending) > 64:
            pending.pop(next(iter(pending)))

    def _ctrl_seq(self, st: State, rx_ns: int) -> int:
        if self._ctrl_base is None:
            if self._last_ctrl is None:
                first = st.sample_seq
            else:
                # continue from the last step by the host time that passed, in periods
                assert self._last_ctrl_rx_ns is not None
                gap = round((rx_ns - self._last_ctrl_rx_ns) * self.policy.rate_hz / 1e9)
                first = self._last_ctrl + max(1, gap)
            self._ctrl_base = first - st.sample_seq
        return (self._ctrl_base + st.sample_seq) % _SEQ_MOD

    # ------------------------------------------------------------------ the decision
    def on_states(self, states: list[State], rx_ns: int) -> Decision:
        """Decide on one batch of this session's STATE frames, read at host time ``rx_ns``."""
        if not states:
            return Decision()
        s = self.stats
        self._last_rx_ns = rx_ns
        events: list[tuple[str, str, str]] = []
        unanswered: list[State] = []
        live: list[State] = []
        stop: str | None = None
        for st in states:
            s.samples += 1
            if self._last_seq is not None:
                gap = (st.sample_seq - self._last_seq - 1) % _SEQ_MOD
                if gap < _SEQ_MOD // 2:
                    s.lost += gap
            self._last_seq = st.sample_seq
            if StateFlags.LATE in st.flags:
                s.late += 1
            t = self._pending.pop(st.cmd_seq, None)
            if t is not None:
                s.latencies_us.add(st.cmd_t_us - t)
            if st.state in _ANSWERABLE:
                self._armed_seen = True
                live.append(st)
            else:
                unanswered.append(st)
                if self._armed_seen and stop is None:
                    stop = self._why_not_armed(st)
        if stop is not None:
            events.append(("error", "device_safe", f"{stop}; stopping"))
            return Decision(unanswered=tuple(live + unanswered), events=tuple(events),
                            stop=stop)
        last = self._last_answered
        if live and last is not None:
            fresh = [st for st in live if 0 < (st.sample_seq - last) % _SEQ_MOD < _SEQ_MOD // 2]
            if len(fresh) < len(live):
                s.stale += len(live) - len(fresh)
                unanswered.extend(st for st in live if not any(st is f for f in fresh))
                live = fresh
        if not live:
            return Decision(unanswered=tuple(unanswered))
        newest = live[-1]
        skipped = live[:-1]
        s.skipped += len(skipped)
        late_now = sum(1 for st in live if StateFlags.LATE in st.flags)
        window = self._window
        window.append(len(skipped) + late_now)
        misses = sum(window)
        if not self._degraded and misses > self.policy.miss_budget:
            self._degraded = True
            events.append(("warning", "degraded",
                           f"miss budget exceeded ({misses} in {len(window)}): Stand"))
        elif self._degraded and len(window) == window.maxlen and misses == 0:
            self._degraded = False
            events.append(("info", "resumed", "miss window clean again: resuming"))
        ctrl_seq = self._ctrl_seq(newest, rx_ns)
        ctrl_state = (newest if ctrl_seq == newest.sample_seq
                      else replace(newest, sample_seq=ctrl_seq))
        result = self.controller.step(ctrl_state)
        self._last_answered = newest.sample_seq
        self._last_ctrl = ctrl_seq
        self._last_ctrl_rx_ns = rx_ns
        override = self._degraded or self.standing
        valves = LOCKED if override else result.command
        s.answered += 1
        s.degraded += int(self._degraded)
        s.standing += int(self.standing and not self._degraded)
        return Decision(newest, valves, result, ctrl_seq, tuple(skipped), tuple(unanswered),
                        self._degraded, self.standing, tuple(events), None)

    @staticmethod
    def _why_not_armed(st: State) -> str:
        if st.state == DeviceState.SAFE:
            if StateFlags.ESTOP in st.flags:
                return "device latched SAFE (ESTOP)"
            if StateFlags.WATCHDOG in st.flags:
                return "device latched SAFE (watchdog)"
            return "device SAFE"
        return f"device left ARMED ({st.state.name}): disarmed by someone else"
