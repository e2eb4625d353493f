"""spec.md is the one source of truth: the figures it quotes agree with the code."""

from __future__ import annotations

import re
from pathlib import Path

from firmware_proto import SCHEMA_HASHES
from firmware_proto.linkrate import link_max_rate_hz

SPEC = (Path(__file__).resolve().parents[2] / "firmware_proto" / "spec.md").read_text()
F_CPU = 16_000_000


def test_the_spec_quotes_the_schema_hash_of_every_version() -> None:
    quoted = {int(minor): int(h, 16) for minor, h in
              re.findall(r"^\| 1\.(\d) \| \*\*0x([0-9A-F]{8})\*\* \|", SPEC, re.M)}
    assert quoted == SCHEMA_HASHES


def test_the_spec_link_budget_table_is_what_linkrate_computes() -> None:
    rows = re.findall(r"^\s*\| ([\d ]+) \| (\d+) Hz \| (\d+) Hz", SPEC, re.M)
    assert len(rows) == 3
    for baud_text, full, compact in rows:
        baud = int(baud_text.replace(" ", ""))
        ubrr = (F_CPU + 4 * baud) // (8 * baud) - 1  # U2X, as avr/main.c
        bps = F_CPU // (8 * (ubrr + 1))
        assert (int(full), int(compact)) == (link_max_rate_hz(bps, 0, 500),
                                             link_max_rate_hz(bps, 1, 500)), baud
