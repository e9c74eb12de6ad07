"""A platform YAML (config/platform_1dof.yaml or a user's) as the model objects."""

from __future__ import annotations

import os
from pathlib import Path

from evrr_msgs_py.params import ParameterConfigError

from ..analysis.jump_analysis import model_values_from_files
from ..platform_params import MODEL_PARAM_SPECS, Platform, build_platform

PLATFORM_FILE = "platform_1dof.yaml"


def default_platform_path() -> Path:
    """$EVRR_CONFIG_DIR/platform_1dof.yaml, else config/ of the working directory, else the
    checkout's config/."""
    env = os.environ.get("EVRR_CONFIG_DIR")
    if env:
        return Path(env) / PLATFORM_FILE
    local = Path("config") / PLATFORM_FILE
    if local.is_file():
        return local
    return Path(__file__).resolve().parents[3] / "config" / PLATFORM_FILE


def load_platform(path: Path) -> Platform:
    """The platform of a ROS params file's 'model.*' parameters (presets for the rest).

    ParameterConfigError names the file and the problem (missing, not YAML, an unknown or
    invalid model parameter, no model parameters at all)."""
    given = model_values_from_files([path])
    if not given:
        raise ParameterConfigError(f"params file {path}: no 'model.*' parameters (not a "
                                   "platform file such as config/platform_1dof.yaml)")
    values = {s.name: s.default for s in MODEL_PARAM_SPECS}
    values.update(given)
    return build_platform(values)
