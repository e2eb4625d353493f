"""A session's recorded inputs as a *trace*: what the runner's decision logic was fed, in order.

A :class:`Trace` is the sequence the real-time loop (:mod:`gateway.runner`) handed its
sans-I/O core (:class:`~gateway.loop_core.LoopCore`): batches of STATE frames with the
host time they were read at, and the marks between them — a segment starting
(``LoopCore.new_segment`` at the exact recorded ns), the device (re-)armed
(``LoopCore.hold``), the operator's Stand and Walk, link loss and the stop.  With the
configuration the session was recorded with (:class:`RunConfig`) it is everything a
re-run needs; :mod:`replay.engine` runs one, :mod:`replay.perturb` derives perturbed ones.

:func:`trace_from_session` rebuilds it from ``/state`` and ``/events``:

- all STATEs of one loop batch share one log time (the host receive time);
- STATEs that streamed while a request waited for its answer are recorded too (unanswered)
  but were never a batch: they are the ones recorded after a segment start, an operator's
  arm or a device's SAFE, up to the ``armed`` event that follows, and those after ``stop``;
- ``fourphase sim`` sessions have no events: every STATE is its own batch, armed from the
  start.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from firmware_proto.messages import DeviceState, State, StateFlags, Valve, ValveMode
from gateway.exceptions import GatewayError
from gateway.loop_core import LoopPolicy
from gateway.robot import RobotDescription, load_robot, parse_robot
from replay.exceptions import SessionContentError, SessionFileError
from replay.reader import Session

__all__ = ["Batch", "Mark", "RecordedBatch", "RunConfig", "Trace", "config_from_session",
           "state_from_json", "trace_from_session"]

SEGMENT, HOLD, STAND, WALK, LINK_LOST, STOP, LEARN, JOG, RELEASE = (
    "segment", "hold", "stand", "walk", "link_lost", "stop", "learn", "jog", "release")
MARK_KINDS = (SEGMENT, HOLD, STAND, WALK, LINK_LOST, STOP, LEARN, JOG, RELEASE)


def _request(kind: str, data: dict[str, Any]) -> str | None:
    """The operator's request an event records: ``operator`` events (the runner's request
    queue) and ``key`` events (the console's keys) carry the same actions."""
    if kind == "operator":
        r = data.get("request")
    elif kind == "key":
        r = data.get("action")
    else:
        return None
    return r if isinstance(r, str) else None


@dataclass(frozen=True, slots=True)
class Batch:
    """One batch of STATE frames the loop read at host time ``rx_ns``."""

    rx_ns: int
    states: tuple[State, ...]


@dataclass(frozen=True, slots=True)
class Mark:
    """Something the loop core was told between batches (see the module docstring)."""

    t_ns: int
    kind: str
    session: int = 0  #: for a segment mark: the session id of that connection
    timeout: bool = False  #: for a link-loss mark: declared for want of STATEs (not a port error)
    jog: tuple[int, str, int] | None = None  #: for a jog mark: channel, mode, duty


Item = Batch | Mark


@dataclass(frozen=True)
class RunConfig:
    """How the recorded controller and loop were configured."""

    robot: RobotDescription
    robot_text: str | None = None  #: the robot description as recorded (TOML), if it was
    wci_ms: int | None = None
    learn: bool | None = None
    seed: int | None = None
    policy: LoopPolicy = field(default_factory=LoopPolicy)
    notes: tuple[str, ...] = ()  #: what had to be assumed (a missing record)
    program: str = "walk"  #: ``walk`` (the controller) or ``io`` (the operator's jog)


@dataclass(frozen=True)
class Trace:
    """Batches and marks in the order the loop saw them, and the configuration."""

    items: tuple[Item, ...]
    config: RunConfig

    @property
    def batches(self) -> list[Batch]:
        return [it for it in self.items if isinstance(it, Batch)]

    @property
    def n_states(self) -> int:
        return sum(len(it.states) for it in self.items if isinstance(it, Batch))

    def duration_s(self) -> float:
        times = [it.rx_ns for it in self.items if isinstance(it, Batch)]
        return (times[-1] - times[0]) / 1e9 if len(times) > 1 else 0.0


@dataclass
class RecordedBatch:
    """What the recording says the loop did with one batch (for the faithful replay)."""

    index: int  #: position among the trace's batches
    first_state: int  #: index of its first STATE in ``/state``
    answered: int | None  #: index within the batch of the answered STATE
    events: list[str] = field(default_factory=list)  #: kinds recorded at its log time


# ---------------------------------------------------------------------- JSON -> State
_VALVE: dict[str, tuple[Valve, ...]] = {
    m.name: tuple(Valve(m, d) for d in range(101)) for m in ValveMode}
_STATES = {s.name: s for s in DeviceState}
_FLAGS = tuple(StateFlags(i) for i in range(256))


def state_from_json(d: dict[str, Any]) -> State:
    """The :class:`~firmware_proto.messages.State` a ``/state`` record was made from.

    Raises
    ------
    KeyError, TypeError, ValueError, IndexError
        A field is missing or has a value no STATE can have.
    """
    table = _VALVE
    applied = tuple([table[v["mode"]][v["duty"]] for v in d["applied"]])
    adc = tuple(d["adc"])
    if len(adc) != 16 or len(applied) != 16:
        raise ValueError(f"{len(adc)} A/D values and {len(applied)} valves, expected 16 each")
    flags = d["flags"]
    return State(d["t_us"], d["sample_seq"], adc, d["di"], d["cmd_seq"], d["cmd_t_us"],
                 applied, _STATES[d["state"]], _FLAGS[flags] if 0 <= flags < 256
                 else StateFlags(flags))


_APPLIED_AT = b',"applied":['
_STATE_AT = b'],"state":"'
_APPLIED_CACHE: dict[bytes, tuple[Valve, ...]] = {}


_N = rb"(0|[1-9][0-9]*)"  # a JSON integer that is not negative, exactly as JSON reads it
#: The runner's encoding of a ``/state`` record (``JsonEncoder.state``), field for field.
#: Only text of exactly this form matches, and for it the groups are what ``json.loads``
#: would give (the same key order, no space, no duplicate key, integers as JSON writes
#: them); every other text takes the JSON path.
_STATE_RE = re.compile(
    rb'\{"t_us":' + _N + rb',"sample_seq":' + _N + rb',"adc":\[((?:0|[1-9][0-9]*)'
    rb'(?:,(?:0|[1-9][0-9]*)){15})\],"di":' + _N + rb',"cmd_seq":' + _N + rb',"cmd_t_us":'
    + _N + rb',"applied":(\[[^\]]*\]),"state":"([A-Z]+)","flags":' + _N
    + rb',"answered":(true|false)(?:,"segment":-?(?:0|[1-9][0-9]*))?\}')


def _state_fast(data: bytes) -> tuple[State, bool] | None:
    """:func:`state_from_bytes` of a record in the runner's exact encoding, or ``None``."""
    m = _STATE_RE.fullmatch(data)
    if m is None:
        return None
    t_us, seq, adc, di, cmd_seq, cmd_t, text, name, flags, answered = m.groups()
    applied = _APPLIED_CACHE.get(text)
    st = _STATES.get(name.decode())
    f = int(flags)
    if applied is None or st is None or f >= 256:
        return None
    return (State(int(t_us), int(seq), tuple(map(int, adc.decode().split(","))), int(di),
                  int(cmd_seq), int(cmd_t), applied, st, _FLAGS[f]), answered == b"true")


def state_from_bytes(data: bytes) -> tuple[State, Any]:
    """A ``/state`` record's State and ``answered`` flag, from its recorded bytes.

    The runner's encoder writes the valve block the same way every time and it repeats
    from sample to sample, so it is parsed once per distinct text; a record in the
    encoder's exact form is read by :data:`_STATE_RE`, others by JSON.
    Anything else falls back to :func:`state_from_json` (and raises as it does).
    """
    fast = _state_fast(data)
    if fast is not None:
        return fast
    i = data.find(_APPLIED_AT)
    j = data.find(_STATE_AT, i) if i > 0 else -1
    if j < 0:
        d = json.loads(data)
        return state_from_json(d), d.get("answered", True) if isinstance(d, dict) else None
    text = data[i + 11:j + 1]
    applied = _APPLIED_CACHE.get(text)
    if applied is None:
        table = _VALVE
        applied = tuple([table[v["mode"]][v["duty"]] for v in json.loads(text)])
        if len(applied) != 16:
            raise ValueError(f"{len(applied)} valves, expected 16")
        if len(_APPLIED_CACHE) > 4096:
            _APPLIED_CACHE.clear()
        _APPLIED_CACHE[text] = applied
    d = json.loads(data[:i] + data[j + 1:])
    adc = tuple(d["adc"])
    if len(adc) != 16:
        raise ValueError(f"{len(adc)} A/D values, expected 16")
    flags = d["flags"]
    st = State(d["t_us"], d["sample_seq"], adc, d["di"], d["cmd_seq"], d["cmd_t_us"],
               applied, _STATES[d["state"]], _FLAGS[flags] if 0 <= flags < 256
               else StateFlags(flags))
    return st, d.get("answered", True)


def _loads_or_none(data: bytes) -> Any:
    try:
        return json.loads(data)
    except ValueError:
        return None


def _bad_state(session: Session, i: int, d: Any, exc: Exception) -> SessionContentError:
    if isinstance(exc, KeyError):
        what = f"lacks the field {exc.args[0]!r}" if isinstance(d, dict) else "is not an object"
    else:
        what = f"has a value no STATE can have ({type(exc).__name__}: {exc})"
    return SessionContentError(
        f"{session.path}: /state message {i} {what}; the {i} /state messages before it "
        f"(of {session.count('/state')}) are usable", "/state", i, i)


# ---------------------------------------------------------------------- configuration
def config_from_session(session: Session) -> RunConfig:
    """The controller and loop configuration the session was recorded with."""
    notes: list[str] = []
    robot_meta = session.metadata.get("robot", {})
    text: str | None = None
    try:
        if isinstance(robot_meta.get("description"), str):
            text = robot_meta["description"]
            robot = parse_robot(tomllib.loads(text))
        elif "robot" in robot_meta:
            robot = parse_robot(robot_meta)
        elif "robot.toml" in session.attachments:
            text = session.attachments["robot.toml"].decode("utf-8")
            robot = parse_robot(tomllib.loads(text))
        else:
            robot = load_robot()
            notes.append("no robot description recorded: the packaged one is assumed")
    except (tomllib.TOMLDecodeError, GatewayError, UnicodeDecodeError) as exc:
        raise SessionFileError(f"{session.path}: the recorded robot description is unusable: "
                               f"{exc}") from exc
    run = session.metadata.get("run") or session.metadata.get("sim") or {}
    if not run:
        notes.append("no run options recorded: the robot's WCI and learner settings assumed")
    runner = session.metadata.get("runner", {})
    device = session.metadata.get("device_config", {})
    try:
        policy = LoopPolicy(
            miss_window=int(runner.get("miss_window", 50)),
            miss_budget=int(runner.get("miss_budget", 10)),
            link_loss_s=float(runner.get("link_loss_s", 0.5)),
            rate_hz=int(device.get("rate_hz", robot.tick_hz)))
    except (TypeError, ValueError) as exc:
        raise SessionFileError(f"{session.path}: the recorded loop settings are unusable: "
                               f"{exc}") from exc

    def opt(name: str) -> Any:
        v = run.get(name)
        return v if isinstance(v, int | bool) and not (name == "learn" and not v) else None

    program = run.get("program", "walk")
    return RunConfig(robot, text, opt("wci_ms"), True if run.get("learn") else None,
                     opt("seed"), policy, tuple(notes),
                     program if program in ("walk", "io") else "walk")


# ---------------------------------------------------------------------- the trace
def _events(session: Session) -> list[tuple[int, str, dict[str, Any]]]:
    out = []
    for t, e in session.events():
        kind = e.get("kind")
        data = e.get("data")
        out.append((t, kind if isinstance(kind, str) else "note",
                    data if isinstance(data, dict) else {}))
    return out


def _side_windows(events: list[tuple[int, str, dict[str, Any]]]) -> list[tuple[int, int]]:
    """Log-time windows ``(after, upto]`` whose STATEs were recorded outside the loop."""
    windows = []
    trigger: int | None = None
    for t, kind, data in events:
        if kind in ("segment", "device_safe") or _request(kind, data) in ("arm", "rearm"):
            trigger = t
        elif kind == "armed" and trigger is not None:
            windows.append((trigger, t))
            trigger = None
    return windows


def trace_from_session(session: Session, config: RunConfig | None = None, *,
                       keep_after_stop: bool = False) -> tuple[Trace, list[RecordedBatch]]:
    """The session's trace and, per batch, what the recording says the loop did with it.

    A session written by ``fourphase check`` (metadata ``check``) has no STATEs recorded
    outside the loop; with ``keep_after_stop`` the batches after its ``stop`` event (the
    inputs the stopped run did not get to) are kept, and so is the whole trace as drawn.

    Raises
    ------
    SessionContentError
        A ``/state`` or ``/events`` message is not valid JSON or lacks a field.
    """
    cfg = config or config_from_session(session)
    events = _events(session)
    written = "check" in session.metadata
    windows = [] if written else _side_windows(events)
    stop_t = min((t for t, k, _ in events if k == "stop"), default=None)
    if keep_after_stop:
        stop_t = None
        events = [(t, k, d) for t, k, d in events if not (written and d.get("by") == "check")]
    marks: list[Mark] = []
    texts = {t: e.get("text", "") for t, e in session.events()}
    for t, kind, data in events:
        if kind == "segment":
            sid = data.get("session")
            marks.append(Mark(t, SEGMENT, sid if isinstance(sid, int) else 0))
        elif kind == "armed":
            marks.append(Mark(t, HOLD))
        elif _request(kind, data) in ("stand", "walk"):
            marks.append(Mark(t, STAND if _request(kind, data) == "stand" else WALK))
        elif _request(kind, data) == "learn":
            marks.append(Mark(t, LEARN))
        elif _request(kind, data) == "jog":
            try:
                jog = (int(data["channel"]), str(data["mode"]), int(data["duty"]))
            except (KeyError, TypeError, ValueError):
                continue
            marks.append(Mark(t, JOG, jog=jog))
        elif _request(kind, data) == "release":
            marks.append(Mark(t, RELEASE))
        elif kind == "link_lost":
            text = texts.get(t, "")
            marks.append(Mark(t, LINK_LOST, timeout=isinstance(text, str)
                              and "no STATE for" in text))
        elif kind == "stop":
            marks.append(Mark(t, STOP))
    at_events: dict[int, list[str]] = {}
    for t, kind, _ in events:
        if kind in ("degraded", "resumed", "device_safe"):
            at_events.setdefault(t, []).append(kind)

    records = session.raw.get("/state", [])
    batches: list[tuple[Batch, RecordedBatch]] = []
    wi = 0
    cur_t: int | None = None
    cur: list[State] = []
    answered: int | None = None
    first = 0

    def close() -> None:
        if cur_t is not None and cur:
            rb = RecordedBatch(len(batches), first, answered, at_events.get(cur_t, []))
            batches.append((Batch(cur_t, tuple(cur)), rb))

    sim = "sim" in session.metadata and not events
    for i, (t, blob) in enumerate(records):
        try:
            st, ans = state_from_bytes(blob)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            d = _loads_or_none(blob)
            if d is None:
                raise SessionContentError(
                    f"{session.path}: /state message {i} (log time {t / 1e9:.3f} s) is not "
                    f"valid JSON; the {i} /state messages before it are usable",
                    "/state", i, i) from None
            raise _bad_state(session, i, d, exc) from None
        if stop_t is not None and t >= stop_t:
            continue
        while wi < len(windows) and t > windows[wi][1]:
            wi += 1
        if wi < len(windows) and windows[wi][0] < t <= windows[wi][1]:
            continue
        if t != cur_t or sim:
            close()
            cur_t, cur, answered, first = t, [], None, i
        if ans is True:
            answered = len(cur)
        cur.append(st)
    close()

    items: list[Item] = []
    if not any(m.kind == SEGMENT for m in marks):
        # no segment recorded (``fourphase sim``, or /events lost): one, armed from the start
        t0 = max(0, batches[0][0].rx_ns - 1) if batches else 0
        marks = [Mark(t0, SEGMENT, 1), Mark(t0, HOLD), *marks]
    mi = 0
    marks.sort(key=lambda m: m.t_ns)
    for b, _ in batches:
        while mi < len(marks) and marks[mi].t_ns <= b.rx_ns:
            items.append(marks[mi])
            mi += 1
        items.append(b)
    items.extend(marks[mi:])
    return Trace(tuple(items), cfg), [rb for _, rb in batches]


def iter_segments(trace: Trace) -> Iterator[tuple[int, list[Item]]]:
    """The trace's items grouped by segment (items before the first segment mark: -1)."""
    seg = -1
    cur: list[Item] = []
    for it in trace.items:
        if isinstance(it, Mark) and it.kind == SEGMENT:
            if cur:
                yield seg, cur
            seg += 1
            cur = [it]
        else:
            cur.append(it)
    if cur:
        yield seg, cur
