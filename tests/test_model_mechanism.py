"""Mechanism (evrr_model.md §3): ball screw on a crank and the fixed ratio."""

from __future__ import annotations

import math

import numpy as np
import pytest
from evrr_control.model import (
    BallScrewCrank,
    BallScrewParams,
    FixedRatio,
    FixedRatioParams,
    Homing,
    ModelParameterError,
    Transmission,
    make_transmission,
)
from hypothesis import given, settings
from hypothesis import strategies as st

radius = st.floats(0.01, 0.1)
offset = st.floats(0.05, 0.4)
lead = st.floats(0.002, 0.02)
assembly = st.floats(-0.05, 0.05)


def screw(r: float, s0: float, q: float, d: float = 0.0, homing: Homing | None = None):
    return BallScrewCrank(BallScrewParams(r=r, S0=s0, Q=q, delta_theta=d), homing)


def actuator_length(r: float, s0: float, theta):
    """Independent law-of-cosines length of the actuator (frame pivot at S0 + r, pin at r)."""
    pivot = np.array([s0 + r, 0.0])
    pin = np.stack([r * np.cos(theta), r * np.sin(theta)])
    return np.hypot(pin[0] - pivot[0], pin[1] - pivot[1])


@settings(max_examples=60, deadline=None)
@given(radius, offset, lead, assembly, st.floats(-2.9, -0.1))
def test_ratio_is_lead_scaled_stroke_derivative(r, s0, q, d, q2):
    m = screw(r, s0, q, d)
    theta = q2 + math.pi - d
    eps = 1e-6
    dL = (actuator_length(r, s0, theta + eps) - actuator_length(r, s0, theta - eps)) / (2 * eps)
    assert m.ratio(q2) == pytest.approx(2 * math.pi / q * dL, rel=1e-6, abs=1e-9)
    assert m.stroke(q2) == pytest.approx(actuator_length(r, s0, theta), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(radius, offset, lead, assembly, st.floats(-2.9, -0.1))
def test_ratio_derivative_matches_finite_difference(r, s0, q, d, q2):
    m = screw(r, s0, q, d)
    eps = 1e-6
    fd = (m.ratio(q2 + eps) - m.ratio(q2 - eps)) / (2 * eps)
    assert m.ratio_derivative(q2) == pytest.approx(fd, rel=1e-5, abs=1e-5)
    k, kp = m.ratio_and_derivative(q2)
    assert (k, kp) == pytest.approx((m.ratio(q2), m.ratio_derivative(q2)), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(radius, offset, lead, assembly)
def test_peak_ratio_where_actuator_is_perpendicular_to_crank(r, s0, q, d):
    m = screw(r, s0, q, d)
    k_max, q_peak = m.peak_ratio
    assert k_max == pytest.approx(2 * math.pi * r / q, rel=1e-12)
    assert math.cos(q_peak + math.pi - d) == pytest.approx(r / (s0 + r), rel=1e-9)
    grid = np.linspace(-math.pi + d + 1e-4, d - 1e-4, 20001)
    k = m.ratio(grid)
    assert k.max() <= k_max * (1 + 1e-12)
    assert grid[np.argmax(k)] == pytest.approx(q_peak, abs=5e-4)
    assert m.ratio(q_peak) == pytest.approx(k_max, rel=1e-9)
    # S0 > 0 puts the peak in the deep-flexion half of the range
    assert -math.pi + d < q_peak < -math.pi / 2 + d


def test_peak_ratio_property_is_also_callable():
    m = screw(0.047, 0.15, 0.01)
    assert m.peak_ratio() == m.peak_ratio


def test_spec_example():
    m = screw(0.047, 0.150, 0.010)
    k_max, q_peak = m.peak_ratio
    assert k_max == pytest.approx(29.5, abs=0.05)
    assert q_peak == pytest.approx(-1.81, abs=0.005)
    assert m.ratio(-0.5) == pytest.approx(11.7, abs=0.05)


def test_ratio_vanishes_at_the_ends_and_is_positive_inside():
    m = screw(0.047, 0.259, 0.010)
    assert m.ratio(0.0) == pytest.approx(0.0, abs=1e-12)
    assert m.ratio(-math.pi) == pytest.approx(0.0, abs=1e-12)
    assert np.all(m.ratio(np.linspace(-3.1, -0.01, 500)) > 0)


@settings(max_examples=60, deadline=None)
@given(radius, offset, lead, assembly, st.floats(-50.0, 50.0), st.floats(-3.0, -0.05),
       st.floats(-3.0, -0.05))
def test_inverse_map_round_trips_with_homing(r, s0, q, d, ref, q_ref, q2):
    m = screw(r, s0, q, d, Homing(motor_angle_ref=ref, q2_ref=q_ref))
    assert m.motor_angle(q_ref) == pytest.approx(ref, abs=1e-9)
    assert m.joint_angle(m.motor_angle(q2)) == pytest.approx(q2, abs=1e-7)
    # motor -> joint -> motor, over the reachable motor range
    theta_m = np.linspace(m.motor_angle(-3.0), m.motor_angle(-0.05), 50)
    assert np.allclose(m.motor_angle(m.joint_angle(theta_m)), theta_m, atol=1e-7)


def test_motor_angle_rises_with_extension_and_integrates_the_ratio():
    m = screw(0.047, 0.259, 0.010, homing=Homing(3.0, -1.0))
    q = np.linspace(-2.8, -0.05, 4001)
    theta_m = m.motor_angle(q)
    assert np.all(np.diff(theta_m) > 0)
    k = m.ratio(q)
    integral = np.concatenate([[0], np.cumsum(0.5 * (k[1:] + k[:-1]) * np.diff(q))])
    assert np.allclose(theta_m - theta_m[0], integral, atol=1e-4)


def test_vectorized_equals_scalar():
    m = screw(0.05, 0.2, 0.008, 0.02, Homing(1.0, -0.5))
    q = np.linspace(-3.0, -0.05, 17)
    for fn in (m.ratio, m.ratio_derivative, m.motor_angle, m.stroke, m.stroke_derivative):
        vec = fn(q)
        assert isinstance(vec, np.ndarray)
        assert np.allclose(vec, [fn(float(x)) for x in q], rtol=1e-13, atol=1e-13)
    th = m.motor_angle(q)
    assert np.allclose(m.joint_angle(th), [m.joint_angle(float(x)) for x in th])
    assert isinstance(m.ratio(-1.0), float)


def test_stroke_outside_range_is_clipped_not_nan():
    m = screw(0.047, 0.259, 0.010)
    assert m.q2_from_stroke(10.0) == pytest.approx(0.0)
    assert m.q2_from_stroke(0.0) == pytest.approx(-math.pi)
    assert np.all(np.isfinite(m.joint_angle(np.array([-1e4, 1e4]))))


def test_joint_speed_is_guarded_at_straight_leg():
    m = screw(0.047, 0.259, 0.010)
    w = m.joint_speed(0.0, 100.0)
    assert math.isfinite(w) and w > 0
    arr = m.joint_speed(np.array([0.0, -1.0]), np.array([100.0, 100.0]))
    assert np.all(np.isfinite(arr))
    assert arr[1] == pytest.approx(100.0 / m.ratio(-1.0))


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 60.0), st.floats(-20.0, 20.0), st.floats(-3.0, 0.0), st.floats(-3.0, 0.0))
def test_fixed_ratio_is_the_degenerate_mechanism(k, ref, q_ref, q2):
    m = FixedRatio(FixedRatioParams(k=k), Homing(ref, q_ref))
    assert m.ratio(q2) == k
    assert m.ratio_derivative(q2) == 0.0
    assert m.motor_angle(q2) == pytest.approx(k * (q2 - q_ref) + ref, abs=1e-9)
    assert m.joint_angle(m.motor_angle(q2)) == pytest.approx(q2, abs=1e-9)
    assert np.all(m.ratio(np.array([q2, q_ref])) == k)


def test_both_mechanisms_share_the_protocol():
    for params, cls in ((BallScrewParams(0.047, 0.259, 0.01), BallScrewCrank),
                        (FixedRatioParams(22.0), FixedRatio)):
        t = make_transmission(params)
        assert isinstance(t, cls)
        assert isinstance(t, Transmission)
    with pytest.raises(ModelParameterError):
        make_transmission(object())  # type: ignore[arg-type]


@pytest.mark.parametrize("kwargs,field", [
    (dict(r=0.0, S0=0.2, Q=0.01), "r"),
    (dict(r=0.05, S0=-0.2, Q=0.01), "S0"),
    (dict(r=0.05, S0=0.2, Q=0.0), "Q"),
    (dict(r=0.05, S0=0.2, Q=0.01, delta_theta=2.0), "delta_theta"),
])
def test_bad_ball_screw_params_name_the_field(kwargs, field):
    with pytest.raises(ModelParameterError) as err:
        BallScrewParams(**kwargs)
    assert err.value.field == field
    assert field in str(err.value)


def test_bad_homing_and_fixed_ratio():
    with pytest.raises(ModelParameterError, match="q2_ref"):
        Homing(0.0, 0.5)
    with pytest.raises(ModelParameterError, match="k"):
        FixedRatioParams(k=-3.0)
