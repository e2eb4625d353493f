"""The plant socket records and their conversions (pure, no simavr needed)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.exceptions import SimavrError
from hil.simavr.plant_wire import (
    IN_RECORD,
    OUT_RECORD,
    CoilRecord,
    DriveAverager,
    counts_to_mv,
    mv_to_counts,
    pack_in,
    pack_out,
    unpack_in,
    unpack_out,
)


def test_every_adc_count_survives_the_millivolt_round_trip() -> None:
    for counts in range(1024):
        assert mv_to_counts(counts_to_mv(counts)) == counts
    assert counts_to_mv(1023) <= 5000


def test_a_count_outside_ten_bits_is_refused() -> None:
    with pytest.raises(SimavrError, match="1024"):
        counts_to_mv(1024)


@given(st.integers(0, 2**63), st.lists(st.integers(0, 1000), min_size=32, max_size=32))
def test_out_records_round_trip(t_us: int, on: list[int]) -> None:
    rec = CoilRecord(t_us, tuple(on[:16]), tuple(on[16:]))
    assert unpack_out(pack_out(rec)) == rec


def test_records_have_the_documented_sizes() -> None:
    assert OUT_RECORD.size == 72
    assert IN_RECORD.size == 34
    mv, di = unpack_in(pack_in([0] * 15 + [1023], 0xABC))
    assert mv[15] == counts_to_mv(1023) and mv[0] == 0 and di == 0xABC


def test_a_short_record_is_refused_with_its_length() -> None:
    with pytest.raises(SimavrError, match="71 bytes"):
        unpack_out(bytes(71))
    with pytest.raises(SimavrError, match="12 bits"):
        pack_in([0] * 16, 1 << 12)


def _pwm(duty_ticks: int, period_ms: int, ms: int, contract: bool = False) -> CoilRecord:
    """One millisecond of a channel-0 PWM of `duty_ticks` ms per `period_ms` period."""
    on = 1000 if ms % period_ms < duty_ticks else 0
    ext = (0 if contract else on,) + (0,) * 15
    con = (on if contract else 0,) + (0,) * 15
    return CoilRecord(ms * 1000, ext, con)


def test_averaging_over_the_pwm_period_reports_the_duty_cycle() -> None:
    avg = DriveAverager(20)
    drive: tuple[float, ...] = ()
    for ms in range(100):
        drive = avg.push(_pwm(7, 20, ms))
    assert drive[0] == pytest.approx(0.35)
    for ms in range(100, 200):
        drive = avg.push(_pwm(13, 20, ms, contract=True))
    assert drive[0] == pytest.approx(-0.65)


def test_a_window_of_one_millisecond_passes_the_raw_drive() -> None:
    avg = DriveAverager(1)
    assert avg.push(_pwm(7, 20, 3))[0] == 1.0
    assert avg.push(_pwm(7, 20, 10))[0] == 0.0


def test_all_coils_off_for_a_whole_window_is_exactly_zero() -> None:
    avg = DriveAverager(20)
    for ms in range(60):
        avg.push(_pwm(3, 20, ms))
    drive: tuple[float, ...] = ()
    for ms in range(60, 80):
        drive = avg.push(CoilRecord(ms * 1000, (0,) * 16, (0,) * 16))
    assert drive == (0.0,) * 16


def test_a_window_below_one_millisecond_is_refused() -> None:
    with pytest.raises(SimavrError, match=">= 1 ms"):
        DriveAverager(0)
