"""The simplified explosive-jump model (evrr_control.model.takeoff): the three implementations
agree, the step converges, energy and momentum balance, and designs that cannot jump say why
(never NaN)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from evrr_control.model import (
    BallScrewCrank,
    BallScrewParams,
    FixedRatioParams,
    Leg,
    LegParams,
    ModelParameterError,
    MotorModel,
    MotorParams,
    default_motor,
    fullscale_leg,
    make_transmission,
)
from evrr_control.model.takeoff import (
    FAIL_RATIO,
    FAIL_START,
    FAIL_STATIC_LOAD,
    FAIL_TIMEOUT,
    TAKEOFF_ANGLE,
    TAKEOFF_MOTOR_SPEED,
    TAKEOFF_RATIO_ZERO,
    BallScrewRatio,
    LegCoefficients,
    MotorEnvelope,
    simulate_jump,
    simulate_jump_scalar_reference,
)
from evrr_control.model.takeoff_batch import DesignBatch, simulate_jump_batch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

STUDY = Path(__file__).resolve().parents[1] / "config" / "design_study_fullscale.yaml"
LEG = fullscale_leg()
MOTOR = default_motor()
G = 9.81
ANGLES = (-2.6180, -2.2689, -1.9199)

ball_screws = st.builds(BallScrewParams, r=st.floats(0.02, 0.08), S0=st.floats(0.08, 0.3),
                        Q=st.floats(0.005, 0.02), delta_theta=st.floats(-0.1, 0.1))
fixed_ratios = st.builds(FixedRatioParams, k=st.floats(3.0, 70.0))
legs = st.builds(LegParams, l1=st.floats(0.3, 0.55), l2=st.floats(0.3, 0.55),
                 m1=st.floats(1.0, 6.0), m2=st.floats(1.0, 8.0), m3=st.floats(8.0, 30.0))
knee_start = st.floats(-2.9, -1.2)
RESULT_FIELDS = ("w_takeoff", "height", "t_takeoff", "q2_takeoff", "com_velocity_takeoff")
# The energy is well conditioned; the event's time and state are not when the margin meets zero
# almost tangentially (a design that barely jumps, the motor creeping to its no-load speed):
# there rounding differences between the implementations move the located root (seen: 2.9e-9 s,
# 2.3e-8 rad, 2.8e-8 m/s for k = 60 on a marginal leg). 1e-6 is still a thousandth of a step.
FIELD_TOL = {"w_takeoff": 1e-9, "height": 1e-9, "t_takeoff": 1e-6, "q2_takeoff": 1e-6,
             "com_velocity_takeoff": 1e-6}


def _assert_same(batch: dict, i: int, res) -> None:
    assert int(batch["status"][i]) == res.status, (batch["status"][i], res.reason)
    assert bool(batch["can_jump"][i]) == res.can_jump
    for name in RESULT_FIELDS:
        assert batch[name][i] == pytest.approx(getattr(res, name),
                                               abs=FIELD_TOL[name]), name


# ------------------------------------------------------------------ the three implementations
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(design=st.one_of(ball_screws, fixed_ratios), leg=legs, q2_0=knee_start)
@example(design=FixedRatioParams(k=60.0),  # the near-tangential event of FIELD_TOL
         leg=LegParams(l1=0.5, l2=0.359375, m1=6.0, m2=1.0, m3=13.0), q2_0=-2.0)
def test_batch_scalar_and_reference_agree(design, leg, q2_0):
    dt = 1e-3
    model = simulate_jump(make_transmission(design), leg, MOTOR, q2_0, dt=dt)
    ref = simulate_jump_scalar_reference(design, leg, MOTOR, q2_0, dt=dt)
    numpy_only = simulate_jump_batch([design], leg, MOTOR, q2_0, dt=dt, scalar_tail=0)
    default = simulate_jump_batch([design], leg, MOTOR, q2_0, dt=dt)
    assert model.status == ref.status
    for name in RESULT_FIELDS:
        assert getattr(model, name) == pytest.approx(getattr(ref, name),
                                                     abs=FIELD_TOL[name]), name
        assert np.isfinite(getattr(model, name))
    _assert_same(numpy_only, 0, ref)
    _assert_same(default, 0, ref)


def test_lock_step_batch_matches_reference_design_by_design():
    """Many designs finishing at different steps (and some never starting): the masking and
    compaction of the lock-step batch must keep every design's own result."""
    rng = np.random.default_rng(7)
    designs = ([BallScrewParams(r=rng.uniform(0.02, 0.08), S0=rng.uniform(0.08, 0.3), Q=0.01,
                                delta_theta=rng.uniform(-0.08, 0.08)) for _ in range(60)]
               + [FixedRatioParams(k=rng.uniform(3.0, 70.0)) for _ in range(30)])
    q2_0 = rng.choice(ANGLES, len(designs))
    batch = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=1e-3, scalar_tail=0,
                                chunk_size=37)
    statuses = set()
    for i, d in enumerate(designs):
        ref = simulate_jump_scalar_reference(d, LEG, MOTOR, float(q2_0[i]), dt=1e-3)
        _assert_same(batch, i, ref)
        statuses.add(ref.status)
    # the sample exercises several outcomes, not only one path
    assert {TAKEOFF_ANGLE, TAKEOFF_MOTOR_SPEED, FAIL_STATIC_LOAD} <= statuses


def test_streamed_designs_keep_their_own_clock():
    """With a narrow working set, designs start at different steps as others finish; each
    must still time out (and take off) on its own clock, as in the scalar loop."""
    rng = np.random.default_rng(5)
    designs = [FixedRatioParams(k=rng.uniform(12.0, 40.0)) for _ in range(40)]
    q2_0 = rng.choice(ANGLES, len(designs))
    t_max = 0.25  # some take off before, some not
    batch = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=1e-3, t_max=t_max,
                                chunk_size=6, scalar_tail=0)
    statuses = []
    for i, d in enumerate(designs):
        ref = simulate_jump_scalar_reference(d, LEG, MOTOR, float(q2_0[i]), dt=1e-3,
                                             t_max=t_max)
        _assert_same(batch, i, ref)
        statuses.append(ref.status)
    assert FAIL_TIMEOUT in statuses and TAKEOFF_MOTOR_SPEED in statuses


def test_tabulated_motor_envelope_agrees_across_implementations():
    motor = MotorParams(envelope_speeds=(0.0, 150.0, 300.0, 420.0),
                        envelope_torques=(9.0, 9.0, 4.5, 1.0))
    for design in (BallScrewParams(r=0.047, S0=0.15, Q=0.01), FixedRatioParams(k=20.0)):
        ref = simulate_jump_scalar_reference(design, LEG, motor, -2.2689, dt=5e-4)
        model = simulate_jump(make_transmission(design), LEG, motor, -2.2689, dt=5e-4)
        batch = simulate_jump_batch([design], LEG, motor, -2.2689, dt=5e-4, scalar_tail=0)
        assert ref.can_jump
        assert model.height == pytest.approx(ref.height, abs=1e-9)
        _assert_same(batch, 0, ref)


def test_single_precision_batch_is_within_a_hundredth_of_a_millimetre():
    """dtype=float32 (the optimizer's screening pass): same outcomes, heights within 1e-4 m."""
    rng = np.random.default_rng(13)
    n = 2000
    designs = DesignBatch.ball_screw(rng.uniform(0.025, 0.075, n), rng.uniform(0.1, 0.25, n),
                                     0.01, rng.uniform(-0.0524, 0.0524, n))
    q2_0 = rng.choice(ANGLES, n)
    double = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=5e-4)
    single = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=5e-4, dtype=np.float32)
    assert np.mean(single["status"] == double["status"]) > 0.995
    same = single["status"] == double["status"]
    assert np.max(np.abs(single["height"] - double["height"])[same]) < 1e-4
    assert np.all(np.isfinite(single["height"]))
    with pytest.raises(ModelParameterError, match="dtype"):
        simulate_jump_batch(designs, LEG, MOTOR, q2_0, dtype=np.int32)


# ------------------------------------------------------------------ closed forms vs the model
@settings(max_examples=50, deadline=None)
@given(design=ball_screws, q2=st.floats(-3.1, -0.01))
def test_batch_ratio_matches_the_mechanism(design, q2):
    expected = BallScrewCrank(design).ratio(q2)
    assert BallScrewRatio(design).ratio_c(math.cos(q2 / 2)) == pytest.approx(expected, abs=1e-9)
    batch = DesignBatch.from_params([design])
    assert batch.ratio(np.array([q2]))[0] == pytest.approx(expected, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(leg=legs, q2=st.floats(-3.0, -0.02))
def test_leg_closed_form_matches_the_leg_model(leg, q2):
    ref = Leg(leg)
    coeffs = LegCoefficients(leg)
    c = math.cos(q2 / 2)
    assert coeffs.height(q2) == pytest.approx(ref.com_height(q2), abs=1e-12)
    assert coeffs.jacobian(q2) == pytest.approx(ref.com_jacobian(q2), abs=1e-12)
    inv_j, rate = coeffs.stance_c(c)
    assert 1.0 / inv_j == pytest.approx(ref.com_jacobian(q2), rel=1e-9)
    # dc/dt = -1/2 sin(q2/2) dq2/dt, dq2/dt = v / J
    assert rate == pytest.approx(-0.5 * math.sin(q2 / 2) / ref.com_jacobian(q2), rel=1e-9)


def test_motor_envelope_matches_the_motor_model():
    omega = np.linspace(-600.0, 600.0, 4001)
    for params in (MOTOR, MotorParams(p_peak=1200.0, omega_no_load=400.0),
                   MotorParams(envelope_speeds=(0.0, 200.0, 350.0),
                               envelope_torques=(8.0, 6.0, 0.5))):
        model, env = MotorModel(params), MotorEnvelope(params)
        expected = np.asarray(model.max_torque(omega))
        with np.errstate(divide="ignore"):
            np.testing.assert_allclose(env.torque_array(omega), expected, atol=1e-9)
        np.testing.assert_allclose([env.torque(float(w)) for w in omega], expected, atol=1e-9)


# ------------------------------------------------------------------ step-size convergence
def test_halving_the_study_step_changes_heights_by_under_a_millimetre():
    import yaml

    dt = yaml.safe_load(STUDY.read_text())["simulation"]["dt_s"]
    rng = np.random.default_rng(11)
    n = 400
    evrr = DesignBatch.ball_screw(rng.uniform(0.025, 0.075, n), rng.uniform(0.1, 0.25, n), 0.01,
                                  rng.uniform(-0.0524, 0.0524, n))
    frr = DesignBatch.fixed_ratio(rng.uniform(5.0, 60.0, n))
    q2_0 = rng.choice(ANGLES, n)
    for designs in (evrr, frr):
        coarse = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=dt)
        fine = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=dt / 2)
        np.testing.assert_array_equal(coarse["status"], fine["status"])
        assert coarse["can_jump"].sum() > n // 2
        assert np.max(np.abs(coarse["height"] - fine["height"])) < 1e-3
    # and the error really shrinks with the step (the test could see a non-converging scheme)
    design = BallScrewParams(r=0.047, S0=0.15, Q=0.01)
    h = [simulate_jump_scalar_reference(design, LEG, MOTOR, -2.2689, dt=d).height
         for d in (4e-3, 2e-3, 1e-3)]
    assert abs(h[1] - h[2]) < abs(h[0] - h[1]) + 1e-9


# ------------------------------------------------------------------ balance laws
@pytest.mark.parametrize("design", [BallScrewParams(r=0.047, S0=0.15, Q=0.01),
                                    BallScrewParams(r=0.045, S0=0.10, Q=0.01,
                                                    delta_theta=math.radians(-3)),
                                    FixedRatioParams(k=22.0)])
def test_takeoff_energy_is_the_motor_work_and_momentum_the_net_impulse(design):
    """W_takeoff - M g y_CoM(q2_0) = integral of tau_m omega_m dt (the work of the joint torque,
    tau_J q2_dot = tau_m omega_m), and M v_to = integral of (F - M g) dt, both by independent
    quadrature of the recorded series; a wrong lambda or a lost J' q2_dot^2 term breaks them."""
    leg = Leg(LEG)
    res = simulate_jump(make_transmission(design), leg, MOTOR, -2.2689, dt=1e-4,
                        record_series=True)
    assert res.can_jump and res.series is not None
    s = res.series
    mass = LEG.total_mass
    work = np.trapezoid(s["motor_power"], s["t"])
    assert work > 100.0
    assert res.w_takeoff - mass * G * leg.com_height(-2.2689) == pytest.approx(work, rel=2e-3)
    impulse = np.trapezoid(s["ground_force"] - mass * G, s["t"])
    assert mass * res.com_velocity_takeoff == pytest.approx(impulse, rel=2e-3)
    # H from its definition with the leg model's standing height
    assert res.height == pytest.approx(res.w_takeoff / (mass * G) - leg.com_height_straight)
    # the series obeys the explosive-control law: motor torque on its envelope all along
    env = np.asarray(MotorModel(MOTOR).max_torque(s["omega_m"]))
    np.testing.assert_allclose(s["tau_m"], env, atol=1e-9)
    assert np.all(s["ground_force"] >= 0.0)


# ------------------------------------------------------------------ the take-off events
def test_events_end_the_stance_where_defined():
    motor = MotorModel(MOTOR)
    # FRR-K: the motor reaches its no-load speed long before the leg is straight
    frr = simulate_jump(make_transmission(FixedRatioParams(k=22.0)), LEG, MOTOR, -2.2689,
                        dt=1e-4, record_series=True)
    assert frr.status == TAKEOFF_MOTOR_SPEED
    assert frr.series["omega_m"][-1] == pytest.approx(motor.omega_no_load, rel=1e-6)
    assert frr.q2_takeoff < -0.3
    # EVRR-K: still pushing when the knee reaches the take-off angle
    evrr = simulate_jump(make_transmission(BallScrewParams(r=0.047, S0=0.15, Q=0.01)), LEG,
                         MOTOR, -2.2689, dt=1e-4, record_series=True, q2_takeoff=-0.05)
    assert evrr.status == TAKEOFF_ANGLE and evrr.q2_takeoff == -0.05
    assert evrr.series["ground_force"][-1] > 0.0
    # a crank offset that puts the dead centre (k = 0) before the take-off angle
    dead = simulate_jump(make_transmission(BallScrewParams(r=0.045, S0=0.1, Q=0.01,
                                                           delta_theta=-0.08)),
                         LEG, MOTOR, -2.2689, dt=1e-4, q2_takeoff=-0.05)
    assert dead.status == TAKEOFF_RATIO_ZERO
    assert dead.q2_takeoff == pytest.approx(-0.08, abs=1e-6)


def test_static_load_threshold_matches_the_statics():
    """k tau_peak / J(q2_0) = M g separates designs that can start from those that cannot."""
    leg = Leg(LEG)
    q2_0 = -2.618
    k_min = LEG.total_mass * G * leg.com_jacobian(q2_0) / MOTOR.tau_peak
    weak = simulate_jump_scalar_reference(FixedRatioParams(k=0.99 * k_min), LEG, MOTOR, q2_0)
    starts = simulate_jump_scalar_reference(FixedRatioParams(k=1.01 * k_min), LEG, MOTOR, q2_0,
                                            dt=1e-3, t_max=0.05)
    strong = simulate_jump_scalar_reference(FixedRatioParams(k=1.3 * k_min), LEG, MOTOR, q2_0,
                                            dt=5e-4)
    assert weak.status == FAIL_STATIC_LOAD and not weak.can_jump
    assert "static load" in weak.reason and weak.height == 0.0
    assert starts.status != FAIL_STATIC_LOAD  # it lifts, slowly (then times out here)
    assert strong.can_jump and strong.height > 0.0


def test_designs_that_cannot_jump_say_why_and_never_give_nan():
    cases = {
        FAIL_START: (FixedRatioParams(k=20.0), -0.01, {}),
        FAIL_RATIO: (BallScrewParams(r=0.04, S0=0.1, Q=0.01, delta_theta=0.1), -3.1, {}),
        FAIL_TIMEOUT: (FixedRatioParams(k=20.0), -2.2689, {"t_max": 0.01}),
    }
    for status, (design, q2_0, kw) in cases.items():
        for res in (simulate_jump(make_transmission(design), LEG, MOTOR, q2_0, dt=1e-3, **kw),
                    simulate_jump_scalar_reference(design, LEG, MOTOR, q2_0, dt=1e-3, **kw)):
            assert res.status == status and not res.can_jump and res.reason
            assert res.height == 0.0 and res.w_takeoff == 0.0
            assert all(math.isfinite(getattr(res, f)) for f in RESULT_FIELDS)
        batch = simulate_jump_batch([design], LEG, MOTOR, q2_0, dt=1e-3, scalar_tail=0, **kw)
        assert batch["status"][0] == status


def test_a_wide_random_batch_has_no_nan_and_consistent_flags():
    rng = np.random.default_rng(3)
    n = 3000
    designs = DesignBatch.ball_screw(rng.uniform(0.001, 0.2, n), rng.uniform(0.001, 0.5, n),
                                     rng.uniform(0.001, 0.05, n), rng.uniform(-1.5, 1.5, n))
    q2_0 = rng.uniform(-math.pi, 0.0, n)
    res = simulate_jump_batch(designs, LEG, MOTOR, q2_0, dt=1e-3, t_max=0.5)
    for name in RESULT_FIELDS:
        assert np.all(np.isfinite(res[name])), name
    np.testing.assert_array_equal(res["can_jump"], res["height"] > 0.0)
    assert res["can_jump"].any() and not res["can_jump"].all()


def test_bad_settings_name_the_field():
    design = FixedRatioParams(k=20.0)
    for kwargs, name in (({"dt": 0.0}, "dt"), ({"t_max": -1.0}, "t_max"),
                         ({"q2_takeoff": 0.0}, "q2_takeoff"), ({"q2_0": 0.5}, "q2_0")):
        args = {"q2_0": -2.0, **kwargs}
        with pytest.raises(ModelParameterError, match=name):
            simulate_jump_scalar_reference(design, LEG, MOTOR, **args)
        with pytest.raises(ModelParameterError, match=name):
            simulate_jump_batch([design], LEG, MOTOR, **args)
    with pytest.raises(ModelParameterError, match=r"k\[1\]"):
        DesignBatch.fixed_ratio([10.0, -1.0])
