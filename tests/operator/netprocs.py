"""What a process tree listens on, read from /proc (no helper library, Linux only)."""

from __future__ import annotations

import contextlib
import os
import socket
import struct
from pathlib import Path


def process_tree(pid: int) -> list[int]:
    """``pid`` and every descendant (from ``/proc/PID/task/*/children``)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):
            with contextlib.suppress(OSError):
                todo += [int(c) for c in (task / "children").read_text().split()]
    return out


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    with contextlib.suppress(OSError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(int(target[8:-1]))
    return inodes


def _decode(addr: str, v6: bool) -> tuple[str, int]:
    host_hex, port_hex = addr.split(":")
    raw = bytes.fromhex(host_hex)
    if v6:
        raw = b"".join(struct.pack("<I", struct.unpack(">I", raw[i:i + 4])[0])
                       for i in range(0, 16, 4))
        host = socket.inet_ntop(socket.AF_INET6, raw)
    else:
        host = socket.inet_ntop(socket.AF_INET, raw[::-1])
    return host, int(port_hex, 16)


def listening(pid: int) -> list[tuple[str, int]]:
    """The TCP addresses (host, port) that ``pid`` or a descendant listens on."""
    inodes: set[int] = set()
    for p in process_tree(pid):
        inodes |= _socket_inodes(p)
    found = []
    for name, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        with contextlib.suppress(OSError):
            for line in Path(name).read_text().splitlines()[1:]:
                f = line.split()
                if f[3] == "0A" and int(f[9]) in inodes:  # 0A = LISTEN
                    found.append(_decode(f[1], v6))
    return found
