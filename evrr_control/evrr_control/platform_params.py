"""The shared 'model.*' ROS parameters: one table, derived from the model's own dataclasses,
that every node declares (config/platform_1dof.yaml sets them under '/**'), so the simulated
hardware, the controller and the monitor all compute with the same knee.

ROS-aware glue only: the physics stays in evrr_control.model.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from evrr_msgs_py.node_help import ParamSection
from evrr_msgs_py.params import ParameterConfigError, ParamSpec

from .model.errors import ModelParameterError
from .model.leg import Leg
from .model.mechanism import Homing, Transmission, make_transmission
from .model.motor import MotorModel
from .model.params import (
    BallScrewParams,
    FixedRatioParams,
    LegParams,
    MotorParams,
    PlantParams,
    default_motor,
    default_plant,
    platform_leg,
    platform_mechanism,
)

PREFIX = "model"
MECHANISM_TYPES = ("ball_screw", "fixed")

# Section -> (dataclass, preset instance). Optional fields whose default is None (datasheet
# tables, explicit inertias) are not ROS parameters: ROS has no None.
_SECTIONS: dict[str, tuple[type, Any]] = {
    "leg": (LegParams, platform_leg()),
    "ball_screw": (BallScrewParams, platform_mechanism()),
    "motor": (MotorParams, default_motor()),
    "plant": (PlantParams, default_plant()),
}
_UNITS = {
    "l1": "m", "l2": "m", "m1": "kg", "m2": "kg", "m3": "kg", "r": "m", "S0": "m", "Q": "m/rev",
    "delta_theta": "rad", "tau_peak": "N m", "iq_peak": "A", "p_peak": "W",
    "omega_high_loss": "rad/s", "omega_no_load": "rad/s", "rotor_inertia": "kg m^2",
    "bus_voltage": "V", "q2_min": "rad", "q2_max": "rad", "g": "m/s^2",
}
_NON_NEGATIVE = {"leg", "motor"}


def _section_specs(section: str, cls: type, preset: Any) -> list[ParamSpec]:
    specs = []
    for f in dataclasses.fields(cls):
        value = getattr(preset, f.name)
        if value is None or isinstance(value, tuple):
            continue
        if isinstance(value, int) and not isinstance(value, bool):
            value = int(value)
        elif isinstance(value, float | int):
            value = float(value)
        lo = 0.0 if section in _NON_NEGATIVE else None
        specs.append(
            ParamSpec(
                name=f"{PREFIX}.{section}.{f.name}",
                default=value,
                description=f"{cls.__name__}.{f.name} (evrr_control.model)",
                unit=_UNITS.get(f.name, ""),
                min=lo,
            )
        )
    return specs


MODEL_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec(f"{PREFIX}.mechanism", "ball_screw", "knee transmission type",
              choices=MECHANISM_TYPES),
    ParamSpec(f"{PREFIX}.fixed_ratio.k", 22.0, "FRR-K reduction ratio (mechanism 'fixed')",
              min=0.0),
    ParamSpec(f"{PREFIX}.homing.motor_angle_ref", 0.0, "motor angle read at the homing pose",
              unit="rad"),
    ParamSpec(f"{PREFIX}.homing.q2_ref", -math.pi / 2, "knee angle of the homing pose",
              unit="rad", min=-math.pi, max=0.0),
]
for _name, (_cls, _preset) in _SECTIONS.items():
    MODEL_PARAM_SPECS += _section_specs(_name, _cls, _preset)


@dataclass(frozen=True)
class Platform:
    """The knee model every node shares."""

    leg: Leg
    transmission: Transmission
    motor: MotorModel
    plant_params: PlantParams
    motor_params: MotorParams

    @property
    def kt(self) -> float:
        return self.motor_params.kt

    @property
    def total_mass(self) -> float:
        return self.leg.params.total_mass


def _section_values(values: Mapping[str, Any], section: str) -> dict[str, Any]:
    prefix = f"{PREFIX}.{section}."
    return {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}


def build_platform(values: Mapping[str, Any]) -> Platform:
    """Build the model from declared parameter values ('model.*' keys; missing -> preset).

    Raises ParameterConfigError naming the parameter and the allowed range.
    """
    try:
        leg_p = LegParams.from_mapping(_section_values(values, "leg"), f"{PREFIX}.leg") \
            if _section_values(values, "leg") else platform_leg()
        motor_p = MotorParams.from_mapping(_section_values(values, "motor"), f"{PREFIX}.motor")
        plant_p = PlantParams.from_mapping(_section_values(values, "plant"), f"{PREFIX}.plant")
        kind = values.get(f"{PREFIX}.mechanism", "ball_screw")
        if kind == "ball_screw":
            mech_vals = _section_values(values, "ball_screw")
            mech: BallScrewParams | FixedRatioParams = (
                BallScrewParams.from_mapping(mech_vals, f"{PREFIX}.ball_screw")
                if mech_vals else platform_mechanism()
            )
        elif kind == "fixed":
            mech = FixedRatioParams(k=float(values.get(f"{PREFIX}.fixed_ratio.k", 22.0)))
        else:
            raise ParameterConfigError(
                f"parameter '{PREFIX}.mechanism' = {kind!r} is not one of {', '.join(MECHANISM_TYPES)}"
            )
        homing = Homing(
            motor_angle_ref=float(values.get(f"{PREFIX}.homing.motor_angle_ref", 0.0)),
            q2_ref=float(values.get(f"{PREFIX}.homing.q2_ref", -math.pi / 2)),
        )
        return Platform(
            leg=Leg(leg_p),
            transmission=make_transmission(mech, homing),
            motor=MotorModel(motor_p),
            plant_params=plant_p,
            motor_params=motor_p,
        )
    except ModelParameterError as exc:
        raise ParameterConfigError(f"model parameter {exc}") from exc


def default_platform() -> Platform:
    return build_platform({s.name: s.default for s in MODEL_PARAM_SPECS})


def _model_groups() -> list[str]:
    """'model.mechanism', 'model.leg.*', ... in table order."""
    groups = [s.name if s.name.count(".") == 1 else s.name.rsplit(".", 1)[0] + ".*"
              for s in MODEL_PARAM_SPECS]
    return list(dict.fromkeys(groups))


def model_help_section() -> ParamSection:
    """The shared model table in a node's --help: named with where it is set and documented
    (listing all its rows in every node's help would bury the node's own)."""
    return ParamSection(
        f"The shared knee model: {len(MODEL_PARAM_SPECS)} '{PREFIX}.*' parameters "
        f"({', '.join(_model_groups())}), set for "
        "every node under '/**' in config/platform_1dof.yaml; their table is the README's "
        "\"Shared knee model\" under \"Parameters\".",
        MODEL_PARAM_SPECS, listed=False)
