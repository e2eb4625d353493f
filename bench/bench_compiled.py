"""What compiling the hot path with mypyc would buy: replay and closed loop, side by side.

Issue 14 asks for replay >= 200x real time for a 200 Hz session on this 2-core machine;
pure Python reaches about 115x on a runner session (its raw link bytes checked, jobs=2)
and about 147x on a ``fourphase sim`` session (no raw bytes).  This benchmark measures
the obvious next lever instead of guessing at it:

1. it copies this checkout's tracked files into a temporary folder and makes the two
   edits mypyc 2.x needs there (it cannot compile ``@dataclass(slots=True)`` nor generic
   dataclasses: ``slots=True`` is dropped and the six classes of
   ``gateway/controller/framework.py`` lose their ``Generic[C, Out]`` parameters);
2. it compiles :data:`COMPILED` (the controller, the loop core, the codec, the replay's
   trace/re-run/wire check) with ``mypyc`` into C extensions in that copy;
3. alternately, each round in a fresh interpreter, it replays the same sessions with
   this tree and with the compiled copy (``jobs=2`` and ``jobs=1``), and runs the
   closed loop's 60 s flat walk, and prints x real time (median, min, max) and the
   paired ratios.  Every compiled replay must find no divergence from the session (which
   the pure code recorded) and every compiled walk must have the pure walk's digest: the
   compiled code is bit-exact or the benchmark stops.

    .venv/bin/python bench/bench_compiled.py [--seconds 30] [--rounds 5]

Needs a C compiler and the Python headers (mypyc ships with mypy).  It does not change
the checkout.  The sessions are the ones ``bench/bench_replay.py`` records (``--cache``).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

from bench_replay import record, seconds_of  # noqa: E402

#: the modules compiled, in the order of the replay's hot path
COMPILED = (
    "firmware_proto/crc.py", "firmware_proto/cobs.py", "firmware_proto/codec.py",
    "firmware_proto/expander.py",
    "gateway/controller/framework.py", "gateway/controller/behaviours.py",
    "gateway/controller/controller.py", "gateway/controller/cpp.py",
    "gateway/controller/learner.py", "gateway/controller/observation.py",
    "gateway/loop_core.py", "gateway/schemas.py",
    "replay/trace.py", "replay/rerun.py", "replay/engine.py", "replay/wire.py",
    "replay/verify.py",
)
_GENERIC = ("Stage", "Program", "Action", "Executor", "Behaviour", "Subsumption")

_REPLAY = """
import json, sys, time
from replay.rerun import replay_file
import gateway.controller.framework as fw
path, jobs = sys.argv[1], int(sys.argv[2])
replay_file(path, jobs=jobs)  # warm up imports and caches
t = time.perf_counter()
_, rep = replay_file(path, jobs=jobs)
wall = time.perf_counter() - t
print(json.dumps({"wall": wall, "steps": rep.steps, "diverged": sum(rep.counts.values()),
                  "compiled": fw.__file__.endswith(".so")}))
"""

_WALK = """
import hashlib, json, time
import numpy as np
from hil.closed_loop import run
import gateway.controller.framework as fw
run("flat", duration_s=2.0, seed=0)
t0 = time.perf_counter()
r = run("flat", duration_s=60.0, seed=1)
dt = time.perf_counter() - t0
h = hashlib.sha256(np.ascontiguousarray(r.codes, dtype=np.int8).tobytes())
h.update(np.asarray(r.fired, dtype=bool).tobytes())
h.update(repr((r.distance_m, r.falls, r.cycle_states)).encode())
print(json.dumps({"rate": r.n_ticks / dt, "digest": h.hexdigest(),
                  "compiled": fw.__file__.endswith(".so")}))
"""


def _patch(tree: Path) -> None:
    """The two source edits mypyc needs (in the copy only)."""
    for rel in COMPILED:
        p = tree / rel
        text = re.sub(r"(@dataclass\([^)]*?)(, slots=True|slots=True, |slots=True)",
                      r"\1", p.read_text())
        if rel.startswith("gateway/controller/"):
            names = "|".join(_GENERIC)
            text = re.sub(rf"\b({names})\[[A-Za-z_]+, [A-Za-z_]+\]", r"\1", text)
            text = re.sub(rf"class ({names})\(Generic\[C, Out\]\):", r"class \1:", text)
            text = text.replace('C = TypeVar("C")', "C = Any").replace(
                'Out = TypeVar("Out")', "Out = Any")
            if "C = Any" in text:
                text = text.replace("from typing import Generic, TypeVar",
                                    "from typing import Any")
        p.write_text(text)
    # the setuptools bundled with some venvs reads only the older table form of the licence
    pp = tree / "pyproject.toml"
    pp.write_text(pp.read_text().replace('license = "MIT"', 'license = {text = "MIT"}'))


def build(tree: Path) -> float:
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files"], check=True,
                           capture_output=True, text=True).stdout.split()
    for rel in files:
        src = ROOT / rel
        if src.is_file():
            dst = tree / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    _patch(tree)
    mypyc = Path(sys.executable).parent / "mypyc"
    t = time.perf_counter()
    out = subprocess.run([str(mypyc), *COMPILED], cwd=tree, capture_output=True, text=True,
                         check=False)
    if out.returncode != 0:
        raise SystemExit("mypyc failed:\n" + (out.stdout + out.stderr)[-4000:])
    return time.perf_counter() - t


def _child(tree: Path, code: str, *args: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=tree, check=False,
                         capture_output=True, text=True,
                         env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})
    if out.returncode != 0:
        raise SystemExit(f"child in {tree} failed:\n{out.stderr[-3000:]}")
    d: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return d


def _line(label: str, pure: list[float], comp: list[float]) -> str:
    ratios = [c / p for p, c in zip(pure, comp, strict=True)]
    return (f"{label:<24} pure median {statistics.median(pure):6.1f} "
            f"(min {min(pure):6.1f} max {max(pure):6.1f})   compiled median "
            f"{statistics.median(comp):6.1f} (min {min(comp):6.1f} max {max(comp):6.1f})   "
            f"ratio {statistics.median(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the run session")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/fourphase-bench"))
    args = ap.parse_args()
    sessions = record(args.cache, args.seconds, False)
    cases = [(f"run {args.seconds:g} s", sessions[f"run {args.seconds:g} s"]),
             ("sim 200 s", sessions["sim 200 s"])]
    with tempfile.TemporaryDirectory(prefix="fourphase-mypyc-") as tmp:
        tree = Path(tmp)
        secs = build(tree)
        print(f"compiled {len(COMPILED)} modules with mypyc in {secs:.0f} s", flush=True)
        rows: dict[str, tuple[list[float], list[float]]] = {}
        for r in range(args.rounds):
            order = (ROOT, tree) if r % 2 == 0 else (tree, ROOT)
            for name, path in cases:
                dur = seconds_of(path)
                for jobs in (2, 1):
                    label = f"replay {name} jobs={jobs}"
                    pure, comp = rows.setdefault(label, ([], []))
                    for t in order:
                        d = _child(t, _REPLAY, str(path), str(jobs))
                        if d["compiled"] != (t == tree):
                            raise SystemExit(f"{t}: compiled={d['compiled']}, not as built")
                        if d["diverged"]:
                            raise SystemExit(f"{label}: {d['diverged']} divergences in {t}")
                        (comp if t == tree else pure).append(dur / float(str(d["wall"])))
            pure, comp = rows.setdefault("closed loop 60 s flat", ([], []))
            digests = set()
            for t in order:
                d = _child(t, _WALK)
                digests.add(str(d["digest"]))
                (comp if t == tree else pure).append(float(str(d["rate"])) / 200)
            if len(digests) != 1:
                raise SystemExit("the compiled closed loop walks differently: not bit-exact")
            print(f"round {r + 1}/{args.rounds} done", flush=True)
    print("x real time (200 Hz), each round in fresh processes, pure and compiled alternately:")
    for label, (pure, comp) in rows.items():
        print(_line(label, pure, comp))
    print("every compiled replay matched its session bit for bit; every compiled walk had "
          "the pure walk's digest")
    return 0


if __name__ == "__main__":
    sys.exit(main())
