"""The session's recorder as the runner uses it: optional, and never in the safety path.

:class:`SessionLog` wraps the :class:`~gateway.run_config.Recorder` (or none) with the rule
that a failing recorder stops recording and nothing else: a write that fails here marks the
log *broken*; the loop raises it at its next iteration (stop walking, disarm), but a
request in flight or the safe stop itself never sees the exception.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from firmware_proto.messages import Config, State
from gateway.exceptions import RecorderWriteError
from gateway.link import SerialLink
from gateway.run_config import Recorder, RunnerConfig
from gateway.schemas import JsonEncoder

__all__ = ["SessionLog"]


class SessionLog:
    """Recording for one session.

    Parameters
    ----------
    recorder
        Where to record (None: nothing is recorded).
    now_ns
        The session clock (host ns since the session started).
    """

    def __init__(self, recorder: Recorder | None, now_ns: Callable[[], int],
                 t0_ns: int = 0) -> None:
        self.recorder = recorder
        self.active = recorder is not None  #: still recording
        self.broke: RecorderWriteError | None = None  #: the first failure, once it failed
        self.failure: str | None = None  #: what failed and how much was kept, in words
        self.now_ns = now_ns
        self.t0_ns = t0_ns  #: the monotonic time of log time 0
        self.enc = JsonEncoder()

    def failed(self, exc: RecorderWriteError) -> None:
        """Stop recording and keep the reason (the first one)."""
        self.active = False
        if self.broke is None:
            self.broke = exc
        if self.failure is None:
            self.failure = f"{exc}; {exc.recorded}" if exc.recorded else str(exc)

    def write(self, topic: str, log_ns: int, data: dict[str, Any] | bytes,
              publish_ns: int | None = None) -> None:
        if self.active:
            assert self.recorder is not None
            try:
                self.recorder.write(topic, log_ns, data, publish_ns)
            except RecorderWriteError as exc:
                self.failed(exc)

    def event(self, text: str, level: str = "info", kind: str = "note",
              log_ns: int | None = None, **data: Any) -> None:
        if self.active:
            assert self.recorder is not None
            try:
                self.recorder.event(self.now_ns() if log_ns is None else log_ns, text, level,
                                    kind, **data)
            except RecorderWriteError as exc:
                self.failed(exc)

    def state(self, st: State, answered: bool, segment: int, log_ns: int) -> None:
        if self.active:
            self.write("/state", log_ns, self.enc.state(st, answered, segment), st.t_us * 1000)

    def drain_raw(self, link: SerialLink) -> None:
        """The raw link bytes read and written since the last drain, onto ``/link/*``, each
        at the log time it was read or written (so the two streams interleave as they did:
        what replay needs to expand a compact STATE from the CMDs sent before it)."""
        if self.active:
            t0 = self.t0_ns
            for t, chunk in link.rx_log or ():
                self.write("/link/rx", t - t0, chunk)
            for t, frame in link.tx_log or ():
                self.write("/link/tx", t - t0, frame)
        if link.rx_log:
            link.rx_log.clear()
        if link.tx_log:
            link.tx_log.clear()

    def commit(self) -> None:
        if self.active:
            assert self.recorder is not None
            try:
                self.recorder.commit()
            except RecorderWriteError as exc:
                self.failed(exc)

    def setup(self, config: RunnerConfig, realtime: dict[str, Any] | None) -> None:
        """The session metadata known before the device answers."""
        if not self.active:
            return
        assert self.recorder is not None
        runner = {k: (list(v) if isinstance(v, tuple) else v)
                  for k, v in asdict(config).items() if k != "device"}
        self.recorder.add_metadata("runner", runner)
        self.recorder.add_metadata("clock", {
            "host_wall_ns_at_t0": time.time_ns() - self.now_ns(),
            "description": "log_time = host monotonic ns since t0; host_wall_ns_at_t0 + "
                           "log_time = wall clock; /timing clock_offset_us maps device t_us "
                           "onto log_time"})
        if realtime is not None:
            self.recorder.add_metadata("realtime", realtime)

    def device(self, caps: dict[str, int], config: Config) -> None:
        """The first connection's firmware capabilities and device configuration."""
        if not self.active:
            return
        assert self.recorder is not None
        self.recorder.add_metadata("firmware_caps", caps)
        dev = {k: (v if not isinstance(v, tuple) else [int(m) for m in v])
               for k, v in asdict(config).items()}
        self.recorder.add_metadata("device_config", dev)
        self.recorder.add_attachment("device_config.json", "application/json",
                                     json.dumps(dev, indent=2).encode(), self.now_ns())

    def close(self, summary: dict[str, Any], log_ns: int) -> str | None:
        """Write the summary at ``log_ns``, the index, close; returns what failed, if anything."""
        rec = self.recorder
        if rec is None:
            return None
        try:
            rec.close(summary, log_ns)
        except RecorderWriteError as exc:
            if self.failure is None:
                self.failure = f"{exc}; {exc.recorded}" if exc.recorded else str(exc)
        except OSError as exc:
            if self.failure is None:
                self.failure = f"closing the session log failed: {exc}"
        return self.failure
