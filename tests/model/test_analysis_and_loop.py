"""Chapter 6 analyses; the in-process closed loop and ``fourphase sim``."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main as fourphase
from hil.analysis import (
    AnalysisError,
    autocorrelation,
    cross_correlation,
    cycle_codes,
    first_peak,
    staircase_fraction,
)
from hil.closed_loop import run
from hil.exceptions import ClosedLoopError

IDEAL = np.array([4, 3, 2, 1] * 25)  # one leg's ideal cycle codes


def test_the_ideal_walking_cycle_has_its_autocorrelation_peak_at_lag_4() -> None:
    r = autocorrelation(IDEAL, 8)
    assert r[0] == pytest.approx(1.0)
    assert first_peak(r, 1) == 4


def test_a_leg_one_phase_behind_peaks_at_cross_correlation_lag_1() -> None:
    behind = np.roll(IDEAL, 1)
    assert first_peak(cross_correlation(IDEAL, behind, 4)) == 1
    assert first_peak(cross_correlation(IDEAL, np.roll(IDEAL, 3), 4)) == 3


def test_constant_or_short_series_cannot_be_correlated() -> None:
    with pytest.raises(AnalysisError, match="constant"):
        autocorrelation(np.ones(10), 3)
    with pytest.raises(AnalysisError, match="longer"):
        autocorrelation(IDEAL[:3], 4)
    with pytest.raises(AnalysisError, match="equal length"):
        cross_correlation(IDEAL, IDEAL[:50], 4)


def test_cycle_codes_keep_the_walking_code_unless_an_assisting_behaviour_ran() -> None:
    codes = np.array([[4, 3, 2, 1]] * 3 + [[5, 5, 5, 5]] * 2 + [[4, 6, 2, 1], [5, 5, 7, 5]]
                     + [[3, 2, 1, 4]])
    fired = np.array([1, 0, 0, 0, 0, 1, 0, 1], dtype=bool)
    cyc = cycle_codes(codes, fired)
    assert cyc.tolist() == [[4, 3, 2, 1], [4, 6, 7, 1]]


def test_cycle_codes_refuse_a_wrong_shape() -> None:
    with pytest.raises(AnalysisError, match="shape"):
        cycle_codes(np.zeros((5, 3)), np.zeros(5))


def test_the_staircase_fraction_counts_4_3_2_1_transitions() -> None:
    cyc = np.stack([IDEAL[:8]] * 4, axis=1)
    assert staircase_fraction(cyc).tolist() == [1.0] * 4
    cyc[4, 0] = 6
    assert staircase_fraction(cyc)[0] == pytest.approx(5 / 7)


def test_a_short_closed_loop_run_walks_forward_and_reports_its_figures() -> None:
    r = run("flat", duration_s=6.0, seed=1)
    assert r.codes.shape == (1200, 4) and r.fired.shape == (1200,)
    assert r.distance_m > 0.2 and r.speed_m_min > 2.0
    assert 0.0 < r.walking_quality <= 1.0
    assert sum(sum(c.values()) for c in r.counts().values()) == 4 * 1200
    assert "walking quality" in r.summary()
    assert r.learned_wci_ms is None


def test_the_loop_stops_after_the_asked_number_of_cpp_cycles() -> None:
    r = run("flat", cycles=5, seed=0)
    assert r.cycles == 5 and int(r.fired.sum()) == 5


def test_the_same_seed_gives_the_same_closed_loop_run() -> None:
    a = run("uneven", duration_s=4.0, seed=9)
    b = run("uneven", duration_s=4.0, seed=9)
    assert np.array_equal(a.codes, b.codes) and a.distance_m == b.distance_m
    assert run("uneven", duration_s=4.0, seed=10).distance_m != a.distance_m


def test_conflicting_loop_options_are_refused() -> None:
    with pytest.raises(ClosedLoopError, match="exactly one"):
        run("flat")
    with pytest.raises(ClosedLoopError, match="learner"):
        run("flat", duration_s=1, wci_ms=500, learn=True)
    with pytest.raises(ClosedLoopError, match="wci_ms"):
        run("flat", duration_s=1, wci_ms=0)


def test_fourphase_sim_prints_the_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert fourphase(["sim", "--duration", "3", "--seed", "2", "--terrain", "slope:2"]) == 0
    out = capsys.readouterr().out
    assert "speed" in out and "walking quality" in out and "Backward@1" in out


def test_fourphase_sim_refuses_an_unknown_terrain(capsys: pytest.CaptureFixture[str]) -> None:
    assert fourphase(["sim", "--terrain", "moon"]) == 2
    assert "unknown terrain" in capsys.readouterr().err


def test_fourphase_sim_records_a_session(tmp_path: Path) -> None:
    log = tmp_path / "s.mcap"
    assert fourphase(["sim", "--duration", "1", "--log", str(log)]) == 0
    from mcap.reader import make_reader

    with log.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {ch.topic for ch in summary.channels.values()}
    assert {"/state", "/cmd", "/observation"} <= topics


@pytest.mark.parametrize("argv", [["--duration", "0"], ["--duration", "nan"],
                                  ["--duration", "-3"]])
def test_fourphase_sim_refuses_a_bad_flag_before_it_creates_the_log(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / "s.mcap"
    with pytest.raises(SystemExit) as refused:
        fourphase(["sim", *argv, "--log", str(log)])
    assert refused.value.code == 2
    assert f"argument {argv[0]}: must be within" in capsys.readouterr().err
    assert not log.exists(), "the corrected command can use the same --log"


@pytest.mark.parametrize("command", [["sim"], ["run", "--no-rt"]], ids=" ".join)
@pytest.mark.parametrize("wci", ["0", "1", "4", "60001"])
def test_sim_and_run_refuse_a_wci_the_controller_cannot_keep_naming_the_range(
    command: list[str], wci: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / "s.mcap"
    assert fourphase([*command, "--wci", wci, "--duration", "1", "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        f"fourphase {command[0]}: --wci {wci}: the walking cycle interval must be within "
        f"5..60000 ms, got {wci}: from one control tick at tick_hz 200 (the CPP fires at most "
        "once a tick) to the robot description's limit of cpp.wci_ms")
    assert not log.exists(), "refused before anything is created"


@pytest.mark.parametrize("command", [["sim"], ["run", "--no-rt"], ["device", "serve"],
                                     ["firmware", "sim"]], ids=" ".join)
def test_a_negative_seed_is_refused_by_every_command_by_the_robot_files_rule(
    command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / "s.mcap"
    with pytest.raises(SystemExit) as refused:
        fourphase([*command, "--seed", "-3", "--duration", "1",
                   *(["--log", str(log)] if command[0] in ("sim", "run") else [])])
    assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "argument --seed: a seed is an integer within 0..9223372036854775807" in err
    assert "got -3" in err and not log.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_fourphase_sim_log_finishes_the_file_and_exits_128_plus_n(
    sig: signal.Signals, tmp_path: Path,
) -> None:
    from replay.reader import load_session

    log = tmp_path / "s.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "sim", "--duration", "3000",
                             "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while (not log.exists() or log.stat().st_size < 100_000) and time.monotonic() < deadline:
        time.sleep(0.1)  # recording: past the first flushes
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + sig, err
    assert f"stopped by {sig.name}" in err and f"session written to {log}" in err
    session = load_session(log)
    assert not session.truncated, "the file has its summary and index"
    assert session.topic("/summary")[-1][1] == {"stop_reason": f"stopped by {sig.name}"}
