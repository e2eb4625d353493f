"""The firmware's host-native C tests (codec vs golden vectors, fuzz, core), run by make."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from hil.simavr.board import FIRMWARE_DIR

pytestmark = pytest.mark.skipif(
    shutil.which("make") is None or shutil.which("cc") is None,
    reason="needs make and a C compiler (apt-get install build-essential)",
)


def test_the_c_unit_and_fuzz_tests_pass_against_the_golden_vectors() -> None:
    proc = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE_DIR), "test"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    results = re.findall(r"^(codec|device): (\d+) passed, (\d+) failed$", out, re.M)
    assert {name for name, _, _ in results} == {"codec", "device"}, out
    for name, passed, failed in results:
        assert int(failed) == 0, f"{name}: {out}"
        assert int(passed) >= 7, f"{name} ran only {passed} tests"
