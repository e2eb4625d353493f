"""Finished runs kept on disk the moment they finish: a stopped experiment loses nothing.

``fourphase experiment thesis --out DIR`` writes each run's
:class:`~replay.experiment.tasks.Outcome` to ``DIR/runs/<key>.json`` as it arrives
(atomically: a file is whole or absent), so a Ctrl-C, a signal, a lost Dask scheduler or a
full disk hours into a long experiment keeps every run that finished.  The same command
run again picks them up.

A run is a pure function of its task and of the code that runs it
(:func:`~replay.experiment.tasks.execute`; the report's per-run digests show it), so a
stored outcome is reused only when both match: the task exactly, and the
:func:`code_fingerprint` (a SHA-256 over the source and robot files of the packages a run
executes, and the Python and numpy versions).  Any edit to that code runs everything
again; ``--fresh`` does it by hand.  A file that is unreadable, of another format or of
other code is never reused (it is counted, and replaced when its run finishes again).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

from replay.experiment.tasks import Outcome, Task

__all__ = ["RunStore", "code_fingerprint", "outcome_from_json", "outcome_to_json"]

FORMAT = 1
#: what a run executes: these packages' sources and robot descriptions
_PACKAGES = ("firmware_proto", "gateway", "hil")
_ALSO = ("replay/experiment/tasks.py",)
_ROOT = Path(__file__).resolve().parents[2]


def code_fingerprint(root: Path = _ROOT) -> str:
    """SHA-256 (hex, 16 characters) of the code a run executes, and the interpreter's and
    numpy's versions."""
    h = hashlib.sha256(f"{platform.python_version()} numpy {np.__version__}".encode())
    files = [p for pkg in _PACKAGES for p in (root / pkg).rglob("*")
             if p.suffix in (".py", ".toml") and p.is_file()]
    files += [root / rel for rel in _ALSO]
    for p in sorted(files):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _enc(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return {"__array__": v.dtype.str, "shape": list(v.shape), "data": v.ravel().tolist()}
    if isinstance(v, (tuple, list)):
        return [_enc(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _enc(x) for k, x in v.items()}
    if isinstance(v, np.generic):
        return v.item()
    return v


def _dec(v: Any) -> Any:
    if isinstance(v, dict):
        if "__array__" in v:
            return np.asarray(v["data"], dtype=np.dtype(v["__array__"])).reshape(v["shape"])
        return {k: _dec(x) for k, x in v.items()}
    if isinstance(v, list):
        return tuple(_dec(x) for x in v)  # every sequence field of Task and Outcome is a tuple
    return v


def outcome_to_json(o: Outcome, code: str) -> str:
    """``o`` as the text of one stored run (floats exactly, arrays with dtype and shape)."""
    task = {f.name: _enc(getattr(o.task, f.name)) for f in dataclasses.fields(Task)}
    out = {f.name: _enc(getattr(o, f.name)) for f in dataclasses.fields(Outcome)
           if f.name != "task"}
    return json.dumps({"format": FORMAT, "code": code, "task": task, "outcome": out})


def outcome_from_json(text: str) -> tuple[str, Outcome]:
    """``(code fingerprint, outcome)`` of a stored run.

    Raises
    ------
    ValueError
        Not a stored run of this format (bad JSON, a field missing or of another shape).
    """
    try:
        d = json.loads(text)
        if d.get("format") != FORMAT:
            raise ValueError(f"format {d.get('format')!r}, not {FORMAT}")
        task = Task(**{k: _dec(v) for k, v in d["task"].items()})
        fields = {k: _dec(v) for k, v in d["outcome"].items()}
        extra = fields.get("extra")
        fields["extra"] = dict(extra) if isinstance(extra, dict) else {}
        return str(d["code"]), Outcome(task=task, **fields)
    except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not a stored run: {exc!r}") from None


def _key(task: Task, code: str) -> str:
    return hashlib.sha256(f"{code} {task!r}".encode()).hexdigest()[:24]


class RunStore:
    """The finished runs of one ``--out`` folder (``folder`` is ``DIR/runs``).

    ``fresh`` discards what the folder holds first.  :attr:`reused`, :attr:`kept` and
    :attr:`unusable` count what :meth:`get` found and :meth:`put` wrote; a failure to write
    (a full disk) is said once on stderr and the experiment goes on without keeping runs.
    """

    def __init__(self, folder: Path, *, fresh: bool = False, code: str | None = None) -> None:
        self.folder = folder
        self.code = code if code is not None else code_fingerprint()
        self.reused = 0
        self.kept = 0
        self.unusable = 0
        self.discarded = 0
        self._broken: str | None = None
        folder.mkdir(parents=True, exist_ok=True)
        if fresh:
            for p in folder.glob("*.json"):
                p.unlink()
                self.discarded += 1
        self.stored = sum(1 for _ in folder.glob("*.json"))

    def _path(self, task: Task) -> Path:
        return self.folder / f"{_key(task, self.code)}.json"

    def get(self, task: Task) -> Outcome | None:
        """The stored outcome of ``task`` run by this code, or None."""
        p = self._path(task)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError):
            self.unusable += 1
            return None
        try:
            code, o = outcome_from_json(text)
        except ValueError:
            self.unusable += 1
            return None
        if code != self.code or o.task != task:
            self.unusable += 1
            return None
        self.reused += 1
        return o

    def put(self, o: Outcome) -> None:
        """Keep ``o`` (write to a temporary file, then rename it into place)."""
        if self._broken is not None:
            return
        p = self._path(o.task)
        tmp = p.with_suffix(".part")
        try:
            tmp.write_text(outcome_to_json(o, self.code), encoding="utf-8")
            os.replace(tmp, p)
        except OSError as exc:
            self._broken = exc.strerror or str(exc)
            print(f"fourphase experiment: cannot keep finished runs in {self.folder}: "
                  f"{self._broken}; going on without", file=sys.stderr)
            with contextlib.suppress(OSError):
                tmp.unlink()
            return
        self.kept += 1
