"""The sim backend: the 92 A peak burst from q2 = -2.27 rad on the 1-DOF platform takes off,
Iq actual falls below the command late in the burst, the plant is the model's PlatformPlant
(identical numbers when stepped directly with the same torques), the current loop, the encoder,
faults reaching the feedback, safe stop, bad config."""

from __future__ import annotations

import itertools
import math

import pytest
from evrr_control.model import (
    BallScrewParams,
    Leg,
    LegParams,
    MotorModel,
    MotorParams,
    PlantParams,
    make_transmission,
)
from evrr_control.model.plant import PlatformPlant
from evrr_drivers.drive import DriveConfigError, DriveError, make_drive
from evrr_drivers.sim import SimDrive
from evrr_drivers.sim.simulated_elmo import (
    ERROR_OVERCURRENT,
    ERROR_OVERSPEED,
    ERROR_UNDERVOLTAGE,
)
from evrr_msgs_py.drive import DriveRequestKind, DriveState

K = DriveRequestKind
S = DriveState
Q2_0 = -2.27
PEAK = 92.0
RATED = 30.0
DT = 1e-3


def _model():
    leg = Leg(LegParams(l1=0.42, l2=0.42, m1=3.16, m2=1.77, m3=20.0))
    transmission = make_transmission(BallScrewParams(S0=0.259, r=0.047, Q=0.010))
    motor = MotorModel(MotorParams())
    return {"leg": leg, "transmission": transmission, "motor": motor,
            "plant_params": PlantParams()}


def _drive(**values) -> SimDrive:
    # The device's physics read at the end of each period (no SYNC latch), unless asked.
    config = {"q2_0": Q2_0, "rated_current": RATED, "control_period": DT,
              "sample_at_sync": False, **_model(), **values}
    drive = make_drive("sim", config)
    assert isinstance(drive, SimDrive)
    drive.open()
    return drive


def _enable(drive: SimDrive) -> int:
    drive.request(K.ENABLE)
    for n in range(1, 10):
        if drive.exchange(0.0).state is S.OPERATION_ENABLED:
            return n
    raise AssertionError("drive did not enable")


@pytest.fixture(scope="module")
def burst():
    """One run: enable, then 92 A until take-off; every period's feedback, truth and the
    device's Iq and the plant's omega at the start of the period."""
    drive = _drive()
    dev = drive.device
    rows = []
    drive.request(K.ENABLE)
    command = 0.0
    for _ in range(1000):
        omega_start = dev.plant.state.omega_m
        fb = drive.exchange(command)
        rows.append({"command": command, "fb": fb, "iq": dev.iq_actual, "omega_start": omega_start,
                     "truth": drive.sim_truth(), "plant": dev.plant.state})
        if fb.state is S.OPERATION_ENABLED:
            command = PEAK
        if not rows[-1]["truth"].in_contact:
            break
    return drive, rows


def test_burst_takes_off(burst):
    _, rows = burst
    truth = rows[-1]["truth"]
    assert not truth.in_contact, "no take-off within 1 s"
    assert truth.ground_force == 0.0
    assert 0.05 < len(rows) * DT < 0.6
    assert truth.com_velocity > 1.5  # m/s upwards at take-off
    assert truth.q2 > Q2_0 + 1.0  # the knee extended


def test_iq_actual_falls_below_the_command_late_in_the_burst(burst):
    drive, rows = burst
    motor = drive.device.motor
    enabled = [r for r in rows if r["command"] == PEAK]
    early, late = enabled[5:40], enabled[-len(enabled) // 10:]
    lsb = RATED / 1000.0
    assert all(abs(r["fb"].iq_actual - PEAK) <= lsb for r in early)
    assert all(r["fb"].iq_actual < 0.8 * PEAK for r in late)
    # ... because of the motor's speed-dependent current limit (back-EMF headroom):
    for r in late:
        limit = motor.max_current(r["omega_start"])
        assert limit < PEAK
        assert abs(r["fb"].iq_actual - limit) <= 0.5 * lsb + 1e-9
        assert r["fb"].statusword & 0x0800  # internal limit active


def test_burst_matches_the_model_plant_stepped_directly(burst):
    _, rows = burst
    model = _model()
    kt = model["motor"].kt
    reference = PlatformPlant(model["leg"], model["transmission"], model["motor"],
                              model["plant_params"], dt=DT, q2_0=Q2_0)
    cpr = 2**18
    previous_counts = round(reference.state.theta_m * cpr / (2 * math.pi))
    for r in rows:
        ref = reference.step(kt * r["iq"])  # the same torque sequence, kt * Iq actual
        assert ref == r["plant"]  # every field, bit for bit
        truth = r["truth"]
        assert (truth.q2, truth.q2_dot, truth.com_height, truth.com_velocity, truth.hip_height,
                truth.ground_force, truth.in_contact) == (
            ref.q2, ref.q2_dot, ref.y_com, ref.y_com_dot, ref.hip_height, ref.ground_force,
            ref.in_contact)
        # 18-bit encoder of the reference's motor angle; speed from the position difference
        counts = round(ref.theta_m * cpr / (2 * math.pi))
        assert r["fb"].position_counts == counts
        assert r["fb"].velocity_counts_s == round((counts - previous_counts) / DT)
        previous_counts = counts
    assert reference.state.t == pytest.approx(len(rows) * DT)  # one plant period per exchange


def test_encoder_quantisation(burst):
    _, rows = burst
    half_count = math.pi / 2**18
    for r in rows:
        assert abs(r["fb"].motor_angle - r["plant"].theta_m) <= half_count * (1 + 1e-9)
    fast = rows[-1]
    # velocity from 1 ms position differences: resolution 1 count per ms = 0.024 rad/s
    assert fast["fb"].velocity_counts_s % 1000 == 0
    assert fast["fb"].motor_speed == pytest.approx(fast["plant"].omega_m, rel=0.05)


def test_enable_takes_three_periods_and_target_is_zero_until_enabled():
    drive = _drive()
    drive.request(K.ENABLE)
    states, currents = [], []
    for _ in range(3):
        fb = drive.exchange(50.0)  # sent as zero until OPERATION_ENABLED is read back
        states.append(fb.state)
        currents.append(fb.iq_actual)
    assert states == [S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED]
    assert currents == [0.0, 0.0, 0.0]
    assert drive.exchange(50.0).iq_actual > 0.0


def test_current_loop_is_a_first_order_lag():
    tau = 1e-3
    drive = _drive(current_loop_tau=tau)
    _enable(drive)
    iq = [drive.device.iq_actual for _ in range(4) if drive.exchange(20.0)]
    expected = [20.0 * (1.0 - math.exp(-(n + 1) * DT / tau)) for n in range(4)]
    # the command goes through per-mille of 30 A: 20 A -> 667 per-mille = 20.01 A
    assert iq == pytest.approx([e * 20.01 / 20.0 for e in expected], rel=1e-9)


def test_disabled_drive_gives_no_current():
    drive = _drive()
    for _ in range(20):
        fb = drive.exchange(PEAK)
        assert fb.iq_actual == 0.0 and fb.state is S.SWITCH_ON_DISABLED
    assert drive.sim_truth().q2 < Q2_0  # the unpowered leg sags under gravity


def test_non_finite_target_gives_zero_current():
    drive = _drive()
    _enable(drive)
    for bad in (math.nan, math.inf, -math.inf):
        assert drive.exchange(bad).iq_actual == 0.0


def test_peak_clamp_and_speed_dependent_limit():
    drive = _drive(peak_current=60.0, overcurrent_trip=100.0)
    _enable(drive)
    for _ in range(10):
        fb = drive.exchange(90.0)  # beyond the 60 A clamp, below the trip
    assert fb.iq_actual == pytest.approx(60.0, abs=RATED / 1000)
    assert fb.state is S.OPERATION_ENABLED and fb.statusword & 0x0800


def test_bus_sag_lowers_the_achievable_current():
    drive = _drive()
    dev = drive.device
    nominal = dev.achievable_current(300.0)
    dev.set_bus_voltage(55.0)  # above the 40 V under-voltage limit
    assert dev.achievable_current(300.0) < nominal
    assert dev.achievable_current(0.0) == pytest.approx(PEAK)


# ------------------------------------------------------------------ faults reach the feedback
def test_injected_fault_then_fault_reset():
    drive = _drive()
    _enable(drive)
    drive.exchange(40.0)
    drive.device.inject_fault(0x5530, "test fault")
    fb = drive.exchange(40.0)
    assert (fb.state, fb.error_code, fb.fault_text, fb.iq_actual) == (
        S.FAULT_REACTION_ACTIVE, 0x5530, "test fault", 0.0)
    fb = drive.exchange(40.0)
    assert (fb.state, fb.error_code, fb.iq_actual) == (S.FAULT, 0x5530, 0.0)
    drive.request(K.ENABLE)  # enabling never resets a fault
    for _ in range(5):
        assert drive.exchange(40.0).state is S.FAULT
    drive.request(K.FAULT_RESET)
    states = [drive.exchange(0.0).state for _ in range(3)]
    assert S.SWITCH_ON_DISABLED in states
    fb = drive.exchange(0.0)
    assert (fb.state, fb.error_code, fb.fault_text) == (S.SWITCH_ON_DISABLED, 0, "")
    assert _enable(drive) == 3


def test_over_current_fault():
    drive = _drive()
    _enable(drive)
    trip = 1.25 * PEAK
    assert drive.exchange(trip - 1.0).state is S.OPERATION_ENABLED  # clamped, no trip
    fb = drive.exchange(trip + 5.0)
    assert fb.state is S.FAULT_REACTION_ACTIVE and fb.error_code == ERROR_OVERCURRENT
    assert fb.iq_actual == 0.0 and "over-current" in fb.fault_text
    assert drive.exchange(0.0).state is S.FAULT


def test_over_speed_fault():
    limit = 100.0
    drive = _drive(overspeed_limit=limit)
    _enable(drive)
    dev = drive.device
    for _ in range(500):
        omega = dev.plant.state.omega_m
        fb = drive.exchange(PEAK)
        if fb.state is not S.OPERATION_ENABLED:
            break
    assert fb.state is S.FAULT_REACTION_ACTIVE and fb.error_code == ERROR_OVERSPEED
    assert abs(omega) > limit  # tripped on the speed at the start of the faulting period
    assert "over-speed" in fb.fault_text and fb.iq_actual == 0.0
    assert drive.exchange(PEAK).iq_actual == 0.0


def test_under_voltage_fault_and_reset_refused_while_low():
    drive = _drive()
    _enable(drive)
    dev = drive.device
    dev.set_bus_voltage(30.0)  # below the 40 V limit
    fb = drive.exchange(10.0)
    assert fb.error_code == ERROR_UNDERVOLTAGE and fb.state is S.FAULT_REACTION_ACTIVE
    assert "under-voltage" in fb.fault_text and not fb.statusword & 0x0010  # voltage bit
    drive.request(K.FAULT_RESET)
    for _ in range(10):
        assert drive.exchange(0.0).state is S.FAULT
    dev.set_bus_voltage(72.0)
    states = [drive.exchange(0.0).state for _ in range(3)]
    assert states[-1] is S.SWITCH_ON_DISABLED


# ------------------------------------------------------------------ safe stop, close
def test_safe_stop_zeroes_the_target_ramps_and_disables():
    drive = _drive()
    _enable(drive)
    for _ in range(10):
        fb = drive.exchange(60.0)
    before = fb.iq_actual
    drive.safe_stop("watchdog")
    assert drive.stopping and drive.safe_stop_reason == "watchdog"
    seen, currents = [], []
    for _ in range(20):
        fb = drive.exchange(60.0)  # the command is ignored from now on
        seen.append(fb.state)
        currents.append(abs(fb.iq_actual))
    assert seen[0] is S.QUICK_STOP_ACTIVE and currents[0] < before
    assert all(b <= a for a, b in itertools.pairwise(currents))
    assert seen[-1] is S.SWITCH_ON_DISABLED and currents[-1] == 0.0
    drive.request(K.ENABLE)  # explicit re-enable ends the safe stop
    assert not drive.stopping and _enable(drive) <= 3


def test_open_close_lifecycle():
    drive = make_drive("sim", {**_model()})
    with pytest.raises(DriveError, match="not open"):
        drive.exchange(0.0)
    drive.open()
    _enable(drive)
    dev = drive.device
    drive.exchange(30.0)
    drive.close()
    assert dev.state is S.SWITCH_ON_DISABLED and dev.iq_actual == 0.0
    drive.close()  # idempotent
    assert drive.sim_truth() is None
    with pytest.raises(DriveError, match="closed"):
        drive.exchange(0.0)


@pytest.mark.parametrize("sample_at_sync", [True, False])
def test_sim_truth_values_are_the_sim_truth_the_driver_publishes(sample_at_sync):
    """sim_truth_values() (the driver's per-period path) is sim_truth() as the published
    (time, values) tuple, through enable, the burst and take-off; None once closed."""
    from evrr_drivers.driver.cycle import _truth_values

    drive = _drive(sample_at_sync=sample_at_sync)
    drive.request(K.ENABLE)
    contact = set()
    for n in range(400):
        drive.exchange(PEAK if n > 5 else 0.0)
        truth = drive.sim_truth()
        stamp_ns, values = drive.sim_truth_values()
        assert (stamp_ns, values) == (truth.stamp_ns, _truth_values(truth))
        contact.add(truth.in_contact)
    assert contact == {True, False}  # both ground-contact values were carried
    drive.close()
    assert drive.sim_truth_values() is None


def test_default_platform_when_no_model_objects_are_given():
    drive = make_drive("sim", {})
    drive.open()
    assert drive.exchange(0.0).state is S.SWITCH_ON_DISABLED
    assert drive.sim_truth().q2 == pytest.approx(Q2_0, abs=0.01)


# ------------------------------------------------------------------ bad config
@pytest.mark.parametrize("key,value,allowed", [
    ("current_loop_tau", 0.0, r"\[1e-06, 0.01\] s"),
    ("control_period", 0.5, r"\[0.0001, 0.01\] s"),
    ("peak_current", -3.0, "A"),
    ("overcurrent_trip", 50.0, r"\[92, "),  # below the peak current
    ("rated_current", 1.0, r"32.767"),  # 92 A peak not representable in per-mille of 1 A
    ("overspeed_limit", math.nan, "rad/s"),
    ("undervoltage_limit", 80.0, "V"),
    ("q2_0", 0.5, r"\[-3.14159, 0\] rad"),
    ("velocity_source", "guess", "encoder, plant"),
    ("quick_stop_option_code", 9, r"\[0, 8\]"),
    ("encoder_bits", 40, r"\[8, 30\]"),
    ("no_such_key", 1, "control_period"),
    ("motor", "ILM8526", "MotorModel"),
])
def test_bad_sim_config_names_the_field(key, value, allowed):
    with pytest.raises(DriveConfigError, match=key) as err:
        make_drive("sim", {key: value})
    assert err.match(allowed)


def test_unknown_backend_lists_the_allowed():
    with pytest.raises(DriveConfigError, match=r"backend.*sim, mujoco, canopen, ethercat"):
        make_drive("profinet", {})


def test_feedback_latched_at_the_sync_lags_the_plant_by_one_period():
    """sample_at_sync (the shipped default): exchange n reports what the drive latched at the
    SYNC, before command n acted: the end-of-period feedback of exchange n-1, with the matching
    ground truth; the plant itself evolves exactly as without the latch."""
    latched, direct = _drive(sample_at_sync=True), _drive()
    commands = [0.0] * 4 + [PEAK] * 120
    for d in (latched, direct):
        d.request(K.ENABLE)
    prev = None
    for command in commands:
        fl, fd = latched.exchange(command), direct.exchange(command)
        tl, td = latched.sim_truth(), direct.sim_truth()
        assert fl.statusword == fd.statusword  # the state machine answers at once
        if prev is not None:
            (pf, pt) = prev
            assert (fl.position_counts, fl.velocity_counts_s, fl.current_permille) == \
                (pf.position_counts, pf.velocity_counts_s, pf.current_permille)
            assert tl == pt
        prev = (fd, td)
        assert latched.device.plant.state == direct.device.plant.state
    assert max(abs(f.iq_actual) for f in [fl, fd]) > 0.5 * PEAK  # the burst was reached
    with pytest.raises(DriveConfigError, match="sample_at_sync"):
        _drive(sample_at_sync="yes")
