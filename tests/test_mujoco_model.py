"""The MuJoCo model of the 1-DOF platform (evrr_control.sim_mujoco): the compiled MJCF against
the platform's parameters, the named refusals, and the physics it must get right on its own
(statics, free fall, energy) and against the project's plant."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from evrr_control.model import Leg, LegParams, PlantParams
from evrr_control.model.plant import PlantState, PlatformPlant
from evrr_control.platform_params import Platform, default_platform
from evrr_control.sim_mujoco import (
    SHIPPED_MJCF,
    MjcfMismatchError,
    MujocoUnavailableError,
    UnsupportedPlatformError,
)
from evrr_control.sim_mujoco.mjcf import build_model, inertia_about
from evrr_control.sim_mujoco.plant import MujocoPlant
from hypothesis import given, settings
from hypothesis import strategies as st

PLATFORM = default_platform()
LEG = PLATFORM.leg
PARAMS = PLATFORM.plant_params
G = PARAMS.g
MG = LEG.total_mass * G
LOSSLESS = PlantParams(screw_efficiency=1.0, track_viscous=0.0, track_coulomb=0.0)
# eta = 1: a held knee sits exactly on the efficiency law's switch (k tau eta driving, k tau / eta
# back-driven at q2_dot = 0), where rounding picks the branch; the mechanics is what is tested.
NO_SCREW_LOSS = PlantParams(screw_efficiency=1.0)


@pytest.fixture(scope="module")
def mj() -> MujocoPlant:
    return MujocoPlant.from_platform(PLATFORM)


@pytest.fixture(scope="module")
def no_screw_loss() -> MujocoPlant:
    return MujocoPlant(LEG, PLATFORM.transmission, PLATFORM.motor, NO_SCREW_LOSS)


@pytest.fixture(scope="module")
def lossless() -> MujocoPlant:
    return MujocoPlant(LEG, PLATFORM.transmission, PLATFORM.motor, LOSSLESS)


def compiled(mjcf: Path = SHIPPED_MJCF, leg: Leg = LEG, params: PlantParams = PARAMS,
             write_params: bool = False):
    return build_model(leg, params, timestep=2e-4, mjcf=mjcf, write_params=write_params)


def body(model, name: str) -> int:
    import mujoco

    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def hold_torque(q2: float) -> float:
    """Motor torque holding the leg still at q2 (eta = 1): k tau_m = M g J(q2)."""
    return MG * LEG.com_jacobian(q2) / PLATFORM.transmission.ratio(q2)


# --------------------------------------------------------------------------- the compiled MJCF
def test_the_shipped_mjcf_holds_the_shipped_platform_as_written() -> None:
    """Compiled as shipped (nothing written in): masses, lengths, CoMs, inertias, stops."""
    m = compiled()
    shank, thigh, torso = body(m, "shank"), body(m, "thigh"), body(m, "torso")
    assert m.body_mass[shank] == pytest.approx(LEG.m1, rel=1e-12)
    assert m.body_mass[thigh] == pytest.approx(LEG.m2, rel=1e-12)
    assert m.body_mass[torso] == pytest.approx(LEG.m3, rel=1e-12)
    assert float(np.sum(m.body_mass)) == pytest.approx(LEG.total_mass, rel=1e-12)
    assert m.body_pos[thigh][2] == pytest.approx(LEG.l1)  # the knee, l1 above the ankle
    assert m.body_pos[torso][2] == pytest.approx(LEG.l2)  # the hip, l2 above the knee
    assert m.body_ipos[shank][2] == pytest.approx(LEG.a1)
    assert m.body_ipos[thigh][2] == pytest.approx(LEG.a2)
    axis = (0.0, 1.0, 0.0)
    assert inertia_about(m, shank, axis) == pytest.approx(LEG.m1 * LEG.l1**2 / 12, rel=1e-9)
    assert inertia_about(m, thigh, axis) == pytest.approx(LEG.m2 * LEG.l2**2 / 12, rel=1e-9)
    assert inertia_about(m, torso, axis) < 1e-6  # the load is a point mass at the hip
    assert tuple(m.jnt_range[2]) == pytest.approx((PARAMS.q2_min, PARAMS.q2_max))
    assert tuple(m.opt.gravity) == pytest.approx((0.0, 0.0, -G))


def _edited(tmp_path: Path, xpath: str, attribute: str, value: str) -> Path:
    tree = ET.parse(SHIPPED_MJCF)
    el = tree.getroot().find(xpath)
    assert el is not None, xpath
    el.set(attribute, value)
    out = tmp_path / "edited.xml"
    tree.write(out)
    return out


@pytest.mark.parametrize(("xpath", "attribute", "value", "parameter", "mjcf_value", "model_value"), [
    (".//body[@name='thigh']/inertial", "mass", "2.0", "thigh mass (m2)", 2.0, 1.77),
    (".//body[@name='thigh']", "pos", "0 0 0.45", "shank length (l1)", [0, 0, 0.45],
     [0, 0, 0.42]),
    (".//body[@name='shank']/inertial", "pos", "0 0 0.2", "shank CoM (a1", [0, 0, 0.2],
     [0, 0, 0.21]),
    (".//body[@name='thigh']/inertial", "diaginertia", "0.03 0.03 1e-9",
     "thigh inertia about its CoM (i2)", 0.03, 0.026019),
    (".//joint[@name='knee']", "range", "-2.9 -0.05", "knee range", [-2.9, -0.05],
     [-2.8, -0.05]),
])
def test_a_disagreeing_mjcf_is_refused_naming_file_parameter_and_values(
        tmp_path: Path, xpath: str, attribute: str, value: str, parameter: str,
        mjcf_value: object, model_value: object) -> None:
    path = _edited(tmp_path, xpath, attribute, value)
    with pytest.raises(MjcfMismatchError) as info:
        compiled(path)
    err = info.value
    assert err.path == str(path) and str(path) in str(err)
    assert parameter in err.parameter
    assert err.mjcf_value == pytest.approx(mjcf_value)
    assert err.model_value == pytest.approx(model_value)


def test_an_extra_massive_body_is_refused(tmp_path: Path) -> None:
    tree = ET.parse(SHIPPED_MJCF)
    torso = tree.getroot().find(".//body[@name='torso']")
    extra = ET.SubElement(torso, "body", name="battery", pos="0 0 0.1")
    ET.SubElement(extra, "inertial", pos="0 0 0", mass="1.0", diaginertia="1e-3 1e-3 1e-3")
    path = tmp_path / "extra.xml"
    tree.write(path)
    with pytest.raises(MjcfMismatchError, match="total mass"):
        compiled(path)


def test_a_different_platform_is_refused_strict_and_written_in_by_default() -> None:
    heavy = LegParams(l1=0.42, l2=0.42, m1=3.16, m2=1.77, m3=30.0)
    with pytest.raises(MjcfMismatchError) as info:
        compiled(leg=Leg(heavy))
    assert info.value.parameter == "torso mass (m3)"
    assert (info.value.mjcf_value, info.value.model_value) == (20.0, 30.0)
    long_leg = LegParams(l1=0.45, l2=0.45, m1=2.5, m2=5.0, m3=20.0)  # the full-scale study leg
    m = compiled(leg=Leg(long_leg), write_params=True)
    assert m.body_mass[body(m, "shank")] == pytest.approx(2.5)
    assert m.body_pos[body(m, "torso")][2] == pytest.approx(0.45)
    plant = MujocoPlant(Leg(long_leg), PLATFORM.transmission, PLATFORM.motor, PARAMS)
    assert plant.com_height_straight == pytest.approx(Leg(long_leg).com_height_straight)


def test_what_the_model_cannot_represent_is_refused_by_name() -> None:
    with pytest.raises(UnsupportedPlatformError, match=r"l1 = 0\.42"):
        compiled(leg=Leg(LegParams(l1=0.42, l2=0.40, m1=3.16, m2=1.77, m3=20.0)))
    with pytest.raises(UnsupportedPlatformError, match="ground_restitution"):
        compiled(params=PlantParams(ground_restitution=0.5))


def test_a_missing_mujoco_says_pip_install_mujoco(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` raises ImportError
    with pytest.raises(MujocoUnavailableError, match="pip install mujoco"):
        MujocoPlant.from_platform(PLATFORM)


def test_evrr_control_imports_without_mujoco() -> None:
    code = ("import sys; sys.modules['mujoco'] = None; "
            "import evrr_control.model, evrr_control.sim_mujoco.crosscheck, "
            "evrr_control.sim_mujoco.crosscheck_cli; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


# --------------------------------------------------------------------------- the interface
def test_the_state_has_every_field_filled(mj: MujocoPlant) -> None:
    s = mj.reset(-2.0)
    assert isinstance(s, PlantState) and s.phase == "stance" and s.in_contact
    tr = PLATFORM.transmission
    for _ in range(20):
        s = mj.step(5.0)
    assert s.t == pytest.approx(0.02)
    assert s.theta_m == pytest.approx(tr.motor_angle(s.q2))
    assert s.omega_m == pytest.approx(tr.ratio(s.q2) * s.q2_dot)
    assert s.joint_torque == pytest.approx(tr.ratio(s.q2) * 5.0 * PARAMS.screw_efficiency)
    assert s.y_com == pytest.approx(LEG.com_height(s.q2), abs=1e-8)
    assert s.y_com_dot == pytest.approx(LEG.com_jacobian(s.q2) * s.q2_dot, rel=1e-6)
    assert s.hip_height == pytest.approx(LEG.hip_height(s.q2), abs=1e-8)
    assert s.ground_force > MG and abs(s.foot_height) < 1e-8 and not s.at_hard_stop
    assert mj.takeoff_energy == pytest.approx(
        0.5 * LEG.total_mass * s.y_com_dot**2 + MG * s.y_com)
    s = mj.reset(-1.0, foot_height=0.2, foot_velocity=1.5)
    assert (s.phase, s.in_contact, s.ground_force) == ("flight", False, 0.0)
    assert (s.foot_height, s.foot_velocity) == pytest.approx((0.2, 1.5))
    assert mj.dt == 1e-3


# --------------------------------------------------------------------------- physics on its own
@pytest.mark.parametrize("q2", [-2.6, -1.6, -0.6])
def test_static_equilibrium_ground_force_is_mg_and_nothing_moves(no_screw_loss: MujocoPlant,
                                                                 q2: float) -> None:
    """The knee held by tau_J = M g J(q2) (the project's J): MuJoCo's own masses and
    geometry must balance it exactly, over 1 s."""
    s0 = no_screw_loss.reset(q2)
    tau = hold_torque(q2)
    for _ in range(1000):
        s = no_screw_loss.step(tau)
    assert s.in_contact
    assert s.ground_force == pytest.approx(MG, rel=1e-6)
    assert abs(s.q2 - q2) < 1e-6 and abs(s.q2_dot) < 1e-6
    assert abs(s.hip_height - s0.hip_height) < 1e-7


def test_free_fall_of_the_lifted_leg_is_g(lossless: MujocoPlant) -> None:
    s0 = lossless.reset(-1.2, foot_height=0.5)
    for _ in range(250):
        s = lossless.step(0.0)
    t = s.t
    assert s.phase == "flight"
    assert s.y_com - s0.y_com == pytest.approx(-0.5 * G * t * t, rel=1e-9)
    assert s.y_com_dot == pytest.approx(-G * t, rel=1e-9)
    assert s.foot_velocity == pytest.approx(-G * t, rel=1e-9)
    assert s.q2 == pytest.approx(-1.2, abs=1e-9)  # no torque, uniform gravity: no relative motion


def test_energy_is_conserved_without_friction_and_motor(lossless: MujocoPlant) -> None:
    """Flight with the knee swinging (rotor inertia varying with q2): |dE| / E < 1e-9
    (measured ~5e-12 at MuJoCo's RK4, 0.2 ms)."""
    lossless.reset(-1.0, q2_dot=-3.0, foot_height=1.0, foot_velocity=1.0)
    e0 = lossless.energy()
    drift = 0.0
    for _ in range(150):
        lossless.step(0.0)
        drift = max(drift, abs(lossless.energy() - e0))
    assert drift / e0 < 1e-9


def test_stance_energy_change_is_the_drive_work(lossless: MujocoPlant) -> None:
    """Stance under a constant motor torque (no friction, eta = 1): the contact does no
    work, so dE = tau_m * (theta_m - theta_m0) within 1e-6 (measured ~2e-8)."""
    s = lossless.reset(-2.2)
    e0, th0 = lossless.energy(), s.theta_m
    for _ in range(100):
        s = lossless.step(6.0)
    assert s.in_contact
    work = 6.0 * (s.theta_m - th0)
    assert lossless.energy() - e0 == pytest.approx(work, rel=1e-6)


# --------------------------------------------------------------------------- against the plant
_PLANT = PlatformPlant(LEG, PLATFORM.transmission, PLATFORM.motor, NO_SCREW_LOSS)
_MJ: list[MujocoPlant] = []


def _mujoco() -> MujocoPlant:
    if not _MJ:
        _MJ.append(MujocoPlant(LEG, PLATFORM.transmission, PLATFORM.motor, NO_SCREW_LOSS))
    return _MJ[0]


@settings(max_examples=25, deadline=None)
@given(q2=st.floats(PARAMS.q2_min + 0.05, PARAMS.q2_max - 0.05),
       load=st.sampled_from([1.0, 0.7, 1.3]))
def test_ground_force_matches_the_plant_in_held_and_pushed_configurations(
        q2: float, load: float) -> None:
    """From rest at any knee angle, 5 ms under load x the holding torque: both engines'
    ground force and knee state agree (held, load = 1: both are M g).  5 ms: right after a
    reset MuJoCo's soft contact has no settled penetration yet (its force is 0.3 % off at
    the reset, 1e-5 after 1 ms); it settles within a few of its 0.4 ms time constants."""
    tau = load * hold_torque(q2)
    _PLANT.reset(q2)
    mj = _mujoco()
    mj.reset(q2)
    for _ in range(5):
        a, b = _PLANT.step(tau), mj.step(tau)
    assert b.ground_force == pytest.approx(a.ground_force, rel=1e-5, abs=1e-3)
    assert b.q2 == pytest.approx(a.q2, abs=1e-8)
    assert b.q2_dot == pytest.approx(a.q2_dot, abs=1e-5)
    if load == 1.0:
        assert b.ground_force == pytest.approx(MG, rel=1e-5)


def test_stop_inertia_is_the_plant_stance_inertia(mj: MujocoPlant) -> None:
    """MuJoCo's stance inertia (t' M t, rotor as armature) is the plant's m(q2), up to the
    torso's own 1e-9 kg m^2 turning at -q2_dot/2 (2.5e-10: MuJoCo needs it positive)."""
    terms = LEG.make_plant_terms()
    for q2 in (-2.7, -1.5, -0.2):
        k = PLATFORM.transmission.ratio(q2)
        m_plant = terms(q2)[5] + PLATFORM.motor.rotor_inertia * k * k
        assert mj.stance_knee_inertia(q2) == pytest.approx(m_plant, rel=1e-12, abs=3e-10)


def test_from_platform_uses_the_platform_objects() -> None:
    motor_p = dataclasses.replace(PLATFORM.motor_params, rotor_inertia=0.0)
    from evrr_control.model import MotorModel

    p = Platform(PLATFORM.leg, PLATFORM.transmission, MotorModel(motor_p), PARAMS, motor_p)
    plant = MujocoPlant.from_platform(p, q2_0=-1.0)
    assert plant.state.q2 == -1.0
    assert plant.stance_knee_inertia(-1.0) == pytest.approx(
        LEG.make_plant_terms()(-1.0)[5], rel=1e-12, abs=3e-10)
    assert math.isfinite(plant.energy())
