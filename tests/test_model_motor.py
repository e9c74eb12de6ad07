"""Motor envelope and electrical view (evrr_model.md §5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from evrr_control.model import ModelParameterError, MotorModel, MotorParams, default_motor
from hypothesis import given, settings
from hypothesis import strategies as st

RPM = 2 * math.pi / 60


def test_default_is_tq_ilm8526_at_72v():
    p = default_motor()
    assert p.kt == pytest.approx(9.37 / 92.0)
    assert p.omega_high_loss == pytest.approx(3000 * RPM)
    assert p.omega_no_load == pytest.approx(4500 * RPM)
    assert p.rotor_inertia == pytest.approx(1.15e-4)
    assert p.pole_pairs == 10


def test_envelope_regions():
    m = MotorModel(default_motor())
    p = m.params
    w_break = p.p_peak / p.tau_peak
    # constant torque
    for w in np.linspace(0.0, w_break, 7):
        assert m.max_torque(w) == pytest.approx(p.tau_peak)
    # constant power between the break and the high-loss speed
    for w in np.linspace(w_break * 1.001, p.omega_high_loss, 7):
        assert m.max_torque(w) * w == pytest.approx(p.p_peak, rel=1e-9)
    # steep decline: below the constant-power line past the high-loss speed, zero at no-load
    for w in np.linspace(p.omega_high_loss * 1.01, p.omega_no_load * 0.999, 7):
        assert 0.0 < m.max_torque(w) * w < p.p_peak
    assert m.max_torque(p.omega_no_load) == 0.0
    assert m.max_torque(2 * p.omega_no_load) == 0.0
    assert m.max_torque(p.omega_no_load * 0.99) < 0.05 * p.tau_peak


def test_envelope_symmetric_vectorized_and_current_view():
    m = MotorModel(default_motor())
    w = np.linspace(-600, 600, 241)
    tau = m.max_torque(w)
    assert np.allclose(tau, tau[::-1])
    assert np.allclose(tau, [m.max_torque(float(x)) for x in w])
    assert np.allclose(m.max_current(w) * m.kt, tau)
    assert m.max_current(0.0) == pytest.approx(92.0)
    assert m.torque_from_current(92.0) == pytest.approx(9.37)
    assert m.current_from_torque(m.torque_from_current(37.0)) == pytest.approx(37.0)


def test_achievable_current_falls_below_command_late_in_burst():
    m = MotorModel(default_motor())
    assert m.achievable_current(92.0, 50.0) == pytest.approx(92.0)
    assert m.achievable_current(-92.0, -50.0) == pytest.approx(-92.0)
    late = m.achievable_current(92.0, 3200 * RPM)
    assert 0.0 < late < 0.5 * 92.0
    assert m.achievable_current(10.0, 100.0) == 10.0
    assert m.achievable_current(92.0, 5000 * RPM) == 0.0


def test_voltage_limit_meets_power_limit_at_high_loss_speed():
    m = MotorModel(default_motor())
    w_h = m.params.omega_high_loss
    assert m.voltage_limited_current(w_h) == pytest.approx(m.p_peak / (m.kt * w_h))
    assert m.voltage_limited_current(m.params.omega_no_load) == pytest.approx(0.0, abs=1e-9)
    # at the voltage limit the required terminal voltage equals the bus voltage
    i = m.max_current(0.5 * (w_h + m.params.omega_no_load))
    assert m.voltage_required(i, 0.5 * (w_h + m.params.omega_no_load)) == \
        pytest.approx(m.bus_voltage)
    assert m.electrical_speed(10.0) == pytest.approx(100.0)


@settings(max_examples=60, deadline=None)
@given(st.floats(1.0, 30.0), st.floats(10.0, 200.0), st.floats(200.0, 5000.0),
       st.floats(1.0, 3.0), st.floats(1.1, 2.0), st.floats(24.0, 96.0))
def test_any_valid_envelope_is_monotone_and_positive(tau, iq, power, f_high, f_nl, v):
    w_break = power / tau
    p = MotorParams(tau_peak=tau, iq_peak=iq, p_peak=power, omega_high_loss=w_break * f_high,
                    omega_no_load=w_break * f_high * f_nl, bus_voltage=v)
    m = MotorModel(p)
    w = np.linspace(0, p.omega_no_load * 1.1, 3001)
    t = m.max_torque(w)
    assert np.all(np.diff(t) <= 1e-12)
    assert np.all(t[w < p.omega_no_load] > 0)
    assert np.all(t[w >= p.omega_no_load] == 0)


def test_tabulated_envelope_interpolates():
    p = MotorParams(envelope_speeds=(0.0, 100.0, 200.0), envelope_torques=(10.0, 8.0, 0.0))
    m = MotorModel(p)
    assert m.max_torque(50.0) == pytest.approx(9.0)
    assert m.max_torque(-150.0) == pytest.approx(4.0)
    assert m.max_torque(250.0) == 0.0


@pytest.mark.parametrize("kwargs,field", [
    (dict(envelope_speeds=(0.0, 100.0, 200.0), envelope_torques=(10.0, 8.0, 9.0)),
     "envelope_torques[2]"),
    (dict(envelope_speeds=(0.0, 100.0, 50.0), envelope_torques=(10.0, 8.0, 1.0)),
     "envelope_speeds[2]"),
    (dict(envelope_speeds=(0.0, 100.0)), "envelope_torques"),
    (dict(omega_high_loss=100.0), "omega_high_loss"),  # below p_peak / tau_peak = 160 rad/s
    (dict(omega_no_load=300.0), "omega_no_load"),  # below omega_high_loss
    (dict(tau_peak=0.0), "tau_peak"),
    (dict(iq_peak=-1.0), "iq_peak"),
    (dict(p_peak=float("nan")), "p_peak"),
    (dict(rotor_inertia=-1e-4), "rotor_inertia"),
    (dict(pole_pairs=0), "pole_pairs"),
    (dict(bus_voltage=0.0), "bus_voltage"),
    (dict(phase_resistance=0.0), "phase_resistance"),
])
def test_bad_motor_params_name_the_field(kwargs, field):
    with pytest.raises(ModelParameterError) as err:
        MotorParams(**kwargs)
    assert err.value.field == field
    assert field in str(err.value)


def test_kt_override_and_given_resistance():
    m = MotorModel(MotorParams(kt_override=0.12, phase_resistance=0.3))
    assert m.kt == 0.12
    assert m.phase_resistance == 0.3
    w = np.linspace(0, 500, 1001)
    assert np.all(np.diff(m.max_torque(w)) <= 1e-12)
