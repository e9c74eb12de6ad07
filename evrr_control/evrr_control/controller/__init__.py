"""The jump controller: parameters (config), the ROS-free phase state machine (core) and the
rclpy node (node, imported on demand so the core stays usable without ROS)."""

from .config import CONTROLLER_PARAM_SPECS, NODE_NAME, JumpConfig, load_config, validate_config
from .core import CommandResult, CycleHook, JumpStateMachine, StepOutput, make_cycle_hook
from .kinematics import KneeKinematics

__all__ = [
    "CONTROLLER_PARAM_SPECS",
    "NODE_NAME",
    "CommandResult",
    "CycleHook",
    "JumpConfig",
    "JumpStateMachine",
    "KneeKinematics",
    "StepOutput",
    "load_config",
    "make_cycle_hook",
    "validate_config",
]
