"""Whether a file or a folder can be made at a path, asked before anything is created.

One rule for the session log (``--log``), ``calibrate --out``, ``check --out`` and
``experiment thesis --out``: the nearest part of the path that exists must be a folder this
process may write in.  (Running as root, ``os.access`` says yes to every folder: a write
can still fail later, and the callers say so then.)
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["place_problem"]


def place_problem(path: Path, *, folder: bool = False) -> str | None:
    """Why a file (``folder``: a folder) cannot be made at ``path``, or None if it can.

    The reason names the part of the path in the way: ``path`` itself (a file where a
    folder is wanted), or its nearest existing ancestor (a file, or a folder that cannot be
    written).
    """
    if folder and path.exists() and not path.is_dir():
        return f"{path} is a file, not a folder"
    p = path if folder else path.parent
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        return f"{p} is a file, not a folder"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"{p} is not writable (read-only or no permission)"
    return None
