"""JSON Schemas and JSON forms of what a session records (one MCAP channel per topic).

The recorded JSON is plottable in Foxglove as it is: every channel has a real JSON Schema
(so Foxglove lists the fields), and the raw link bytes are recorded beside it
(``/link/rx``, ``/link/tx``) so nothing is lost even if a JSON form changes.

The ``*_json`` functions give the dict form (for tests, replay and ``fourphase sim``); the
``*_bytes`` functions give the same JSON already encoded, built for the real-time loop:
fixed-shape records are formatted directly and the parts that repeat (valve outputs, each
leg's observation) are encoded once and reused.  Both forms decode to equal values.
"""

from __future__ import annotations

import json
from dataclasses import fields
from typing import Any

from firmware_proto.messages import Cmd, Counters, State, Valve, ValveMode

_INT = {"type": "integer"}
_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    return {"anyOf": [schema, {"type": "null"}]}


_VALVES = {
    "type": "array",
    "items": {
        "type": "object",
        "properties": {"mode": {"type": "string", "enum": ["LOCK", "EXTEND", "CONTRACT"]},
                       "duty": {"type": "integer", "minimum": 0, "maximum": 100}},
        "required": ["mode", "duty"],
    },
    "minItems": 16,
    "maxItems": 16,
}

_LEG_OBSERVATION = {
    "type": "object",
    "properties": {
        "leg": {"type": "string", "enum": ["LF", "RF", "LB", "RB"]},
        "behaviour": {**_STR, "description": "active behaviour ('' if none)"},
        "behaviour_id": {**_INT, "description": "its one-bit ID: Stand 1 ... Protect 32"},
        "phase": {"type": "integer", "minimum": 0, "maximum": 3},
        "code": {"type": "integer", "minimum": 0, "maximum": 8,
                 "description": "thesis table 6.1 code"},
        "fired": {**_INT, "description": "bitmask of behaviours whose trigger held"},
        "stage": _STR,
        "stage_index": _INT,
    },
    "required": ["leg", "behaviour", "behaviour_id", "phase", "code", "fired", "stage",
                 "stage_index"],
}

#: The fields of ``/summary`` (``gateway.runner.RunSummary.to_dict``).
SUMMARY_PROPERTIES: dict[str, Any] = {
    "url": _STR, "stop_reason": _STR, "outcome": _STR, "exit_code": _INT, "wall_s": _NUM,
    "samples": _INT, "answered": _INT, "skipped": _INT, "lost": _INT, "late": _INT,
    "degraded": _INT, "standing": _INT, "stale": _INT, "segments": _INT, "reconnects": _INT,
    "link_lost_s": _NUM, "foreign_frames": _INT,
    "latency_us_p50": _nullable(_NUM), "latency_us_p99": _nullable(_NUM),
    "step_us_p50": _nullable(_NUM), "step_us_p99": _nullable(_NUM),
    "host_us_p50": _nullable(_NUM), "host_us_p99": _nullable(_NUM),
    "record_us_p50": _nullable(_NUM), "record_us_p99": _nullable(_NUM),
    "device_counters": {"type": "object", "additionalProperties": _INT},
    "decoder_dropped": _INT, "compact_expanded": _INT, "compact_dropped": _INT,
    "caps": {"type": "object"},
    "log": _nullable(_STR),
    "recorder_failure": _nullable(_STR),
    "safe_stop": _STR,
    "last_observation": _nullable({"type": "object"}),
    "realtime": _nullable({"type": "object"}),
    "estop_latency_us": _nullable(_NUM),
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "fourphase.State": {
        "title": "fourphase.State",
        "description": "One STATE frame from the device (firmware_proto/spec.md 4)",
        "type": "object",
        "properties": {
            "t_us": {**_INT, "description": "device time at sampling, µs since boot"},
            "sample_seq": _INT,
            "adc": {"type": "array", "items": _INT, "minItems": 16, "maxItems": 16},
            "di": {**_INT, "description": "12 debounced digital inputs, bit k = input k"},
            "cmd_seq": _INT, "cmd_t_us": _INT, "applied": _VALVES,
            "state": {"type": "string", "enum": ["SAFE", "CONFIGURED", "ARMED", "STALE"]},
            "flags": _INT,
            "answered": {**_BOOL,
                         "description": "the host answered this sample (else it skipped it)"},
            "segment": {**_INT, "description": "connection index: 0, +1 per reconnection"},
        },
        "required": ["t_us", "sample_seq", "adc", "di", "cmd_seq", "cmd_t_us", "applied",
                     "state", "flags", "answered"],
    },
    "fourphase.Cmd": {
        "title": "fourphase.Cmd",
        "description": "One CMD frame sent to the device",
        "type": "object",
        "properties": {"seq": _INT, "answers": _INT, "valves": _VALVES, "segment": _INT},
        "required": ["seq", "answers", "valves"],
    },
    "fourphase.Observation": {
        "title": "fourphase.Observation",
        "description": "What the controller saw and decided at one step",
        "type": "object",
        "properties": {
            "tick": _INT, "sample_seq": _INT,
            "legs": {"type": "array", "items": _LEG_OBSERVATION, "minItems": 4, "maxItems": 4},
            "cpp_fired": _BOOL,
            "pss": {"type": "string", "pattern": "^[0-3]{4}$",
                    "description": "phase signal set, digits LF LB RF RB"},
            "wci_ms": _INT,
            "learner_state": _nullable({"type": "string", "enum": ["IW", "NIW"]}),
            "learner_action": _nullable(_INT),
            "learner_reward": _nullable(_INT),
            "q": _nullable({"type": "array", "items": {"type": "array", "items": _NUM}}),
        },
        "required": ["tick", "sample_seq", "legs", "cpp_fired", "pss", "wci_ms"],
    },
    "fourphase.Timing": {
        "title": "fourphase.Timing",
        "description": "Host-side timing of one answered sample, microseconds",
        "type": "object",
        "properties": {
            "sample_seq": _INT,
            "ctrl_seq": {**_INT, "description": "the sample_seq the controller was given"},
            "segment": _INT,
            "rx_us": {**_INT, "description": "host time the sample was read (session clock)"},
            "tx_us": {**_INT, "description": "host time the answer was written"},
            "step_us": _INT, "skipped": _INT, "degraded": _BOOL,
            "stand": {**_BOOL, "description": "the operator's Stop held every valve locked"},
            "clock_offset_us": _nullable({**_NUM, "description":
                                          "host session clock minus device t_us (fit)"}),
            "clock_drift_ppm": _nullable({**_NUM, "description":
                                          "device clock rate error against the host"}),
        },
        "required": ["sample_seq", "rx_us", "tx_us", "step_us", "skipped", "degraded"],
    },
    "fourphase.Event": {
        "title": "fourphase.Event",
        "description": "Something that happened in the session",
        "type": "object",
        "properties": {"level": {"type": "string", "enum": ["info", "warning", "error"]},
                       "kind": _STR, "text": _STR, "data": {"type": "object"}},
        "required": ["level", "text"],
    },
    "fourphase.Counters": {
        "title": "fourphase.Counters",
        "description": "The device's COUNTERS (firmware_proto/spec.md 4)",
        "type": "object",
        "properties": {f.name: _INT for f in fields(Counters)},
        "required": [f.name for f in fields(Counters)],
    },
    "fourphase.Summary": {
        "title": "fourphase.Summary",
        "description": "What happened in the session (written at its end)",
        "type": "object",
        "properties": SUMMARY_PROPERTIES,
        "required": ["url", "stop_reason", "wall_s", "samples", "answered"],
    },
}

TOPICS: dict[str, str] = {
    "/state": "fourphase.State",
    "/cmd": "fourphase.Cmd",
    "/observation": "fourphase.Observation",
    "/timing": "fourphase.Timing",
    "/events": "fourphase.Event",
    "/counters": "fourphase.Counters",
    "/summary": "fourphase.Summary",
}

RAW_TOPICS = ("/link/rx", "/link/tx")
RAW_ENCODING = "fourphase.cobs-stream"  #: raw link bytes, COBS frames as on the wire


# ---------------------------------------------------------------------- dict forms
def valves_to_json(valves: tuple[Valve, ...]) -> list[dict[str, Any]]:
    return [{"mode": v.mode.name, "duty": v.duty} for v in valves]


def state_to_json(state: State, answered: bool = True, segment: int | None = None
                  ) -> dict[str, Any]:
    out = {
        "t_us": state.t_us, "sample_seq": state.sample_seq, "adc": list(state.adc),
        "di": state.di, "cmd_seq": state.cmd_seq, "cmd_t_us": state.cmd_t_us,
        "applied": valves_to_json(state.applied), "state": state.state.name,
        "flags": int(state.flags), "answered": answered,
    }
    if segment is not None:
        out["segment"] = segment
    return out


def cmd_to_json(cmd: Cmd, seq: int, segment: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"seq": seq, "answers": cmd.answers,
                           "valves": valves_to_json(cmd.valves)}
    if segment is not None:
        out["segment"] = segment
    return out


# ---------------------------------------------------------------------- encoded forms
_MODE_NAMES = tuple(m.name for m in ValveMode)
_STATE_NAMES = ("SAFE", "CONFIGURED", "ARMED", "STALE")
_VALVE_TEXT: list[list[str]] = [
    [f'{{"mode":"{name}","duty":{d}}}' for d in range(101)] for name in _MODE_NAMES
]
_CACHE_LIMIT = 4096


class JsonEncoder:
    """Encodes the loop's per-sample records straight to bytes, reusing repeated parts.

    Caches hold the objects they encoded (so an id is never reused while cached) and are
    emptied when they grow past a few thousand entries.
    """

    def __init__(self) -> None:
        self._valves: dict[int, tuple[tuple[Valve, ...], str]] = {}
        self._legs: dict[int, tuple[Any, str]] = {}

    def valves(self, valves: tuple[Valve, ...]) -> str:
        hit = self._valves.get(id(valves))
        if hit is not None and hit[0] is valves:
            return hit[1]
        vt = _VALVE_TEXT
        text = "[" + ",".join([vt[v.mode][v.duty] for v in valves]) + "]"
        if len(self._valves) > _CACHE_LIMIT:
            self._valves.clear()
        self._valves[id(valves)] = (valves, text)
        return text

    def state(self, st: State, answered: bool, segment: int | None) -> bytes:
        """``state_to_json(st, answered, segment)``, encoded (no ``segment`` if None)."""
        adc = ",".join(map(str, st.adc))
        seg = "" if segment is None else f',"segment":{segment}'
        return (f'{{"t_us":{st.t_us},"sample_seq":{st.sample_seq},"adc":[{adc}],'
                f'"di":{st.di},"cmd_seq":{st.cmd_seq},"cmd_t_us":{st.cmd_t_us},'
                f'"applied":{self.valves(st.applied)},"state":"{_STATE_NAMES[st.state]}",'
                f'"flags":{int(st.flags)},"answered":{"true" if answered else "false"}'
                f'{seg}}}').encode()

    def cmd(self, seq: int, answers: int, valves: tuple[Valve, ...],
            segment: int | None) -> bytes:
        """``cmd_to_json``, encoded (no ``segment`` if None)."""
        seg = "" if segment is None else f',"segment":{segment}'
        return (f'{{"seq":{seq},"answers":{answers},"valves":{self.valves(valves)}'
                f'{seg}}}').encode()

    def timing(self, sample_seq: int, ctrl_seq: int | None, segment: int, rx_us: int,
               tx_us: int, step_us: int, skipped: int, degraded: bool, stand: bool,
               offset_us: float | None, drift_ppm: float | None) -> bytes:
        off = "null" if offset_us is None else repr(round(offset_us, 1))
        drift = "null" if drift_ppm is None else repr(round(drift_ppm, 3))
        ctrl = "null" if ctrl_seq is None else ctrl_seq
        return (f'{{"sample_seq":{sample_seq},"ctrl_seq":{ctrl},'
                f'"segment":{segment},"rx_us":{rx_us},"tx_us":{tx_us},"step_us":{step_us},'
                f'"skipped":{skipped},"degraded":{"true" if degraded else "false"},'
                f'"stand":{"true" if stand else "false"},"clock_offset_us":{off},'
                f'"clock_drift_ppm":{drift}}}').encode()

    def _leg(self, leg: Any) -> str:
        hit = self._legs.get(id(leg))
        if hit is not None and hit[0] is leg:
            return hit[1]
        text = json.dumps(leg.to_dict(), separators=(",", ":"))
        if len(self._legs) > _CACHE_LIMIT:
            self._legs.clear()
        self._legs[id(leg)] = (leg, text)
        return text

    def observation(self, obs: Any) -> bytes:
        """``obs`` is a :class:`gateway.controller.Observation` (anything with ``to_dict``
        and the same fields); other objects are encoded through ``to_dict``/``repr``."""
        legs = getattr(obs, "legs", None)
        if legs is None or not hasattr(obs, "pss"):
            to_dict = getattr(obs, "to_dict", None)
            data = to_dict() if callable(to_dict) else {"value": repr(obs)}
            return json.dumps(data, separators=(",", ":")).encode()
        leg_text = ",".join([self._leg(leg) for leg in legs])

        def opt(v: Any) -> str:
            return "null" if v is None else json.dumps(v)

        q = "null" if obs.q is None else json.dumps([list(r) for r in obs.q],
                                                    separators=(",", ":"))
        return (f'{{"tick":{obs.tick},"sample_seq":{obs.sample_seq},"legs":[{leg_text}],'
                f'"cpp_fired":{"true" if obs.cpp_fired else "false"},"pss":"{obs.pss}",'
                f'"wci_ms":{obs.wci_ms},"learner_state":{opt(obs.learner_state)},'
                f'"learner_action":{opt(obs.learner_action)},'
                f'"learner_reward":{opt(obs.learner_reward)},"q":{q}}}').encode()
