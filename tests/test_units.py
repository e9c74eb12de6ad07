"""Elmo unit conversion: round trips, INTEGER16/INTEGER32 clamps and wraps, bad config."""

from __future__ import annotations

import math

import pytest
from evrr_drivers.drive import DriveConfigError as DriveConfigErrorFromDrive
from evrr_drivers.units import (
    DriveConfigError,
    ElmoUnits,
    PositionUnwrapper,
    counts_delta,
    wrap_int32,
)
from hypothesis import given
from hypothesis import strategies as st

RATED = st.floats(0.001, 1000.0)
INT16 = st.integers(-(2**15), 2**15 - 1)
INT32 = st.integers(-(2**31), 2**31 - 1)


def test_elmo_defaults_18_bit_encoder_and_rated_current_in_ma():
    u = ElmoUnits(30.0)
    assert u.counts_per_rev == 262144
    assert u.rated_current_ma == 30000
    assert u.rad_to_counts(2 * math.pi) == 262144
    assert u.amps_to_permille(30.0) == 1000
    assert u.amps_to_permille(92.0) == 3067
    assert ElmoUnits.from_rated_current_ma(30000) == u


def test_error_class_is_shared_with_drive_module():
    assert DriveConfigErrorFromDrive is DriveConfigError


@given(RATED, INT16)
def test_permille_round_trip_is_exact(rated, p):
    u = ElmoUnits(rated)
    assert u.amps_to_permille(u.permille_to_amps(p)) == p


@given(RATED, st.floats(-1.0, 1.0))
def test_amps_round_trip_within_half_a_permille(rated, fraction):
    u = ElmoUnits(rated)
    iq = fraction * u.max_current_a
    back = u.permille_to_amps(u.amps_to_permille(iq))
    assert abs(back - iq) <= 0.5 * rated / 1000.0 * (1 + 1e-9)


@given(RATED, st.floats(1.0001, 1e6))
def test_current_clamps_to_int16(rated, factor):
    u = ElmoUnits(rated)
    assert u.amps_to_permille(factor * u.max_current_a + rated) == 2**15 - 1
    assert u.amps_to_permille(-factor * u.max_current_a - rated) == -(2**15)


@given(st.integers(8, 30), INT32)
def test_counts_round_trip_is_exact(bits, c):
    u = ElmoUnits(10.0, bits)
    assert u.rad_to_counts(u.counts_to_rad(c)) == c
    assert u.rad_s_to_counts_s(u.counts_s_to_rad_s(c)) == c


@given(st.floats(-1000.0, 1000.0))
def test_angle_and_speed_round_trip_within_half_a_count(theta):
    u = ElmoUnits(10.0)
    half_count = math.pi / 2**18
    assert abs(u.counts_to_rad(u.rad_to_counts(theta)) - theta) <= half_count * (1 + 1e-9)
    assert abs(u.counts_s_to_rad_s(u.rad_s_to_counts_s(theta)) - theta) <= half_count * (1 + 1e-9)


def test_position_wraps_like_an_int32_counter_and_speed_clamps():
    u = ElmoUnits(10.0)
    one_count = 2 * math.pi / 2**18
    assert u.rad_to_counts((2**31) * one_count) == -(2**31)
    assert u.rad_to_counts((2**31 + 10) * one_count) == -(2**31) + 10
    assert u.rad_to_counts(-(2**31 + 1) * one_count) == 2**31 - 1
    assert u.rad_s_to_counts_s(1e12) == 2**31 - 1
    assert u.rad_s_to_counts_s(-1e12) == -(2**31)


@given(st.integers(-(2**40), 2**40))
def test_wrap_int32_matches_twos_complement(v):
    w = wrap_int32(v)
    assert -(2**31) <= w < 2**31
    assert (w - v) % 2**32 == 0


@given(INT32, st.integers(-(2**30), 2**30))
def test_counts_delta_and_unwrapper_across_the_wrap(start, step):
    new = wrap_int32(start + step)
    assert counts_delta(new, start) == step
    unwrap = PositionUnwrapper()
    assert unwrap.update(start) == start
    assert unwrap.update(new) == start + step


@pytest.mark.parametrize("value", [0.0, -1.0, 1e-4, 1001.0, math.nan, math.inf, True, "30", None])
def test_bad_rated_current(value):
    with pytest.raises(DriveConfigError, match=r"rated_current_a.*allowed.*\[0.001, 1000\] A"):
        ElmoUnits(value)


@pytest.mark.parametrize("bits", [7, 31, 18.0, True, None])
def test_bad_encoder_bits(bits):
    with pytest.raises(DriveConfigError, match=r"encoder_bits.*\[8, 30\]"):
        ElmoUnits(10.0, bits)


@pytest.mark.parametrize("ma", [0, -5, 2**32, 1.5])
def test_bad_rated_current_ma(ma):
    with pytest.raises(DriveConfigError, match="0x6075"):
        ElmoUnits.from_rated_current_ma(ma)


def test_units_that_do_not_add_up():
    u = ElmoUnits(1.0)  # 32767 per-mille of 1 A = 32.767 A
    u.check_representable("peak_current", 30.0)
    with pytest.raises(DriveConfigError, match=r"peak_current = 92.0.*32.767 A"):
        u.check_representable("peak_current", 92.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused(bad):
    u = ElmoUnits(10.0)
    for convert in (u.amps_to_permille, u.rad_to_counts, u.rad_s_to_counts_s):
        with pytest.raises(ValueError, match="not finite"):
            convert(bad)
