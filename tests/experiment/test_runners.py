"""The runners give the same outcomes wherever a run ran; bad options fail in one line.

The Dask tests start a ``distributed.LocalCluster`` bound to loopback (marker
``experiment``).
"""

from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from replay.exceptions import ExperimentError
from replay.experiment.plan import LIMITS, LimitSearch, Plan
from replay.experiment.runner import (
    DaskRunner,
    PoolRunner,
    SerialRunner,
    make_runner,
    parse_dask_address,
)
from replay.experiment.tasks import Outcome, Task

TASKS = [
    Task("terrain", "flat", 101, 12),
    Task("terrain", "uneven", 102, 12),
    Task("learn", "incline", 101, 15, learn=True),
    Task("learner", "flat", 103, 15, learn=True, learner=(("trace_lambda", 0.9),)),
]


def digests(outcomes: list) -> dict[Task, str]:  # type: ignore[type-arg]
    return {o.task: o.digest for o in outcomes}


@pytest.fixture(scope="module")
def in_process() -> dict[Task, str]:
    return digests(SerialRunner().run(TASKS, progress=False))


def test_a_local_pool_gives_the_runs_of_this_process_bit_for_bit(
    in_process: dict[Task, str],
) -> None:
    with PoolRunner(2) as pool:
        assert digests(pool.run(TASKS, progress=False)) == in_process


@pytest.mark.experiment
def test_a_dask_local_cluster_gives_the_runs_of_this_process_bit_for_bit(
    in_process: dict[Task, str],
) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        with DaskRunner(cluster.scheduler_address) as runner:
            assert runner.workers == 2
            assert digests(runner.run(TASKS, progress=False)) == in_process


@pytest.mark.experiment
def test_a_dask_scheduler_lost_halfway_is_reported_as_lost_without_a_traceback(
    capfd: pytest.CaptureFixture[str],
) -> None:
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None)

    def stop_the_scheduler(_: Outcome) -> list[Task]:
        cluster.close()
        return []

    try:
        with (pytest.raises(ExperimentError, match=r"lost the Dask scheduler at tcp://127\.0"
                                                   r"\.0\.1:\d+ after \d of the runs"),
              DaskRunner(cluster.scheduler_address, timeout_s=1.0) as runner):
            runner.run(TASKS, stop_the_scheduler, progress=False)
    finally:
        cluster.close()
    assert "Traceback" not in capfd.readouterr().err


def test_follow_ups_run_as_their_runs_finish_and_a_search_halves_its_bracket() -> None:
    plan = Plan(seeds=(101,), limit_cycles=12, bisection_steps=2)
    search = LimitSearch(plan)
    first = [t for t in plan.tasks() if t.group.startswith("limit:")]
    assert {t.group for t in first} == {f"limit:{lim.name}" for lim in LIMITS}
    out = SerialRunner().run(first, search, progress=False)
    # the top of the range; if it is not walked, two halvings
    assert len(out) == sum(1 if b.top_walked else 3 for b in search.state.values())
    assert not all(b.top_walked for b in search.state.values())
    for b in search.state.values():
        if not b.top_walked:
            assert len(b.probes) == 3 and b.lo <= b.estimate <= b.hi
            assert b.hi - b.lo == pytest.approx((b.limit.hi - b.limit.lo) / 4, abs=0.02)


@pytest.mark.parametrize("address", ["localhost", "tcp://", "http://1.2.3.4:80", "h:0",
                                     "h:99999"])
def test_a_malformed_dask_address_is_refused(address: str) -> None:
    with pytest.raises(ExperimentError, match="scheduler address"):
        parse_dask_address(address)


def test_a_dask_address_without_a_scheme_is_tcp() -> None:
    assert parse_dask_address("127.0.0.1:8786") == "tcp://127.0.0.1:8786"


def test_an_unreachable_dask_scheduler_is_reported_not_waited_for() -> None:
    with pytest.raises(ExperimentError, match="cannot reach the Dask scheduler"):
        DaskRunner("tcp://127.0.0.1:9", timeout_s=1.0)


@pytest.fixture
def not_a_scheduler(request: pytest.FixtureRequest) -> Iterator[str]:
    """A loopback port that accepts connections and then says ``request.param`` (bytes;
    ``b""``: nothing at all), as a firewall or another service on the port would."""
    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)
            if request.param:
                conn.sendall(request.param)

    threading.Thread(target=serve, daemon=True).start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    server.close()
    for conn in held:
        conn.close()


@pytest.mark.parametrize("not_a_scheduler", [b""], indirect=True)
def test_a_port_that_accepts_but_never_answers_is_reported_not_waited_for(
    not_a_scheduler: str,
) -> None:
    with pytest.raises(ExperimentError, match="does not answer as a scheduler"):
        DaskRunner(not_a_scheduler, timeout_s=1.0)


@pytest.mark.parametrize("not_a_scheduler", [b"SSH-2.0-OpenSSH_9.6\r\n" * 4], indirect=True)
def test_a_port_that_answers_in_another_protocol_fails_in_one_line(
    not_a_scheduler: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = fourphase(["experiment", "thesis", "--quick", "--no-progress",
                      "--out", str(tmp_path / "r"), "--dask", not_a_scheduler])
    err = capsys.readouterr().err
    assert code == 2
    assert "is not a Dask scheduler" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_workers_and_dask_together_are_refused() -> None:
    with pytest.raises(ExperimentError, match="not both"):
        make_runner(2, "tcp://127.0.0.1:8786")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "0"], "--seeds must be within 1..100"),
        (["--seeds", "101"], "--seeds must be within 1..100"),
        (["--seed-set", "development", "--seeds", "11"], "within 1..10"),
        (["--workers", "0"], "--workers must be at least 1"),
        (["--dask", "nowhere"], "expected a scheduler address"),
        (["--dask", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    ],
)
def test_bad_experiment_options_fail_in_one_line_without_a_traceback(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = fourphase(["experiment", "thesis", "--quick", "--no-progress",
                      "--out", str(tmp_path / "r"), *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_malformed_dask_address_creates_no_report_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = fourphase(["experiment", "thesis", "--quick", "--dask", "tcp://nowhere",
                      "--out", str(tmp_path / "r")])
    assert code == 2 and "expected a scheduler address" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_refused_dask_connection_fails_at_once_and_creates_no_report_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as s:  # a loopback port nothing listens on: the connect is refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    code = fourphase(["experiment", "thesis", "--quick", "--no-progress",
                      "--dask", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and time.monotonic() - t0 < 5, "not the 10 s timeout"
    assert err.strip() == (f"fourphase experiment thesis: cannot reach the Dask scheduler at "
                           f"tcp://127.0.0.1:{port}: the connection was refused (no scheduler "
                           "listens there: is it running, on that port?)")
    assert not (tmp_path / "r").exists()


def test_a_dask_address_whose_connect_is_not_answered_still_waits_its_timeout(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def unanswered(address: tuple[str, int], timeout: float) -> socket.socket:
        raise TimeoutError("timed out")

    monkeypatch.setattr("replay.experiment.runner.socket.create_connection", unanswered)
    with pytest.raises(ExperimentError, match=r"within 1 s: no answer to the connection"):
        DaskRunner("tcp://192.0.2.1:8786", timeout_s=1.0)


def test_an_unwritable_report_folder_is_refused_before_the_scheduler_is_asked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_runner(*_: object) -> None:
        raise AssertionError("the runner was made before --out was checked")

    monkeypatch.setattr("replay.experiment.cli.make_runner", no_runner)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = fourphase(["experiment", "thesis", "--quick", "--dask", "tcp://127.0.0.1:8786",
                      "--out", str(blocker / "r")])
    err = capsys.readouterr().err
    assert code == 2 and err.strip() == (
        f"fourphase experiment thesis: cannot write the report to --out {blocker / 'r'}: "
        f"{blocker} is a file, not a folder")


def test_an_existing_file_as_the_report_folder_is_said_to_be_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("precious")
    code = fourphase(["experiment", "thesis", "--quick", "--out", str(readme)])
    err = capsys.readouterr().err
    assert code == 2 and err.strip() == (
        f"fourphase experiment thesis: --out {readme} is a file, not a folder: give a folder "
        "for the report (it is made if missing)")
    assert readme.read_text() == "precious"


def test_an_unwritable_report_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = fourphase(["experiment", "thesis", "--quick", "--out", str(blocker / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "cannot write the report to --out" in err and "Traceback" not in err


def test_an_empty_report_folder_is_refused_not_taken_as_the_current_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        fourphase(["experiment", "thesis", "--quick", "--workers", "1", "--out", ""])
    assert exit_.value.code == 2
    assert "argument --out: expected a folder, got an empty name" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_a_disk_that_fills_while_the_runs_run_fails_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def disk_full(*_: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("replay.experiment.cli.run_thesis", lambda *_, **__: None)
    monkeypatch.setattr("replay.experiment.cli.build", disk_full)
    code = fourphase(["experiment", "thesis", "--quick", "--workers", "1",
                      "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert err.strip() == (f"fourphase experiment thesis: cannot write the report to --out "
                           f"{tmp_path / 'r'}: No space left on device")


def children(pid: int) -> set[int]:
    return {int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()}


def test_sigterm_stops_the_experiment_with_its_pool_not_leaving_the_workers_behind(
    tmp_path: Path,
) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "experiment", "thesis",
                             "--quick", "--workers", "2", "--no-progress",
                             "--out", str(tmp_path / "r")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while len(workers := children(proc.pid)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(workers) >= 2, "the pool never started"
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=30)  # (left-behind workers hold its pipes open)
        time.sleep(0.5)
    finally:
        left = {w for w in workers if Path(f"/proc/{w}").exists()}
        for w in left:  # (so that a failure does not leave them either)
            os.kill(w, signal.SIGKILL)
    assert not left
    assert proc.returncode == 128 + signal.SIGTERM
    assert err.strip() == "fourphase experiment thesis: stopped by SIGTERM"
