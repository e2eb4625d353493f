"""Perturbations of a recorded trace: what a real link, device and robot can do to the inputs.

A :class:`Perturbed` example is a window of a recorded :class:`~replay.trace.Trace` (its
``start`` batch and ``length``) and a tuple of perturbations applied to it in order.  Each
perturbation is a small frozen dataclass whose integer fields are taken modulo the sizes
of the window, so any values make a valid trace, and whose "zero" values change the
least: that is what lets Hypothesis compose them freely and shrink an example toward the
recorded trace (no perturbation) and a short window (:mod:`replay.strategies`).

Sensor perturbations change the samples: pot noise, a stuck or saturated A/D channel, tilt
switch chatter, a stuck tilt switch, a foot contact lost or stuck.  Device perturbations
change what the device reports: LATE, STALE, a latched SAFE (optionally re-armed).  Link
perturbations change what the host read and when: dropped, duplicated, reordered and late
STATEs (late: read with a later batch, as after a stall of the host), a ``sample_seq``
jump, a link-loss window.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, replace

from firmware_proto.messages import LOCKED, DeviceState, State, StateFlags
from replay.regroup import by_batch as _by_batch
from replay.regroup import flatten as _flatten
from replay.regroup import rebuild as _rebuild
from replay.regroup import with_states as _with_states
from replay.trace import HOLD, LINK_LOST, SEGMENT, STAND, STOP, WALK, Batch, Item, Mark, Trace

__all__ = [
    "PERTURBATIONS", "AdcNoise", "AdcSaturated", "AdcStuck", "DeviceLate", "DeviceSafe",
    "DeviceStale", "DropStates", "DuplicateState", "FootContact", "LateStates", "LinkLoss",
    "Perturbation", "Perturbed", "ReorderStates", "SeqJump", "StuckSwitch", "TiltChatter",
    "window",
]

_ADC_MAX = 1023
_SEQ_MOD = 1 << 32


class Perturbation:
    """Base of every perturbation: :meth:`apply` maps the window's samples (and batches)."""

    #: sensor / device perturbations change samples in place; link ones restructure batches
    structural = False

    def on_states(self, states: list[State], ctx: _Ctx) -> None:  # pragma: no cover
        raise NotImplementedError

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> str:
        fields = ", ".join(f"{k}={v}" for k, v in vars_of(self).items())
        return f"{type(self).__name__}({fields})"


def vars_of(p: object) -> dict[str, object]:
    return {k: getattr(p, k) for k in getattr(p, "__dataclass_fields__", {})}


@dataclass
class _Ctx:
    """What perturbations may need to know about the robot."""

    tilt_bits: tuple[int, ...]
    foot_bits: tuple[int, ...]
    n_adc: int = 16


def _span(start: int, n: int, size: int) -> range:
    if size == 0:
        return range(0)
    s = start % size
    return range(s, min(size, s + max(1, n)))


# ---------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class AdcNoise(Perturbation):
    """Pot noise: every sample in the span gets ±``amplitude`` counts on one channel."""

    start: int
    n: int
    channel: int
    amplitude: int
    seed: int = 0

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        rng = random.Random(self.seed)
        ch = self.channel % ctx.n_adc
        amp = abs(self.amplitude)
        for i in _span(self.start, self.n, len(states)):
            st = states[i]
            adc = list(st.adc)
            adc[ch] = min(_ADC_MAX, max(0, adc[ch] + rng.randint(-amp, amp)))
            states[i] = replace(st, adc=tuple(adc))


@dataclass(frozen=True)
class AdcStuck(Perturbation):
    """A stuck A/D channel: it keeps the value it had at the span's first sample."""

    start: int
    n: int
    channel: int

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        span = _span(self.start, self.n, len(states))
        if not span:
            return
        ch = self.channel % ctx.n_adc
        v = states[span[0]].adc[ch]
        for i in span:
            adc = list(states[i].adc)
            adc[ch] = v
            states[i] = replace(states[i], adc=tuple(adc))


@dataclass(frozen=True)
class AdcSaturated(Perturbation):
    """A saturated A/D channel (0 or full scale), e.g. a broken pot wire."""

    start: int
    n: int
    channel: int
    high: bool = False

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        ch = self.channel % ctx.n_adc
        v = _ADC_MAX if self.high else 0
        for i in _span(self.start, self.n, len(states)):
            adc = list(states[i].adc)
            adc[ch] = v
            states[i] = replace(states[i], adc=tuple(adc))


def _set_bit(st: State, bit: int, on: bool) -> State:
    di = st.di | (1 << bit) if on else st.di & ~(1 << bit)
    return st if di == st.di else replace(st, di=di)


@dataclass(frozen=True)
class TiltChatter(Perturbation):
    """A mercury tilt switch chattering: it toggles on every other sample of the span."""

    start: int
    n: int
    switch: int

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        bit = ctx.tilt_bits[self.switch % len(ctx.tilt_bits)]
        for k, i in enumerate(_span(self.start, self.n, len(states))):
            if k % 2 == 0:
                st = states[i]
                states[i] = replace(st, di=st.di ^ (1 << bit))


@dataclass(frozen=True)
class StuckSwitch(Perturbation):
    """A tilt switch stuck closed (or open) over the span."""

    start: int
    n: int
    switch: int
    closed: bool = True

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        bit = ctx.tilt_bits[self.switch % len(ctx.tilt_bits)]
        for i in _span(self.start, self.n, len(states)):
            states[i] = _set_bit(states[i], bit, self.closed)


@dataclass(frozen=True)
class FootContact(Perturbation):
    """A foot contact switch lost (open) or stuck (closed) over the span."""

    start: int
    n: int
    leg: int
    stuck: bool = False

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        bit = ctx.foot_bits[self.leg % len(ctx.foot_bits)]
        for i in _span(self.start, self.n, len(states)):
            states[i] = _set_bit(states[i], bit, self.stuck)


# ---------------------------------------------------------------------- device
@dataclass(frozen=True)
class DeviceLate(Perturbation):
    """The device flags LATE (no valid CMD since the previous sample) over the span."""

    start: int
    n: int

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        for i in _span(self.start, self.n, len(states)):
            st = states[i]
            states[i] = replace(st, flags=st.flags | StateFlags.LATE)


@dataclass(frozen=True)
class DeviceStale(Perturbation):
    """The device reports STALE (no valid CMD for T1: outputs held) over the span."""

    start: int
    n: int

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        for i in _span(self.start, self.n, len(states)):
            st = states[i]
            if st.state in (DeviceState.ARMED, DeviceState.STALE):
                states[i] = replace(st, state=DeviceState.STALE,
                                    flags=st.flags | StateFlags.STALE | StateFlags.LATE)


@dataclass(frozen=True)
class DeviceSafe(Perturbation):
    """The device latches SAFE (watchdog, or ESTOP) from the span's first sample.

    With ``rearm`` the host re-arms it after ``n`` samples (a hold mark) and it is ARMED
    again; otherwise it stays SAFE to the end.
    """

    start: int
    n: int
    estop: bool = False
    rearm: bool = False

    structural = True

    def on_states(self, states: list[State], ctx: _Ctx) -> None:
        pass

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        flags = StateFlags.LATCHED | (StateFlags.ESTOP if self.estop else StateFlags.WATCHDOG)
        total = sum(len(it.states) for it in items if isinstance(it, Batch))
        span = _span(self.start, self.n, total)
        if not span:
            return items
        first, end = span[0], (span[-1] + 1 if self.rearm else total)
        out: list[Item] = []
        k = 0
        for it in items:
            if not isinstance(it, Batch):
                out.append(it)
                continue
            if self.rearm and k <= end < k + len(it.states) and end > first:
                out.append(Mark(it.rx_ns - 1, HOLD))
            sts = []
            for st in it.states:
                if first <= k < end:
                    st = replace(st, state=DeviceState.SAFE, flags=flags, applied=LOCKED)
                sts.append(st)
                k += 1
            out.append(Batch(it.rx_ns, tuple(sts)))
        return out


# ---------------------------------------------------------------------- link
@dataclass(frozen=True)
class DropStates(Perturbation):
    """``n`` consecutive STATEs never arrive (lost on the link)."""

    start: int
    n: int

    structural = True

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        flat = _flatten(items)
        gone = set(_span(self.start, self.n, len(flat)))
        return _rebuild(items, _by_batch([f for i, f in enumerate(flat) if i not in gone]))


@dataclass(frozen=True)
class DuplicateState(Perturbation):
    """One STATE arrives twice in a row (the same frame read twice)."""

    index: int

    structural = True

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        flat = _flatten(items)
        if not flat:
            return items
        i = self.index % len(flat)
        flat.insert(i + 1, flat[i])
        return _rebuild(items, _by_batch(flat))


@dataclass(frozen=True)
class ReorderStates(Perturbation):
    """Two consecutive STATEs arrive in the wrong order."""

    index: int

    structural = True

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        flat = _flatten(items)
        if len(flat) < 2:
            return items
        i = self.index % (len(flat) - 1)
        (j0, p0, s0), (j1, p1, s1) = flat[i], flat[i + 1]
        flat[i], flat[i + 1] = (j0, p0, s1), (j1, p1, s0)
        return _rebuild(items, _by_batch(flat))


@dataclass(frozen=True)
class LateStates(Perturbation):
    """The host reads ``k + 1`` consecutive batches as one, at the last one's time (a stall)."""

    index: int
    k: int

    structural = True

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        idx = [j for j, it in enumerate(items) if isinstance(it, Batch)]
        if len(idx) < 2:
            return items
        a = self.index % len(idx)
        b = min(len(idx) - 1, a + max(1, abs(self.k)))
        merged: list[State] = []
        for j in idx[a:b + 1]:
            it = items[j]
            assert isinstance(it, Batch)
            merged.extend(it.states)
        last = items[idx[b]]
        assert isinstance(last, Batch)
        drop = set(idx[a:b])
        out: list[Item] = []
        for j, it in enumerate(items):
            if j in drop and isinstance(it, Batch):
                continue
            out.append(Batch(last.rx_ns, tuple(merged)) if j == idx[b] else it)
        return out


@dataclass(frozen=True)
class SeqJump(Perturbation):
    """The device's ``sample_seq`` jumps forward by ``k`` from one STATE on (wrapping)."""

    index: int
    k: int

    structural = True

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        flat = _flatten(items)
        if not flat:
            return items
        i = self.index % len(flat)
        k = abs(self.k) % (_SEQ_MOD // 2 - 1) or 1
        seg_end = len(flat)
        # only within the segment of that sample: a new HELLO restarts sample_seq anyway
        seg_of = _segment_of_items(items)
        seg = seg_of[flat[i][0]]
        for m in range(i, len(flat)):
            if seg_of[flat[m][0]] != seg:
                seg_end = m
                break
        for m in range(i, seg_end):
            j, p, st = flat[m]
            flat[m] = (j, p, replace(st, sample_seq=(st.sample_seq + k) % _SEQ_MOD))
        return _rebuild(items, _by_batch(flat))


def _segment_of_items(items: list[Item]) -> list[int]:
    seg = -1
    out = []
    for it in items:
        if isinstance(it, Mark) and it.kind == SEGMENT:
            seg += 1
        out.append(seg)
    return out


@dataclass(frozen=True)
class LinkLoss(Perturbation):
    """Nothing arrives for ``ms`` of host time from one batch on (the batches are lost)."""

    index: int
    ms: int

    structural = True

    def on_items(self, items: list[Item], ctx: _Ctx) -> list[Item]:
        idx = [j for j, it in enumerate(items) if isinstance(it, Batch)]
        if not idx:
            return items
        first = items[idx[self.index % len(idx)]]
        assert isinstance(first, Batch)
        t0, t1 = first.rx_ns, first.rx_ns + abs(self.ms) * 1_000_000
        return [it for it in items if not (isinstance(it, Batch) and t0 <= it.rx_ns < t1)]


PERTURBATIONS: tuple[type[Perturbation], ...] = (
    AdcNoise, AdcStuck, AdcSaturated, TiltChatter, StuckSwitch, FootContact,
    DeviceLate, DeviceStale, DeviceSafe,
    DropStates, DuplicateState, ReorderStates, LateStates, SeqJump, LinkLoss,
)


# ---------------------------------------------------------------------- windows and examples
_LAYOUTS: dict[int, tuple[Trace, list[int], list[tuple[int, Mark]]]] = {}


def _layout(trace: Trace) -> tuple[list[int], list[tuple[int, Mark]]]:
    """Positions of ``trace``'s batches, and its marks with their positions; remembered
    for the trace (by identity, the trace kept with them): every example of ``check``
    windows the same base trace."""
    hit = _LAYOUTS.get(id(trace))
    if hit is not None and hit[0] is trace:
        return hit[1], hit[2]
    items = trace.items
    bidx = [j for j, it in enumerate(items) if isinstance(it, Batch)]
    marks = [(j, it) for j, it in enumerate(items) if isinstance(it, Mark)]
    if len(_LAYOUTS) >= 8:
        _LAYOUTS.clear()
    _LAYOUTS[id(trace)] = (trace, bidx, marks)
    return bidx, marks


def window(trace: Trace, start: int, length: int) -> Trace:
    """Batches ``start .. start + length`` of ``trace`` (wrapped into range), as a session of
    its own: one segment starting just before the first batch, armed if the device had been,
    the operator's Stand carried in; the recorded link-loss and stop marks are dropped."""
    items = trace.items
    bidx, marks = _layout(trace)
    if not bidx:
        return trace
    s = start % len(bidx)
    e = min(len(bidx), s + max(1, length))
    j0, j1 = bidx[s], bidx[e - 1]
    session, held, standing = 1, False, False
    for j, it in marks:
        if j >= j0:
            break
        if it.kind == SEGMENT:
            session, held = it.session or 1, False
        elif it.kind == HOLD:
            held = True
        elif it.kind in (STAND, WALK):
            standing = it.kind == STAND
    first = items[j0]
    assert isinstance(first, Batch)
    t0 = max(0, first.rx_ns - 1)
    head: list[Item] = [Mark(t0, SEGMENT, session)]
    if held:
        head.append(Mark(t0, HOLD))
    if standing:
        head.append(Mark(t0, STAND))
    body = [it for it in items[j0:j1 + 1]
            if not (isinstance(it, Mark) and it.kind in (LINK_LOST, STOP))]
    return Trace(tuple(head + body), trace.config)


@dataclass(frozen=True)
class Perturbed:
    """One example: a window of the recorded trace and the perturbations applied to it."""

    start: int = 0
    length: int = 1 << 30
    perturbations: tuple[Perturbation, ...] = ()

    def build(self, base: Trace) -> Trace:
        tr = window(base, self.start, self.length)
        robot = tr.config.robot
        inp = robot.inputs
        ctx = _Ctx(tuple(getattr(inp, f) for f in inp.__dataclass_fields__),
                   tuple(leg.foot_di for leg in robot.legs))
        items = list(tr.items)
        for p in self.perturbations:
            if p.structural:
                items = p.on_items(items, ctx)
            else:
                flat = _flatten(items)
                states = [st for _, _, st in flat]
                p.on_states(states, ctx)
                items = _with_states(items, flat, states)
        return Trace(tuple(items), tr.config)

    def describe(self) -> str:
        ops = "; ".join(p.describe() for p in self.perturbations) or "none"
        return f"batches {self.start}..+{self.length}, perturbations: {ops}"
