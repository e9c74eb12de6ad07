"""EVRR-K model (ROS-free): mechanism, leg, motor, take-off simulation, hybrid platform plant.

SI units throughout; q2 in [-pi, 0], 0 = straight leg.  See /work/shared/evrr_model.md.
"""

from .errors import ModelParameterError
from .leg import Leg
from .mechanism import (
    BallScrewCrank,
    FixedRatio,
    Homing,
    PeakRatio,
    Transmission,
    guarded_joint_speed,
    make_transmission,
)
from .motor import MotorModel, rad_s_to_rpm, rpm_to_rad_s
from .params import (
    PLATFORM_1DOF,
    RPM,
    BallScrewParams,
    FixedRatioParams,
    LegParams,
    MotorParams,
    PlantParams,
    check_knee_angle,
    default_motor,
    default_plant,
    from_mapping,
    fullscale_leg,
    platform_leg,
    platform_mechanism,
)
from .plant import PlantState, PlatformPlant
from .takeoff import JumpResult, simulate_jump, simulate_jump_scalar_reference
from .takeoff_batch import simulate_jump_batch

__all__ = [
    "PLATFORM_1DOF",
    "RPM",
    "BallScrewCrank",
    "BallScrewParams",
    "FixedRatio",
    "FixedRatioParams",
    "Homing",
    "JumpResult",
    "Leg",
    "LegParams",
    "ModelParameterError",
    "MotorModel",
    "MotorParams",
    "PeakRatio",
    "PlantParams",
    "PlantState",
    "PlatformPlant",
    "Transmission",
    "check_knee_angle",
    "default_motor",
    "default_plant",
    "from_mapping",
    "fullscale_leg",
    "guarded_joint_speed",
    "make_transmission",
    "platform_leg",
    "platform_mechanism",
    "rad_s_to_rpm",
    "rpm_to_rad_s",
    "simulate_jump",
    "simulate_jump_batch",
    "simulate_jump_scalar_reference",
]
