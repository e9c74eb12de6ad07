"""Parameter values -> a ready JumpStateMachine (used by the node and by a composed pipeline
that steps the controller inside the driver's loop via make_cycle_hook)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..platform_params import MODEL_PARAM_SPECS, Platform, build_platform
from .config import CONTROLLER_PARAM_SPECS, NODE_NAME, PROCESS_PARAM_SPECS, load_config
from .core import JumpStateMachine

# Everything the controller node declares: its own tables and the shared 'model.*' table.
ALL_PARAM_SPECS = [*CONTROLLER_PARAM_SPECS, *PROCESS_PARAM_SPECS, *MODEL_PARAM_SPECS]


def build_state_machine(values: Mapping[str, Any], where: str = NODE_NAME,
                        platform: Platform | None = None) -> JumpStateMachine:
    """Validate the parameters (controller and model, cross-checked) and build the machine.

    Raises ParameterConfigError naming the parameters; nothing is enabled before it returns.
    """
    platform = build_platform(values) if platform is None else platform
    cfg = load_config(values, platform, where)
    return JumpStateMachine.from_platform(cfg, platform)
