"""Was the session recorded by the code and robot description that are running now?

A replay is only bit-exact against the code that recorded it: another controller version
may decide otherwise on the same inputs, and the re-run always uses the *recorded* robot
description, which may not be the one ``fourphase run`` would use today.
:func:`provenance` names both differences; ``fourphase replay --strict`` refuses to go on.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gateway.exceptions import GatewayError
from gateway.recorder import code_version
from gateway.robot import load_robot
from replay.reader import Session
from replay.trace import RunConfig

__all__ = ["provenance", "robot_differences"]


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(_flat(v, key))
        elif isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v):
            for i, x in enumerate(v):
                out.update(_flat(x, f"{key}[{i}]"))
        else:
            out[key] = v
    return out


def robot_differences(recorded: Mapping[str, Any], running: Mapping[str, Any]) -> list[str]:
    """``key: recorded -> running`` for every key whose value differs."""
    a, b = _flat(recorded), _flat(running)
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k, "<absent>") != b.get(k, "<absent>"):
            out.append(f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}")
    return out


def provenance(session: Session, config: RunConfig, *, running_version: str | None = None
               ) -> list[str]:
    """What differs between the recording's code and robot and the running ones (empty: none)."""
    out: list[str] = []
    meta = session.metadata.get("code_version", {})
    recorded = meta.get("version") if isinstance(meta, dict) else None
    running = running_version if running_version is not None else code_version()
    if not isinstance(recorded, str):
        out.append(f"the session does not say which code version recorded it; running "
                   f"{running}")
    elif recorded != running:
        out.append(f"recorded by fourphase {recorded}; running {running}: a controller that "
                   "changed since may decide otherwise on the same inputs")
    try:
        packaged = load_robot()
    except GatewayError as exc:  # pragma: no cover - the packaged file is validated in tests
        out.append(f"the packaged robot description is unusable: {exc}")
        return out
    diffs = robot_differences(config.robot.source, packaged.source)
    if diffs:
        shown = "; ".join(diffs[:5]) + (f"; and {len(diffs) - 5} more" if len(diffs) > 5
                                         else "")
        out.append(f"recorded with robot description {config.robot.name!r}, which differs "
                   f"from the packaged {packaged.name!r} in {len(diffs)} key(s): {shown} "
                   "(the re-run uses the recorded one)")
    return out
