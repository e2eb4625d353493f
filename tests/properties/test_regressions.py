"""The shrunk failures kept in ``tests/data/regressions`` still fail, and only their system does.

Each file is a session written by ``fourphase check`` for a faulty system.  ``fourphase
replay`` reads it like any session, re-runs it with that system bit-exactly and re-checks
its property (exit 8: it still fails); the real controller and loop pass the same trace.
``answers_old_samples`` is the loop core as it was before it learnt to ignore a STATE
older than the last one it answered (a reordered frame crashed the controller).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from replay.check import recheck_session
from replay.engine import REAL
from replay.faults import FAULTS
from replay.reader import load_session

from ..replay.sessions import REGRESSIONS

pytestmark = pytest.mark.properties


def test_there_is_a_regression_session_for_every_faulty_system() -> None:
    assert {f"fault:{p.stem}" for p in REGRESSIONS} == set(FAULTS)


@pytest.mark.parametrize("path", REGRESSIONS, ids=lambda p: p.stem)
def test_a_kept_failure_replays_and_still_fails_for_its_system_only(
        path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = load_session(path)
    code = fourphase(["replay", str(path), "--jobs", "1"])
    out = capsys.readouterr().out
    if path.stem == "nondeterministic":
        # its re-run differs from the recording (5), or, if it happens not to, two more
        # runs differ from each other (8): that is the fault
        assert code in (5, 8), out
    else:
        assert code == 8, out
        assert "bit-exact" in out and "still fails" in out
    assert recheck_session(session, REAL).message is None
    assert session.count("/state") <= 200 * 4
