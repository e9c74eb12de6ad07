"""The jump controller (evrr_model.md §7): parameters (config), the ROS-free phase state
machine (core, kinematics), parameter values -> machine (factory) and the rclpy node (node,
not imported here)."""

from .config import (
    CONTROLLER_PARAM_SPECS,
    NODE_NAME,
    PROCESS_PARAM_SPECS,
    JumpConfig,
    load_config,
    validate_config,
)
from .core import CommandResult, CycleHook, JumpStateMachine, StepOutput, make_cycle_hook
from .factory import ALL_PARAM_SPECS, build_state_machine
from .kinematics import KneeKinematics

__all__ = [
    "ALL_PARAM_SPECS",
    "CONTROLLER_PARAM_SPECS",
    "NODE_NAME",
    "PROCESS_PARAM_SPECS",
    "CommandResult",
    "CycleHook",
    "JumpConfig",
    "JumpStateMachine",
    "KneeKinematics",
    "StepOutput",
    "build_state_machine",
    "load_config",
    "make_cycle_hook",
    "validate_config",
]
