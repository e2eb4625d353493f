"""JSON Schemas and JSON forms of what a session records (one MCAP channel per topic).

The recorded JSON is plottable in Foxglove as it is; the raw link bytes are recorded
beside it (``/link/rx``, ``/link/tx``) so nothing is lost even if a JSON form changes.
"""

from __future__ import annotations

from typing import Any

from firmware_proto.messages import Cmd, State, Valve

_INT = {"type": "integer"}
_VALVES = {
    "type": "array",
    "items": {
        "type": "object",
        "properties": {"mode": {"type": "string", "enum": ["LOCK", "EXTEND", "CONTRACT"]},
                       "duty": _INT},
    },
    "minItems": 16,
    "maxItems": 16,
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "fourphase.State": {
        "title": "fourphase.State",
        "description": "One STATE frame from the device (firmware_proto/spec.md 4)",
        "type": "object",
        "properties": {
            "t_us": _INT, "sample_seq": _INT,
            "adc": {"type": "array", "items": _INT, "minItems": 16, "maxItems": 16},
            "di": _INT, "cmd_seq": _INT, "cmd_t_us": _INT, "applied": _VALVES,
            "state": {"type": "string"}, "flags": _INT,
            "answered": {"type": "boolean",
                         "description": "the host answered this sample (else it skipped it)"},
        },
    },
    "fourphase.Cmd": {
        "title": "fourphase.Cmd",
        "type": "object",
        "properties": {"seq": _INT, "answers": _INT, "valves": _VALVES},
    },
    "fourphase.Observation": {
        "title": "fourphase.Observation",
        "description": "What the controller saw and decided at one step",
        "type": "object",
    },
    "fourphase.Timing": {
        "title": "fourphase.Timing",
        "description": "Host-side timing of one answered sample, microseconds",
        "type": "object",
        "properties": {
            "sample_seq": _INT, "rx_us": _INT, "tx_us": _INT, "step_us": _INT,
            "skipped": _INT, "degraded": {"type": "boolean"},
        },
    },
    "fourphase.Event": {
        "title": "fourphase.Event",
        "type": "object",
        "properties": {"level": {"type": "string"}, "text": {"type": "string"}},
    },
    "fourphase.Counters": {"title": "fourphase.Counters", "type": "object"},
    "fourphase.Summary": {"title": "fourphase.Summary", "type": "object"},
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


def valves_to_json(valves: tuple[Valve, ...]) -> list[dict[str, Any]]:
    return [{"mode": v.mode.name, "duty": v.duty} for v in valves]


def state_to_json(state: State, answered: bool = True) -> dict[str, Any]:
    return {
        "t_us": state.t_us, "sample_seq": state.sample_seq, "adc": list(state.adc),
        "di": state.di, "cmd_seq": state.cmd_seq, "cmd_t_us": state.cmd_t_us,
        "applied": valves_to_json(state.applied), "state": state.state.name,
        "flags": int(state.flags), "answered": answered,
    }


def cmd_to_json(cmd: Cmd, seq: int) -> dict[str, Any]:
    return {"seq": seq, "answers": cmd.answers, "valves": valves_to_json(cmd.valves)}
