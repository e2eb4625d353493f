"""Small host-side routines the conformance cases share."""

from __future__ import annotations

import time
from collections.abc import Callable

from firmware_proto.messages import Cmd, State, Valve, ValveMode
from gateway.link import SerialLink

EXTEND_HALF = tuple(Valve(ValveMode.EXTEND, 50) for _ in range(16))
MIXED = tuple(Valve(ValveMode(i % 3), (i * 13) % 101) for i in range(16))


def drive_for(valves: tuple[Valve, ...]) -> tuple[float, ...]:
    """The plant drive a set of applied outputs should produce."""
    sign = {ValveMode.LOCK: 0.0, ValveMode.EXTEND: 1.0, ValveMode.CONTRACT: -1.0}
    return tuple(sign[v.mode] * v.duty / 100.0 for v in valves)


def collect_states(
    link: SerialLink,
    seconds: float,
    answer: Callable[[State], Cmd | None] | None = None,
) -> list[State]:
    """Every STATE received for ``seconds``; ``answer`` may return a CMD to send back."""
    states: list[State] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for frame in link.receive(0.02):
            if isinstance(frame.msg, State):
                states.append(frame.msg)
                if answer is not None:
                    cmd = answer(frame.msg)
                    if cmd is not None:
                        link.send(cmd)
    return states


def answer_with(valves: tuple[Valve, ...]) -> Callable[[State], Cmd]:
    def answer(state: State) -> Cmd:
        return Cmd(state.sample_seq, valves)

    return answer


def next_state(link: SerialLink, timeout: float = 1.0,
               where: Callable[[State], bool] = lambda s: True) -> State:
    frame, _ = link.wait_for(lambda f: isinstance(f.msg, State) and where(f.msg), timeout)
    assert frame is not None, "no matching STATE arrived"
    assert isinstance(frame.msg, State)
    return frame.msg
