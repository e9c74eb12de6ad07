"""Pre-flight checks of ROS 2 params files named on a command line, before rclpy.init().

rcl's own parser fails with terse messages; this names the file and the problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from .params import ParameterConfigError


def params_files_in(argv: Sequence[str]) -> list[Path]:
    files: list[Path] = []
    for i, arg in enumerate(argv):
        if arg == "--params-file" and i + 1 < len(argv):
            files.append(Path(argv[i + 1]))
    return files


def load_params_file(path: Path) -> dict[str, dict[str, Any]]:
    """Return {node_key: ros__parameters} of a ROS 2 params file, or raise naming the file."""
    if not path.is_file():
        raise ParameterConfigError(f"params file {path}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ParameterConfigError(f"params file {path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict) or not data:
        raise ParameterConfigError(
            f"params file {path}: expected a mapping 'node_name: {{ros__parameters: ...}}'"
        )
    result: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ParameterConfigError(
                f"params file {path}: section '{key}' has no 'ros__parameters' mapping"
            )
        params = section["ros__parameters"]
        if not isinstance(params, dict):
            raise ParameterConfigError(f"params file {path}: '{key}.ros__parameters' must be a mapping")
        result[str(key)] = params
    return result


def preflight(argv: Sequence[str]) -> None:
    for path in params_files_in(argv):
        load_params_file(path)
