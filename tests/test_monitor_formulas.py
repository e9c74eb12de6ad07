"""Monitor formulas (evrr_model.md §6) against the model and against the formulas written out
here independently (§3 ball-screw ratio, §4 CoM height and Jacobian for l1 = l2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from evrr_control.model import FixedRatio, FixedRatioParams, Leg
from evrr_control.monitor.formulas import (
    DEFAULT_MIN_RATIO,
    KneeMonitorModel,
    com_velocity,
    joint_power,
    joint_speed,
    joint_torque,
    jump_height,
    motor_torque,
    takeoff_energy,
)
from evrr_control.platform_params import default_platform
from hypothesis import given, settings
from hypothesis import strategies as st

PLATFORM = default_platform()
MODEL = KneeMonitorModel(PLATFORM.transmission, PLATFORM.leg, PLATFORM.kt,
                         PLATFORM.plant_params.g)
# The platform of §7, written out here (not read from the model).
R, S0, Q = 0.047, 0.259, 0.010
L1 = L2 = 0.42
M1, M2, M3 = 3.16, 1.77, 20.0
M = M1 + M2 + M3
G = 9.81
KT = 9.37 / 92.0


def ratio_paper(q2: float) -> float:
    """§3: k = 2 pi r (S0 + r) sin(theta) / (Q sqrt((S0+r)^2 + r^2 - 2 r (S0+r) cos(theta)))."""
    theta = q2 + math.pi
    return (2 * math.pi * R * (S0 + R) * math.sin(theta)
            / (Q * math.sqrt((S0 + R) ** 2 + R**2 - 2 * R * (S0 + R) * math.cos(theta))))


def com_height_paper(q2: float) -> float:
    """§4 for l1 = l2: y = C cos(q2/2) / M, C = a1 m1 + (l1 + a2) m2 + (l1 + l2) m3."""
    c = (L1 / 2) * M1 + (L1 + L2 / 2) * M2 + (L1 + L2) * M3
    return c * math.cos(q2 / 2) / M


def jacobian_paper(q2: float) -> float:
    c = (L1 / 2) * M1 + (L1 + L2 / 2) * M2 + (L1 + L2) * M3
    return -(c / (2 * M)) * math.sin(q2 / 2)


travel = st.floats(min_value=-2.8, max_value=-0.05)
currents = st.floats(min_value=-120.0, max_value=120.0)
speeds = st.floats(min_value=-600.0, max_value=600.0)


def test_constants_match_the_paper():
    assert PLATFORM.kt == pytest.approx(KT, rel=1e-12)
    assert MODEL.total_mass == pytest.approx(M)
    assert MODEL.g == pytest.approx(G)


@settings(max_examples=300, deadline=None)
@given(q2=travel, iq=currents, omega_m=speeds)
def test_joint_torque_is_kt_iq_k(q2, iq, omega_m):
    theta_m = float(PLATFORM.transmission.motor_angle(q2))
    s = MODEL.sample(0, theta_m, omega_m, iq)
    assert s.q2 == pytest.approx(q2, abs=1e-9)  # inverse map motor angle -> q2
    k = ratio_paper(q2)
    assert s.tau_j == pytest.approx(KT * iq * k, rel=1e-9, abs=1e-9)
    assert s.motor_torque == pytest.approx(KT * iq, rel=1e-12, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(q2=travel, iq=currents, omega_m=speeds)
def test_joint_power_is_tau_m_omega_m_and_tau_j_omega_j(q2, iq, omega_m):
    s = MODEL.sample(0, float(PLATFORM.transmission.motor_angle(q2)), omega_m, iq)
    assert s.power == pytest.approx(KT * iq * omega_m, rel=1e-12, abs=1e-9)
    # Inside the travel the guard is inactive (k >= 1.28 > min_ratio): P_J = tau_J omega_J.
    assert ratio_paper(q2) > DEFAULT_MIN_RATIO
    assert s.omega_j == pytest.approx(omega_m / ratio_paper(q2), rel=1e-9, abs=1e-9)
    assert s.power == pytest.approx(s.tau_j * s.omega_j, rel=1e-9, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(q2=st.floats(min_value=-0.05, max_value=0.0), omega_m=speeds, iq=currents,
       beyond=st.floats(min_value=0.0, max_value=0.2))
def test_no_inf_or_nan_near_the_straight_leg(q2, omega_m, iq, beyond):
    # Motor angles at and beyond the straight leg (a homing error): every output finite and
    # omega_J bounded by the guard.
    theta_m = float(PLATFORM.transmission.motor_angle(q2)) + beyond * 10.0
    s = MODEL.sample(0, theta_m, omega_m, iq)
    for v in (s.q2, s.omega_j, s.tau_j, s.power, s.com_velocity):
        assert math.isfinite(v)
    assert abs(s.omega_j) <= abs(omega_m) / DEFAULT_MIN_RATIO + 1e-9


def test_exactly_straight_leg_gives_finite_values():
    s = MODEL.sample(0, float(PLATFORM.transmission.motor_angle(0.0)), 300.0, 50.0)
    assert s.q2 == pytest.approx(0.0, abs=1e-6)
    assert s.omega_j == pytest.approx(300.0 / DEFAULT_MIN_RATIO)
    assert abs(s.com_velocity) < 1e-3  # J(0) = 0
    assert math.isfinite(s.tau_j)


def test_series_equals_the_scalar_path():
    q2 = np.linspace(-2.7, 0.0, 57)
    theta = np.asarray(PLATFORM.transmission.motor_angle(q2))
    omega = np.linspace(-400, 400, 57)
    iq = np.linspace(-92, 92, 57)
    series = MODEL.series(theta, omega, iq)
    for i in range(q2.size):
        s = MODEL.sample(0, float(theta[i]), float(omega[i]), float(iq[i]))
        for name in ("q2", "omega_j", "tau_j", "power", "com_velocity", "ratio"):
            assert series[name][i] == pytest.approx(getattr(s, name), rel=1e-9, abs=1e-9)


def test_com_velocity_is_the_time_derivative_of_the_com_height():
    # Along q2(t) = q0 + w t, d y_CoM / dt (finite difference of the §4 height) = J q2_dot.
    w = 3.0
    for q0 in (-2.2, -1.5, -0.8, -0.3):
        h = 1e-6
        dy_dt = (com_height_paper(q0 + w * h) - com_height_paper(q0 - w * h)) / (2 * h)
        theta_m = float(PLATFORM.transmission.motor_angle(q0))
        k = ratio_paper(q0)
        s = MODEL.sample(0, theta_m, w * k, 0.0)
        assert s.com_velocity == pytest.approx(dy_dt, rel=1e-6)
        assert s.com_velocity == pytest.approx(jacobian_paper(q0) * w, rel=1e-9)


@settings(max_examples=200, deadline=None)
@given(q2=st.floats(min_value=-2.5, max_value=-0.1), v=st.floats(min_value=0.0, max_value=5.0))
def test_height_formula(q2, v):
    # H = W / (M g) - y_s with W = 1/2 M v^2 + M g y(q2): the ballistic apex of the CoM
    # above its straight-leg height, v^2 / 2g + y(q2) - y(0).
    expected = v * v / (2 * G) + com_height_paper(q2) - com_height_paper(0.0)
    assert MODEL.height_at_takeoff(q2, v) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    w = takeoff_energy(M, G, com_height_paper(q2), v)
    assert w == pytest.approx(0.5 * M * v * v + M * G * com_height_paper(q2))
    assert jump_height(w, M, G, com_height_paper(0.0)) == pytest.approx(expected, abs=1e-12)


def test_elementary_functions_on_arrays_and_scalars():
    assert motor_torque(10.0, KT) == pytest.approx(10 * KT)
    assert joint_torque(2.0, 20.0) == 40.0
    assert joint_power(2.0, 100.0) == 200.0
    assert com_velocity(0.3, 2.0) == pytest.approx(0.6)
    k = np.array([25.0, 1.0, 0.0, -0.1])
    omega = np.array([50.0, 5.0, 5.0, 5.0])
    out = joint_speed(omega, k, 0.5)
    assert out == pytest.approx([2.0, 5.0, 10.0, -10.0])
    with pytest.raises(ValueError, match="min_ratio"):
        joint_speed(1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match=r"M=.*g="):
        jump_height(1.0, 0.0, G, 0.5)


def test_fixed_ratio_knee():
    leg = Leg(PLATFORM.leg.params)
    frr = KneeMonitorModel(FixedRatio(FixedRatioParams(k=22.0)), leg, KT, G)
    s = frr.sample(0, 22.0 * -1.0, 220.0, 92.0)  # motor angle 22 rad per joint rad from 0
    assert s.q2 == pytest.approx(-1.0)
    assert s.omega_j == pytest.approx(10.0)
    assert s.tau_j == pytest.approx(KT * 92.0 * 22.0)


def test_bad_model_arguments_are_rejected():
    with pytest.raises(ValueError, match="kt"):
        KneeMonitorModel(PLATFORM.transmission, PLATFORM.leg, 0.0, G)
    with pytest.raises(ValueError, match="min_ratio"):
        KneeMonitorModel(PLATFORM.transmission, PLATFORM.leg, KT, G, min_ratio=-1.0)
