"""The closed loop walks bit for bit as it did before the performance work (golden digests).

The digests (:meth:`hil.closed_loop.RunResult.digest`: codes, firings, distance, falls, Q,
cycle states) were recorded on revision 0cfae9b, before the hot path of the controller and
the model was optimised, over several terrains and seeds, learning on and off, Sarsa(λ)
and grid refinement.  A change that alters any of them changes behaviour: if that is
intended (a model or controller change, not an optimisation), record them again with
``RECORD=1 .venv/bin/python -m pytest tests/model/test_bit_identity.py -s`` and say why
in the commit.
"""

from __future__ import annotations

import os

import pytest

from gateway.robot import load_robot
from hil.closed_loop import RunResult, run

pytestmark = pytest.mark.scenario

GOLDEN: dict[str, str] = {
    "flat|1|[('cycles', 60)]":
        "2a33a5538af5e275d4392b25f524ad3135492347d14e756a0535eb26b4db672c",
    "flat|7|[('cycles', 60)]":
        "af17dd03d7cc12a43e8038cc4a2b4b1a1b9fca7117d7e7a52bcf91a001b0b677",
    "incline|1|[('cycles', 60)]":
        "d18e1cccf7208a64d794a5e40f16c86151e866dfb381d26f4ba6e2600a865e1b",
    "incline|7|[('cycles', 60)]":
        "c62f0041ed0e29dc9859e84445851fc12c3d9097a812864c4f4676339bdeaaf9",
    "decline|1|[('cycles', 60)]":
        "c975a814b64679e4a6064d4f39777327febc6a87258b79ece494d33e6ee74fff",
    "decline|7|[('cycles', 60)]":
        "5fff3c99996a2884f15d6ef261c4a502c5a6bade25acc5fbf27fedb9f5b6f28f",
    "uneven|1|[('cycles', 60)]":
        "89716d019b2a4fbe63c28b73368eab3cd619d24579edffd822b7a4f60a8df910",
    "uneven|7|[('cycles', 60)]":
        "744df5647d699dad2200147cbd207ccdb575af6fd342eb8fa553e596fc8530fc",
    "obstacles:65|1|[('cycles', 60)]":
        "0742291e73aedf235b6f4ada4c5f557aea109488c6d0b60aef90343e0eb12521",
    "obstacles:65|7|[('cycles', 60)]":
        "c93e8a81562809143e6e37494a5e9751b563bd13e04a9ff7b718a98998578bf6",
    "slope:5.1|1|[('cycles', 60)]":
        "07284879d3a9404fa81feeed8351e9e8f1684f6f063d21ba41c4614d4310ff89",
    "slope:5.1|7|[('cycles', 60)]":
        "7a68832f0533caa769b16417c89d94b8df4567b63c4859fe4581fab236aa56d8",
    "flat|3|[('cycles', 300), ('learn', True)]":
        "ca94b2d724680eca12c50df0a10c6abd9ab80259be406d5e6bd2893ce5fa5ef2",
    "uneven|2|[('cycles', 200), ('learn', True)]":
        "9dae663a0b9a656fad20c9bb1aaabd23dd71101bcab4085bd82a5359147878e4",
    "flat|4|[('cycles', 80), ('wci_ms', 300)]":
        "bc3dbaa1e58f237fcb9bf2aa631a21653cc8527c9fb1fe0606008bcbbb24d332",
    "flat|4|[('cycles', 60), ('wci_ms', 600)]":
        "d8f43a64237bf6822e12c4de2ebc2333c65f4a2b67ba155262137b086e33988c",
    'lambda':
        "6f18db5c905b91f4587ccd0846e42881e96e8b7f7435b5678276b26a0a9bc3e1",
    'refine':
        "dced0a0122edf40000f5a1d6fabab9c5a2b8e6434be1b760712bcbb1cf8f88a5",
}

CASES: list[tuple[str, int, dict[str, int | bool]]] = [
    *((t, s, {"cycles": 60}) for t in ("flat", "incline", "decline", "uneven", "obstacles:65",
                                       "slope:5.1") for s in (1, 7)),
    ("flat", 3, {"cycles": 300, "learn": True}),
    ("uneven", 2, {"cycles": 200, "learn": True}),
    ("flat", 4, {"cycles": 80, "wci_ms": 300}),
    ("flat", 4, {"cycles": 60, "wci_ms": 600}),
]


def _key(terrain: str, seed: int, kw: dict[str, int | bool]) -> str:
    return f"{terrain}|{seed}|{sorted(kw.items())}"


def _learner_run(name: str) -> RunResult:
    over = {"trace_lambda": 0.9} if name == "lambda" else {"refine": True, "refine_every": 50}
    return run("flat", cycles=250, learn=True, seed=5, robot=load_robot().replace(learner=over))


@pytest.mark.parametrize(("terrain", "seed", "kw"), CASES, ids=[_key(*c) for c in CASES])
def test_a_run_walks_bit_for_bit_as_before_the_optimisation(
    terrain: str, seed: int, kw: dict[str, int | bool]
) -> None:
    digest = run(terrain, seed=seed, **kw).digest()  # type: ignore[arg-type]
    if os.environ.get("RECORD"):
        print(f"{_key(terrain, seed, kw)!r}: {digest!r},")
    assert digest == GOLDEN[_key(terrain, seed, kw)]


@pytest.mark.parametrize("name", ["lambda", "refine"])
def test_sarsa_lambda_and_refinement_learn_bit_for_bit_as_before(name: str) -> None:
    digest = _learner_run(name).digest()
    if os.environ.get("RECORD"):
        print(f"{name!r}: {digest!r},")
    assert digest == GOLDEN[name]


def test_the_digest_tells_runs_apart() -> None:
    a, b = run("flat", cycles=8, seed=1), run("flat", cycles=8, seed=2)
    assert a.digest() == run("flat", cycles=8, seed=1).digest()
    assert a.digest() != b.digest()
