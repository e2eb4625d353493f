"""The AVR build: warnings are errors, the image fits the ATmega2560, and there is no heap."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from hil.simavr.board import FIRMWARE_DIR

pytestmark = pytest.mark.skipif(
    any(shutil.which(t) is None for t in ("make", "avr-gcc", "avr-size", "avr-nm")),
    reason="needs gcc-avr and avr-libc (apt-get install gcc-avr avr-libc)",
)

FLASH = 256 * 1024
RAM = 8 * 1024


def _build(build: Path, *args: str) -> Path:
    proc = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={build}", *args, "all"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return build / "firmware.elf"


def _sizes(elf: Path) -> tuple[int, int, int]:
    out = subprocess.run(["avr-size", str(elf)], capture_output=True, text=True,
                         check=True).stdout.splitlines()[1].split()
    return int(out[0]), int(out[1]), int(out[2])  # text, data, bss


def test_the_firmware_builds_and_fits_with_room_for_the_stack(tmp_path: Path) -> None:
    elf = _build(tmp_path)
    assert (tmp_path / "firmware.hex").stat().st_size > 0
    text, data, bss = _sizes(elf)
    assert text + data < FLASH // 4
    assert data + bss < RAM // 2, "static RAM must leave at least half of the 8 KiB for the stack"


def test_the_firmware_uses_no_heap(tmp_path: Path) -> None:
    elf = _build(tmp_path)
    symbols = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True,
                             check=True).stdout
    names = {line.split()[-1] for line in symbols.splitlines() if line.strip()}
    assert not names & {"malloc", "free", "calloc", "realloc", "__brkval"}


def test_the_115200_baud_variant_builds_too(tmp_path: Path) -> None:
    elf = _build(tmp_path, "BAUD=115200")
    assert elf.is_file()
