"""Finished runs are kept as they finish and reused only by the same code for the same task."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from replay.experiment.plan import LimitSearch, Plan
from replay.experiment.runner import SerialRunner
from replay.experiment.store import RunStore, code_fingerprint, outcome_from_json, outcome_to_json
from replay.experiment.tasks import Outcome, Task, execute

LEARN = Task("learner", "flat", 101, 15, learn=True, learner=(("trace_lambda", 0.9),))
WALK = Task("terrain", "uneven", 102, 12)


@pytest.fixture(scope="module")
def outcomes() -> list[Outcome]:
    return [execute(LEARN), execute(WALK)]


def same(a: Outcome, b: Outcome) -> None:
    for f in dataclasses.fields(Outcome):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape
            assert np.array_equal(x, y), f.name
        else:
            assert x == y, f.name
            assert type(x) is type(y) or isinstance(x, float), f.name


def test_a_stored_run_reads_back_equal_to_the_run_field_for_field(
    outcomes: list[Outcome],
) -> None:
    for o in outcomes:
        code, back = outcome_from_json(outcome_to_json(o, "c0de"))
        assert code == "c0de"
        same(o, back)
    assert outcomes[0].q_iw is not None  # (the learning run's arrays are covered)


def test_a_kept_run_is_found_again_by_a_store_of_the_same_code_only(
    outcomes: list[Outcome], tmp_path: Path,
) -> None:
    RunStore(tmp_path, code="aaaa").put(outcomes[0])
    again = RunStore(tmp_path, code="aaaa")
    assert again.stored == 1
    got = again.get(LEARN)
    assert got is not None and got.digest == outcomes[0].digest and again.reused == 1
    other = RunStore(tmp_path, code="bbbb")
    assert other.get(LEARN) is None
    assert RunStore(tmp_path, code="aaaa").get(WALK) is None


@pytest.mark.parametrize("damage", ["truncated", "not json", "another format", "empty"])
def test_a_damaged_kept_run_is_not_reused_but_counted(
    outcomes: list[Outcome], tmp_path: Path, damage: str,
) -> None:
    store = RunStore(tmp_path, code="aaaa")
    store.put(outcomes[1])
    (path,) = tmp_path.glob("*.json")
    text = path.read_text()
    path.write_text({"truncated": text[: len(text) // 2], "not json": "\x00garbage",
                     "another format": json.dumps({**json.loads(text), "format": 99}),
                     "empty": ""}[damage])
    again = RunStore(tmp_path, code="aaaa")
    assert again.get(WALK) is None
    assert again.unusable == 1


def test_fresh_discards_every_kept_run(outcomes: list[Outcome], tmp_path: Path) -> None:
    RunStore(tmp_path, code="aaaa").put(outcomes[1])
    store = RunStore(tmp_path, code="aaaa", fresh=True)
    assert store.discarded == 1 and store.stored == 0 and store.get(WALK) is None


def test_a_store_that_cannot_write_says_so_once_and_the_runs_go_on(
    outcomes: list[Outcome], tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    store = RunStore(tmp_path / "runs", code="aaaa")
    (tmp_path / "runs").rmdir()
    (tmp_path / "runs").write_text("in the way")  # every write now fails
    store.put(outcomes[0])
    store.put(outcomes[1])
    assert store.kept == 0
    assert capsys.readouterr().err.count("cannot keep finished runs") == 1


def test_the_code_fingerprint_changes_when_a_source_file_changes(tmp_path: Path) -> None:
    for pkg in ("firmware_proto", "gateway", "hil"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "m.py").write_text("x = 1\n")
    (tmp_path / "replay" / "experiment").mkdir(parents=True)
    (tmp_path / "replay" / "experiment" / "tasks.py").write_text("")
    before = code_fingerprint(tmp_path)
    assert code_fingerprint(tmp_path) == before
    (tmp_path / "hil" / "m.py").write_text("x = 2\n")
    assert code_fingerprint(tmp_path) != before


class _Stop(Exception):
    pass


def test_a_stopped_limit_search_goes_on_from_its_kept_runs_to_the_same_probes(
    tmp_path: Path,
) -> None:
    plan = Plan(seeds=(101,), limit_cycles=12, bisection_steps=2)
    first = [t for t in plan.tasks() if t.group.startswith("limit:")]
    whole = SerialRunner().run(first, LimitSearch(plan), progress=False)

    search = LimitSearch(plan)
    seen = [0]

    def stop_after_four(o: Outcome) -> list[Task]:
        seen[0] += 1
        if seen[0] > 4:
            raise _Stop
        return list(search(o))

    store = RunStore(tmp_path, code="aaaa")
    with pytest.raises(_Stop):
        SerialRunner().run(first, stop_after_four, progress=False, store=store)
    assert store.kept == 4

    store = RunStore(tmp_path, code="aaaa")
    resumed = SerialRunner().run(first, LimitSearch(plan), progress=False, store=store)
    assert store.reused == 4
    assert {o.task: o.digest for o in resumed} == {o.task: o.digest for o in whole}
    assert store.kept == len(whole) - 4
