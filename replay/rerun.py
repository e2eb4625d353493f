"""Re-run a recorded session's controller and check it reproduces the session bit for bit.

The recorded inputs are the STATE frames the host answered (``answered`` in ``/state``)
and the host's timing decisions (``degraded`` and ``stand`` in ``/timing``, and
``ctrl_seq``, the sequence number the controller was given: across a reconnection the
device restarts ``sample_seq`` while the controller's time goes on); the configuration is
in the session metadata (robot description, WCI, learner flag and seed).  A fresh
controller fed the same answered states must produce the same commands and observations,
over every segment of a session with gaps.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, replace
from typing import Any

from firmware_proto.messages import LOCKED, DeviceState, State, StateFlags, Valve, ValveMode
from gateway.controller import Controller
from gateway.exceptions import GatewayError
from gateway.robot import load_robot, parse_robot
from gateway.schemas import valves_to_json
from replay.exceptions import ReplayMismatchError, SessionFileError
from replay.reader import Session


def state_from_json(d: dict[str, Any]) -> State:
    """The :class:`~firmware_proto.messages.State` a ``/state`` record was made from."""
    return State(
        t_us=d["t_us"], sample_seq=d["sample_seq"], adc=tuple(d["adc"]), di=d["di"],
        cmd_seq=d["cmd_seq"], cmd_t_us=d["cmd_t_us"],
        applied=tuple(Valve(ValveMode[v["mode"]], v["duty"]) for v in d["applied"]),
        state=DeviceState[d["state"]], flags=StateFlags(d["flags"]))


def controller_for(session: Session) -> Controller:
    """A fresh controller configured as the recorded one was.

    The robot description is recorded either as TOML text (``robot.description``, by
    ``fourphase run``) or as its parsed tables (by ``fourphase sim``); the run options
    under ``run`` or ``sim``.
    """
    robot_meta = session.metadata.get("robot", {})
    try:
        if "description" in robot_meta:
            robot = parse_robot(tomllib.loads(robot_meta["description"]))
        elif "robot" in robot_meta:
            robot = parse_robot(robot_meta)
        else:
            robot = load_robot()
    except (tomllib.TOMLDecodeError, GatewayError) as exc:
        raise SessionFileError(f"{session.path}: recorded robot description is unusable: "
                               f"{exc}") from exc
    run = session.metadata.get("run") or session.metadata.get("sim") or {}
    return Controller(robot, wci_ms=run.get("wci_ms"), learn=run.get("learn") or None,
                      seed=run.get("seed"))


@dataclass(frozen=True)
class RerunReport:
    steps: int
    commands_equal: int
    observations_equal: int
    first_mismatch: int | None

    @property
    def exact(self) -> bool:
        return self.first_mismatch is None and self.steps > 0


def rerun(session: Session, *, strict: bool = False) -> RerunReport:
    """Step a fresh controller through the session's answered states and compare."""
    ctrl = controller_for(session)
    states = session.answered_states
    cmds = session.cmds
    observations = session.observations
    timing = [m for _, m in session.topic("/timing")]
    n = min(len(states), len(cmds))
    equal_cmd = equal_obs = 0
    first: int | None = None
    for i in range(n):
        state = state_from_json(states[i])
        tm = timing[i] if i < len(timing) else {}
        ctrl_seq = tm.get("ctrl_seq")
        if ctrl_seq is not None and ctrl_seq != state.sample_seq:
            state = replace(state, sample_seq=ctrl_seq)
        result = ctrl.step(state)
        locked = bool(tm.get("degraded")) or bool(tm.get("stand"))
        expected = valves_to_json(LOCKED if locked else result.command)
        ok_cmd = expected == cmds[i]["valves"]
        obs = json.loads(json.dumps(result.observation.to_dict()))
        ok_obs = i >= len(observations) or obs == observations[i]
        equal_cmd += ok_cmd
        equal_obs += ok_obs
        if first is None and not (ok_cmd and ok_obs):
            first = i
            if strict:
                raise ReplayMismatchError(
                    f"step {i} (sample {states[i]['sample_seq']}): re-run differs from the "
                    f"recording ({'command' if not ok_cmd else 'observation'})")
    return RerunReport(n, equal_cmd, equal_obs, first)
