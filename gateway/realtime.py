"""The real-time self-test: ask the OS for what the loop needs, and say what it got.

A shared laptop cannot promise latency; the gateway asks for what helps and reports, in one
line and in the session metadata, what took effect and, if not, why and how to grant it:

- ``SCHED_FIFO`` at a priority (``sched_setscheduler`` on the loop's thread): needs
  ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` at least that high;
- ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (no page faults in the loop): needs
  ``CAP_IPC_LOCK`` or an ``RLIMIT_MEMLOCK`` above the process size;
- CPU affinity of the loop's thread (``sched_setaffinity``);
- timer slack of the loop's thread (``prctl(PR_SET_TIMERSLACK)``), 1 µs instead of 50 µs;
- the garbage collector frozen and off in the loop (the loop collects the young generation
  in its own slack).

Everything is undone when the context ends (the priority, the affinity and the slack are the
calling thread's; memory is unlocked).  ``README.md`` ("Real-time") says how to grant each.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import resource
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["RealtimeReport", "realtime_setup"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30

GRANT = {
    "sched_fifo": "grant CAP_SYS_NICE (sudo setcap cap_sys_nice+ep $(readlink -f .venv/bin/python))"
                  " or raise RLIMIT_RTPRIO (ulimit -r 99; '@realtime - rtprio 99' in "
                  "/etc/security/limits.conf)",
    "mlockall": "grant CAP_IPC_LOCK or raise RLIMIT_MEMLOCK (ulimit -l unlimited; "
                "'@realtime - memlock unlimited' in /etc/security/limits.conf)",
}


@dataclass
class RealtimeReport:
    """What the self-test asked for and what took effect (recorded as session metadata)."""

    sched_fifo: bool = False
    priority: int = 0
    sched_note: str = ""
    mlockall: bool = False
    mlock_note: str = ""
    cpus: list[int] = field(default_factory=list)
    affinity_note: str = ""
    timer_slack_ns: int | None = None
    slack_note: str = ""
    gc_frozen: int = 0  #: objects moved to the permanent generation
    gc_disabled: bool = False

    def line(self) -> str:
        """The one-line report printed at start."""
        parts = [
            (f"SCHED_FIFO {self.priority}" if self.sched_fifo
             else f"SCHED_FIFO no ({self.sched_note})"),
            "mlockall" if self.mlockall else f"mlockall no ({self.mlock_note})",
            f"cpu {','.join(map(str, self.cpus))}" if self.cpus else
            f"cpu any ({self.affinity_note})",
            (f"timer slack {self.timer_slack_ns} ns"
             + (" (none for a SCHED_FIFO thread)" if self.sched_fifo and
                not self.timer_slack_ns else "")
             if self.timer_slack_ns is not None else f"timer slack default ({self.slack_note})"),
            (f"gc frozen ({self.gc_frozen} objects), off in the loop" if self.gc_disabled
             else "gc on"),
        ]
        return "real-time: " + "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _libc() -> Any:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def _why(err: int, what: str) -> str:
    if err in (errno.EPERM, errno.EACCES):
        return f"not permitted: {GRANT.get(what, 'needs privileges')}"
    if err == errno.ENOMEM:
        return f"memory limit: {GRANT.get(what, '')}"
    return os.strerror(err)


@contextlib.contextmanager
def realtime_setup(*, priority: int = 50, cpu: int | None = None, lock_memory: bool = True,
                   slack_ns: int = 1000, freeze_gc: bool = True) -> Iterator[RealtimeReport]:
    """Apply the real-time settings to the calling thread for the ``with`` block.

    Parameters
    ----------
    priority
        SCHED_FIFO priority (1..99); 0 skips the scheduler change.
    cpu
        CPU to pin the loop's thread to; None leaves the affinity alone.
    """
    rep = RealtimeReport(priority=priority)
    undo: list[Any] = []
    libc = None
    try:
        libc = _libc()
    except OSError as exc:
        rep.mlock_note = rep.slack_note = f"no libc ({exc})"
    # --- scheduler
    if priority > 0:
        try:
            old_policy = os.sched_getscheduler(0)
            old_param = os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            rep.sched_fifo = True
            undo.append(lambda: os.sched_setscheduler(0, old_policy, old_param))
        except OSError as exc:
            limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
            rep.sched_note = f"{_why(exc.errno or 0, 'sched_fifo')}; RLIMIT_RTPRIO is {limit}"
    else:
        rep.sched_note = "not asked for"
    # --- memory
    if lock_memory and libc is not None:
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            rep.mlockall = True
            undo.append(libc.munlockall)
        else:
            soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
            mem = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft} bytes"
            rep.mlock_note = f"{_why(ctypes.get_errno(), 'mlockall')}; RLIMIT_MEMLOCK is {mem}"
    elif not lock_memory:
        rep.mlock_note = "not asked for"
    # --- affinity
    if cpu is not None:
        try:
            old = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            rep.cpus = sorted(os.sched_getaffinity(0))
            undo.append(lambda: os.sched_setaffinity(0, old))
        except OSError as exc:
            rep.affinity_note = f"cpu {cpu}: {os.strerror(exc.errno or 0)}"
    else:
        rep.affinity_note = "not asked for (--cpu N)"
    # --- timer slack
    if libc is not None:
        old_slack = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0:
            rep.timer_slack_ns = int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
            if old_slack > 0:
                undo.append(lambda: libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(old_slack),
                                               0, 0, 0))
        else:
            rep.slack_note = os.strerror(ctypes.get_errno())
    # --- garbage collector
    was_enabled = gc.isenabled()
    if freeze_gc:
        gc.collect()
        gc.freeze()
        rep.gc_frozen = gc.get_freeze_count()
        gc.disable()
        rep.gc_disabled = True
    try:
        yield rep
    finally:
        if freeze_gc:
            gc.unfreeze()
            if was_enabled:
                gc.enable()
        for action in reversed(undo):
            with contextlib.suppress(OSError):
                action()
