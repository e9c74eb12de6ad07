"""Parameter validation and loading (ModelParameterError names the field and the range)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from evrr_control.model import (
    PLATFORM_1DOF,
    BallScrewParams,
    FixedRatioParams,
    LegParams,
    ModelParameterError,
    MotorParams,
    PlantParams,
    check_knee_angle,
    from_mapping,
    fullscale_leg,
    platform_leg,
    platform_mechanism,
)

CONFIG = Path(__file__).resolve().parents[1] / "config" / "platform_1dof.yaml"


def test_presets_are_the_papers_numbers():
    leg = platform_leg()
    assert (leg.l1, leg.l2, leg.m1, leg.m2, leg.m3) == (0.42, 0.42, 3.16, 1.77, 20.0)
    assert leg.total_mass == pytest.approx(24.93)
    mech = platform_mechanism()
    assert (mech.r, mech.S0, mech.Q, mech.delta_theta) == (0.047, 0.259, 0.010, 0.0)
    full = fullscale_leg()
    assert (full.l1, full.m1, full.m2, full.m3) == (0.45, 2.5, 5.0, 20.0)
    assert set(PLATFORM_1DOF) >= {"leg", "mechanism", "motor", "plant"}
    for factory in PLATFORM_1DOF.values():
        factory()


@pytest.mark.parametrize("cls,kwargs,field", [
    (LegParams, dict(l1=0.0, l2=0.4, m1=1, m2=1, m3=1), "l1"),
    (LegParams, dict(l1=0.4, l2=-0.4, m1=1, m2=1, m3=1), "l2"),
    (LegParams, dict(l1=0.4, l2=0.4, m1=0, m2=1, m3=1), "m1"),
    (LegParams, dict(l1=0.4, l2=0.4, m1=1, m2=-2, m3=1), "m2"),
    (LegParams, dict(l1=0.4, l2=0.4, m1=1, m2=1, m3=0), "m3"),
    (LegParams, dict(l1=0.4, l2=0.4, m1=1, m2=1, m3=1, a1=0.5), "a1"),
    (LegParams, dict(l1=0.4, l2=0.4, m1=1, m2=1, m3=1, a2=-0.1), "a2"),
    (LegParams, dict(l1=0.4, l2=0.4, m1=1, m2=1, m3=1, i1=-1.0), "i1"),
    (LegParams, dict(l1="0.4", l2=0.4, m1=1, m2=1, m3=1), "l1"),
    (LegParams, dict(l1=math.inf, l2=0.4, m1=1, m2=1, m3=1), "l1"),
    (BallScrewParams, dict(r=0.05, S0=0.2, Q=-0.01), "Q"),
    (FixedRatioParams, dict(k=0.0), "k"),
    (PlantParams, dict(q2_min=-1.0, q2_max=-2.0), "q2_max"),
    (PlantParams, dict(q2_min=-3.5), "q2_min"),
    (PlantParams, dict(q2_max=0.3), "q2_max"),
    (PlantParams, dict(screw_efficiency=0.0), "screw_efficiency"),
    (PlantParams, dict(screw_efficiency=1.2), "screw_efficiency"),
    (PlantParams, dict(track_viscous=-1.0), "track_viscous"),
    (PlantParams, dict(track_coulomb=-1.0), "track_coulomb"),
    (PlantParams, dict(hard_stop_stiffness=-1.0), "hard_stop_stiffness"),
    (PlantParams, dict(ground_restitution=1.5), "ground_restitution"),
    (PlantParams, dict(substeps=0), "substeps"),
    (PlantParams, dict(substeps=2.5), "substeps"),
    (PlantParams, dict(g=-9.81), "g"),
    (MotorParams, dict(omega_no_load=200.0), "omega_no_load"),
])
def test_bad_params_raise_naming_the_field(cls, kwargs, field):
    with pytest.raises(ModelParameterError) as err:
        cls(**kwargs)
    assert err.value.field == field
    message = str(err.value)
    assert field in message and "allowed" in message
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("q2", [-3.2, 0.01, math.nan])
def test_knee_angle_outside_range(q2):
    with pytest.raises(ModelParameterError, match=r"q2_0.*\[-3\.14159, 0\]"):
        check_knee_angle("q2_0", q2)


def test_knee_angle_inside_range():
    assert check_knee_angle("q2_0", -math.pi) == -math.pi
    assert check_knee_angle("q2_0", 0) == 0.0


def test_from_mapping_builds_and_names_section_key():
    leg = from_mapping(LegParams, {"l1": 0.42, "l2": 0.42, "m1": 3.16, "m2": 1.77, "m3": 20},
                       "model.leg")
    assert leg == platform_leg()
    assert PlantParams.from_mapping({"substeps": 20}, "plant").substeps == 20
    motor = MotorParams.from_mapping(
        {"envelope_speeds": [0.0, 100.0], "envelope_torques": [9.0, 1.0]}, "motor")
    assert motor.envelope_speeds == (0.0, 100.0)
    with pytest.raises(ModelParameterError, match=r"model\.leg\.length"):
        LegParams.from_mapping({"length": 1.0}, "model.leg")
    with pytest.raises(ModelParameterError) as err:
        LegParams.from_mapping({"l1": -1, "l2": 0.4, "m1": 1, "m2": 1, "m3": 1}, "model.leg")
    assert err.value.field == "model.leg.l1"
    with pytest.raises(ModelParameterError, match=r"model\.leg"):
        LegParams.from_mapping({"l1": 0.4}, "model.leg")
    with pytest.raises(ModelParameterError, match="mapping"):
        LegParams.from_mapping([1, 2], "model.leg")  # type: ignore[arg-type]


@pytest.mark.skipif(not CONFIG.exists(), reason="shared platform config not present")
def test_shared_platform_config_loads_into_the_model():
    """The params file's model.* sections are accepted by the model's dataclasses."""
    params = yaml.safe_load(CONFIG.read_text())["/**"]["ros__parameters"]
    sections = {"leg": LegParams, "ball_screw": BallScrewParams, "fixed_ratio": FixedRatioParams,
                "motor": MotorParams, "plant": PlantParams}
    loaded = {}
    for name, cls in sections.items():
        prefix = f"model.{name}."
        mapping = {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}
        if mapping:
            loaded[name] = from_mapping(cls, mapping, f"model.{name}")
    assert loaded["leg"] == platform_leg()
    assert loaded["ball_screw"] == platform_mechanism()
