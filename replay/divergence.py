"""What a faithful replay can find, and the exit code of each kind.

A :class:`Divergence` names where a replay and its recording part: the kind, the step, the
sample, the channel, the field path, and both values.  Kinds, in the order of the exit
codes of ``fourphase replay``:

=============  ====  ================================================================
kind           exit  meaning
=============  ====  ================================================================
``input``      3     a recorded input disagrees with the raw bytes that were on the wire
                     (``/state`` against ``/link/rx``, ``/cmd`` against ``/link/tx``)
``decision``   4     the runner's decision logic decided otherwise on the re-run (which
                     sample was answered, skips, Stand on the miss budget or the
                     operator's Stop, the controller's sequence number, degrade / resume
                     / device-SAFE events, link loss, the summary's counts)
``command``    5     a re-run command differs from ``/cmd``
``observation`` 6    a re-run observation differs from ``/observation``
=============  ====  ================================================================

Exit 0 is a faithful replay, 2 a file that cannot be (wholly) used, 7 a session recorded by
another code version or robot description under ``--strict``, 8 a session written by
``fourphase check`` whose property still fails.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["EXIT_BAD_FILE", "EXIT_CODES", "EXIT_OK", "EXIT_PROPERTY", "EXIT_VERSION",
           "KINDS", "Divergence", "first_difference"]

KINDS = ("input", "decision", "command", "observation")
EXIT_OK = 0
EXIT_BAD_FILE = 2
EXIT_CODES = {"input": 3, "decision": 4, "command": 5, "observation": 6}
EXIT_VERSION = 7
EXIT_PROPERTY = 8


@dataclass(frozen=True)
class Divergence:
    """Where a replay parts from its recording.

    ``step`` is the controller step (the index of the answered sample) for decisions,
    commands and observations, and the message index on ``channel`` for inputs;
    ``recorded`` is the recorded value, ``other`` the re-run's (or, for an input, the
    wire's).
    """

    kind: str
    step: int | None
    sample_seq: int | None
    channel: str
    field: str
    recorded: Any
    other: Any
    log_ns: int = 0
    note: str = ""

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.kind]

    def line(self) -> str:
        against = "wire" if self.kind == "input" else "re-run"
        where = f"step {self.step}" if self.kind != "input" else f"message {self.step}"
        seq = "-" if self.sample_seq is None else str(self.sample_seq)
        text = (f"{self.kind} divergence at {where} (sample_seq {seq}, log time "
                f"{self.log_ns / 1e9:.3f} s): {self.channel} {self.field or '(whole)'}: "
                f"recorded {_short(self.recorded)}, {against} {_short(self.other)}")
        return text + (f" ({self.note})" if self.note else "")


def _short(v: Any, limit: int = 120) -> str:
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def first_difference(a: Any, b: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first field path at which the JSON values ``a`` and ``b`` differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return (f"{path}.{k}" if path else str(k), a.get(k, "<missing>"),
                        b.get(k, "<missing>"))
            hit = first_difference(a[k], b[k], f"{path}.{k}" if path else str(k))
            if hit is not None:
                return hit
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            hit = first_difference(x, y, f"{path}[{i}]")
            if hit is not None:
                return hit
        if len(a) != len(b):
            return (f"{path} (length)", len(a), len(b))
        return None
    if a != b or type(a) is not type(b):
        return path, a, b
    return None
