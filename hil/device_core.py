"""The device side of the wire contract, sans-I/O: the Python virtual device's brain.

:class:`DeviceCore` implements ``firmware_proto/spec.md`` section 5 (state machine,
watchdog, counters) and 6 (sampling) against a :class:`~hil.plant.Plant`, in protocol
1.0 and 1.1 sessions (1.1: STATE_COMPACT, GET_STATE, COUNTERS_EXT).  It never reads a
clock: the shell passes device time ``now_us`` into :meth:`DeviceCore.feed` (bytes from
the host) and :meth:`DeviceCore.poll` (time passing), and both return the bytes the
device sends.  :meth:`DeviceCore.next_deadline_us` says when ``poll`` must be called
next for the timing to be exact.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_proto import SCHEMA_HASHES, Frame, FrameDecoder, encode
from firmware_proto.codec import MTU
from firmware_proto.fields import safe_valves
from firmware_proto.linkrate import COMPACT_MIN_RATE_HZ, FULL_EVERY, link_max_rate_hz
from firmware_proto.messages import (
    LOCKED,
    N_VALVES,
    PROTO_MAJOR,
    PROTO_MINOR,
    Ack,
    Arm,
    Caps,
    Cmd,
    Config,
    Counters,
    CountersExt,
    DeviceState,
    Disarm,
    Error,
    ErrorCode,
    Estop,
    GetCounters,
    GetState,
    Hello,
    Message,
    MsgType,
    Ping,
    Pong,
    ResetCause,
    State,
    StateCompact,
    StateFlags,
    Valve,
    ValveMode,
)
from hil.plant import Plant

FW_VERSION = (0, 2, 0)
MAX_RATE_HZ = 500
U32 = 0xFFFFFFFF


def seq_newer(a: int, b: int) -> bool:
    """RFC 1982 serial-number comparison on u16: is ``a`` newer than ``b``?"""
    return 0 < ((a - b) & 0xFFFF) < 0x8000


def validate_config(cfg: Config, max_rate_hz: int = MAX_RATE_HZ) -> str | None:
    """The spec's CONFIG ranges; returns the complaint, or None if the config is valid.

    ``max_rate_hz`` is the session's limit (CAPS): the complaint names it."""
    if not 1 <= cfg.rate_hz <= max_rate_hz:
        return f"rate_hz {cfg.rate_hz} outside 1..{max_rate_hz} (CAPS max_rate_hz)"
    if cfg.t1_stale_ms < 1:
        return "t1_stale_ms must be >= 1"
    if not cfg.t1_stale_ms < cfg.t2_watchdog_ms <= 10000:
        return f"t2_watchdog_ms {cfg.t2_watchdog_ms} must be in t1+1..10000"
    if not 1 <= cfg.pwm_period_ms <= 1000:
        return f"pwm_period_ms {cfg.pwm_period_ms} outside 1..1000"
    if cfg.debounce_ms > 50:
        return f"debounce_ms {cfg.debounce_ms} outside 0..50"
    return None


@dataclass
class _Counters:
    """COUNTERS as mutable ints; built by keyword, so a name that drifts from
    :class:`Counters` fails at once."""

    frames_rx: int = 0
    frames_tx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    seq_gaps: int = 0
    late_cmds: int = 0
    wdt_trips: int = 0
    rx_overflows: int = 0
    rejected_cmds: int = 0
    worst_loop_us: int = 0
    tx_dropped: int = 0

    def message(self, minor: int) -> Counters:
        """COUNTERS (a 1.0 session) or COUNTERS_EXT (1.1)."""
        values = {k: min(v, U32) for k, v in vars(self).items()}
        if minor >= 1:
            return CountersExt(**values)
        del values["tx_dropped"]
        return Counters(**values)


class DeviceCore:
    """The virtual device's state machine, clocked by the caller.

    Parameters
    ----------
    plant
        What stands behind the A/D, digital inputs and coils.
    boot_count, reset_cause
        Reported in CAPS; :meth:`reset` increments the boot count.
    max_rate_hz
        The device's own rate limit (a pipe or pty has no baud rate: this is all there
        is; a 1 kHz host benchmark configures 1000 or more).
    baud
        If given, the line rate (bits/s) whose link budget also limits the rate, as on a
        real UART (:func:`firmware_proto.linkrate.link_max_rate_hz`).
    """

    def __init__(
        self,
        plant: Plant,
        *,
        boot_count: int = 1,
        reset_cause: ResetCause = ResetCause.POWER_ON,
        max_rate_hz: int = MAX_RATE_HZ,
        baud: int | None = None,
    ) -> None:
        if not 1 <= max_rate_hz <= 0xFFFF:
            raise ValueError(f"max_rate_hz must be 1..65535, got {max_rate_hz}")
        self.plant = plant
        self.max_rate_hz = max_rate_hz
        self.baud = baud
        self.boot_count = boot_count
        self._boot(reset_cause, 0)

    def rate_limit_hz(self, minor: int) -> int:
        """CAPS ``max_rate_hz`` of a 1.``minor`` session on this device."""
        if self.baud is None:
            return self.max_rate_hz
        return link_max_rate_hz(self.baud, minor, self.max_rate_hz)

    # ------------------------------------------------------------------ lifecycle
    def _boot(self, cause: ResetCause, now_us: int) -> None:
        self.reset_cause = cause
        self.decoder = FrameDecoder()
        self.counters = _Counters()
        self.state = DeviceState.SAFE
        self.session = 0
        self.minor = 0  # protocol minor of the session
        self.latched = False
        self.flag_estop = False
        self.flag_wdt = False
        self.config = Config()
        self.outputs: tuple[Valve, ...] = self._safe_outputs()
        self.tx_seq = 0
        self.sample_seq = 0
        self.next_sample_us = now_us
        self.last_cmd_seq: int | None = None
        self.last_valid_us = now_us
        self.cmd_seq = 0
        self.cmd_t_us = 0
        self.cmd_since_sample = False
        self.applied_since_state = False
        self.sampled_once = False
        self.outputs_from_cmd = False  # the outputs are a CMD's (not the safe outputs)
        self.want_full = False  # 1.1: send the next sample as a full STATE
        self.now_us = now_us
        self._drive_plant(now_us)

    def reset(self, now_us: int, cause: ResetCause = ResetCause.EXTERNAL) -> None:
        """A hardware reset: everything volatile is lost, the boot count goes up."""
        self._advance_plant(now_us)  # the plant ran under the old outputs until the reset
        self.boot_count += 1
        self._boot(cause, now_us)

    # ------------------------------------------------------------------ outputs
    def _safe_outputs(self) -> tuple[Valve, ...]:
        self.outputs_from_cmd = False
        return safe_valves(self.config.safe_modes)

    def _go_safe(self, latched: bool) -> None:
        self.outputs = self._safe_outputs()
        self.state = DeviceState.SAFE if (latched or self.session == 0) else (
            DeviceState.CONFIGURED
        )
        self.latched = latched

    def _drive_plant(self, t_us: int) -> None:
        """The outputs changed at ``t_us``: integrate up to then under the old drive, then
        hand the plant the new drive (a zero-length advance), in force from ``t_us`` on."""
        if hasattr(self, "_drive"):
            self._advance_plant(t_us)
        drive = []
        for v in self.outputs:
            d = v.duty / 100.0
            drive.append(d if v.mode == ValveMode.EXTEND else -d if v.mode == ValveMode.CONTRACT
                         else 0.0)
        self._drive = tuple(drive)
        self.plant.advance(max(self.now_us, t_us), self._drive)

    # ------------------------------------------------------------------ I/O
    def _send(self, msg: Message) -> bytes:
        frame = encode(msg, self.session, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        self.counters.frames_tx += 1
        return frame

    def feed(self, data: bytes, now_us: int) -> bytes:
        """Bytes from the host, received at device time ``now_us``; returns the replies."""
        out = bytearray(self.poll(now_us))
        before = self.decoder.counters
        crc0, drop0 = before.crc_errors, before.dropped - before.crc_errors
        gaps0 = before.seq_gaps
        frames = self.decoder.feed(data)
        c = self.decoder.counters
        self.counters.crc_errors += c.crc_errors - crc0
        self.counters.framing_errors += (c.dropped - c.crc_errors) - drop0
        self.counters.seq_gaps += c.seq_gaps - gaps0
        for frame in frames:
            self.counters.frames_rx += 1
            out += self._handle(frame, now_us)
        return bytes(out)

    def _handle(self, frame: Frame, now: int) -> bytes:
        msg = frame.msg
        if msg.TYPE >= 0x80:
            self.counters.framing_errors += 1  # a device-to-host type sent to the device
            return b""
        if isinstance(msg, Hello):
            return self._hello(frame, msg, now)
        if isinstance(msg, Ping):
            return self._send(Pong(msg.host_t_us, now, now))
        if isinstance(msg, Estop):
            self.flag_estop = True
            self._go_safe(latched=True)
            self._drive_plant(now)
            return self._send(Ack(int(MsgType.ESTOP), frame.seq, 0))
        if self.session == 0:
            if isinstance(msg, Cmd):
                self.counters.rejected_cmds += 1
            return self._send(Error(ErrorCode.NO_SESSION, int(msg.TYPE),
                                    "no session: send HELLO first"))
        if frame.session != self.session:
            if isinstance(msg, Cmd):
                self.counters.rejected_cmds += 1
            return b""
        if isinstance(msg, Cmd):
            self._cmd(frame, msg, now)
            return b""
        if isinstance(msg, Config):
            return self._config(frame, msg)
        if isinstance(msg, Arm):
            if self.state in (DeviceState.CONFIGURED, DeviceState.SAFE):
                self.state = DeviceState.ARMED
                self.latched = self.flag_estop = self.flag_wdt = False
                self.last_valid_us = now
                self.last_cmd_seq = None
                self.cmd_since_sample = True  # the first sample after ARM is not late
            return self._send(Ack(int(MsgType.ARM), frame.seq, 0))
        if isinstance(msg, Disarm):
            # latched SAFE is left only by ARM or a HELLO: DISARM there changes nothing,
            # so the fault (LATCHED and ESTOP/WATCHDOG) stays visible (spec.md 5)
            if self.state != DeviceState.SAFE:
                self._go_safe(latched=False)
                self.state = DeviceState.CONFIGURED
                self._drive_plant(now)
            return self._send(Ack(int(MsgType.DISARM), frame.seq, 0))
        if isinstance(msg, GetCounters):
            return self._send(self.counters.message(self.minor))
        if isinstance(msg, GetState):
            if self.minor < 1:  # not a message of 1.0: dropped as a 1.0 device would
                self.counters.framing_errors += 1
            else:
                self.want_full = True
        return b""

    def _hello(self, frame: Frame, msg: Hello, now: int) -> bytes:
        self.outputs = self._safe_outputs()
        self._drive_plant(now)
        refuse: tuple[ErrorCode, str] | None = None
        want = SCHEMA_HASHES.get(msg.proto_minor)
        speaks = f"device speaks {PROTO_MAJOR}.0 and {PROTO_MAJOR}.{PROTO_MINOR}"
        if msg.proto_major != PROTO_MAJOR:
            refuse = (ErrorCode.VERSION_MISMATCH,
                      f"protocol major {msg.proto_major} not supported; {speaks}")
        elif want is None:
            refuse = (ErrorCode.VERSION_MISMATCH,
                      f"protocol {msg.proto_major}.{msg.proto_minor} not supported; {speaks}")
        elif msg.schema_hash != want:
            refuse = (ErrorCode.SCHEMA_MISMATCH,
                      f"schema 0x{msg.schema_hash:08X} differs from device "
                      f"{PROTO_MAJOR}.{msg.proto_minor} 0x{want:08X}")
        elif msg.session == 0 or frame.session != msg.session:
            refuse = (ErrorCode.BAD_VALUE, "requested session must be 1..65535 (header too)")
        if refuse is not None:
            self.session = 0
            self.state = DeviceState.SAFE
            self.latched = False
            return self._send(Error(refuse[0], int(MsgType.HELLO), refuse[1]))
        self.session = msg.session
        self.minor = msg.proto_minor
        self.want_full = False
        self.config = Config()
        self.outputs = self._safe_outputs()
        self.state = DeviceState.CONFIGURED
        self.latched = self.flag_estop = self.flag_wdt = False
        self.sample_seq = 0
        self.sampled_once = False
        self.next_sample_us = now + self._period_us()
        self.last_cmd_seq = None
        self.cmd_seq = 0
        self.cmd_t_us = 0
        self.decoder.reset()
        fw = FW_VERSION
        return self._send(Caps(PROTO_MAJOR, self.minor, fw[0], fw[1], fw[2],
                               int(self.reset_cause), N_VALVES, 16, 12, 10,
                               self.rate_limit_hz(self.minor), MTU, SCHEMA_HASHES[self.minor],
                               self.boot_count & U32))

    def _config(self, frame: Frame, msg: Config) -> bytes:
        if self.state not in (DeviceState.CONFIGURED, DeviceState.SAFE):
            return self._send(Error(ErrorCode.BAD_STATE, int(MsgType.CONFIG),
                                    f"CONFIG refused in {self.state.name}: DISARM first"))
        problem = validate_config(msg, self.rate_limit_hz(self.minor))
        if problem is not None:
            return self._send(Error(ErrorCode.BAD_CONFIG, int(MsgType.CONFIG), problem))
        self.config = msg
        self.outputs = self._safe_outputs()
        self.want_full = True  # 1.1: the first sample after a CONFIG is sent in full
        return self._send(Ack(int(MsgType.CONFIG), frame.seq, 0))

    def _cmd(self, frame: Frame, msg: Cmd, now: int) -> None:
        if self.state not in (DeviceState.ARMED, DeviceState.STALE) or (
            self.last_cmd_seq is not None and not seq_newer(frame.seq, self.last_cmd_seq)
        ):
            self.counters.rejected_cmds += 1
            return
        self.last_cmd_seq = frame.seq
        self.outputs = msg.valves
        self.outputs_from_cmd = True
        self.cmd_seq = frame.seq
        self.cmd_t_us = now
        self.last_valid_us = now
        self.cmd_since_sample = True
        self.applied_since_state = True
        self.state = DeviceState.ARMED
        self._drive_plant(now)

    # ------------------------------------------------------------------ time
    def _period_us(self) -> int:
        return 1_000_000 // self.config.rate_hz

    def next_deadline_us(self) -> int:
        """Device time of the next event (a sample, or a watchdog expiry)."""
        t = self.next_sample_us if self.session else self.now_us + 1_000_000
        if self.state == DeviceState.ARMED:
            t = min(t, self.last_valid_us + self.config.t1_stale_ms * 1000)
        elif self.state == DeviceState.STALE:
            t = min(t, self.last_valid_us + self.config.t2_watchdog_ms * 1000)
        return t

    def poll(self, now_us: int) -> bytes:
        """Let device time pass up to ``now_us``: watchdog, then any samples that are due."""
        out = bytearray()
        while True:
            event = self.next_deadline_us()
            if event > now_us:
                break
            self._advance_plant(event)
            self._watchdog(event)
            if self.session and event >= self.next_sample_us:
                out += self._sample(self.next_sample_us)
                self.next_sample_us += self._period_us()
        self._advance_plant(now_us)
        self._watchdog(now_us)
        return bytes(out)

    def _advance_plant(self, t_us: int) -> None:
        if t_us > self.now_us:
            self.plant.advance(t_us, self._drive)
            self.now_us = t_us

    def _watchdog(self, now: int) -> None:
        age = now - self.last_valid_us
        if self.state == DeviceState.ARMED and age >= self.config.t1_stale_ms * 1000:
            self.state = DeviceState.STALE
        if self.state == DeviceState.STALE and age >= self.config.t2_watchdog_ms * 1000:
            self.flag_wdt = True
            self.counters.wdt_trips += 1
            self._go_safe(latched=True)
            self._drive_plant(now)

    def _sample(self, t_us: int) -> bytes:
        adc, di = self.plant.sense()
        flags = StateFlags.NONE
        armed = self.state in (DeviceState.ARMED, DeviceState.STALE)
        if armed and self.sampled_once and not self.cmd_since_sample:
            flags |= StateFlags.LATE
            self.counters.late_cmds += 1
        if self.state == DeviceState.STALE:
            flags |= StateFlags.STALE
        if self.latched:
            flags |= StateFlags.LATCHED
        if self.flag_estop:
            flags |= StateFlags.ESTOP
        if self.flag_wdt:
            flags |= StateFlags.WATCHDOG
        if self.applied_since_state:
            flags |= StateFlags.CMD_APPLIED
        self.cmd_since_sample = False
        self.applied_since_state = False
        self.sampled_once = armed
        seq = self.sample_seq & U32
        msg = State(t_us, seq, adc, di, self.cmd_seq, self.cmd_t_us,
                    self.outputs if self.outputs else LOCKED, self.state, flags)
        self.sample_seq += 1
        if self.minor >= 1 and not (self.want_full or seq % FULL_EVERY == 0
                                    or self.config.rate_hz < COMPACT_MIN_RATE_HZ):
            return self._send(StateCompact.of(msg, safe_outputs=not self.outputs_from_cmd))
        self.want_full = False
        return self._send(msg)
