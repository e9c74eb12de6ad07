"""The jump pipeline as data: which nodes, with which parameters files and overrides.

One description serves both starters: launch/jump.launch.py (ros2 launch on a ROS machine)
and evrr_drivers.launcher (our own process launcher where the `launch` package is absent).
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = "evrr_drivers"
SHARED_PARAMS = "platform_1dof.yaml"


@dataclass(frozen=True)
class NodeSpec:
    package: str
    executable: str
    name: str
    params_files: tuple[Path, ...]
    overrides: dict[str, str] = field(default_factory=dict)

    def ros_args(self) -> list[str]:
        args = ["--ros-args", "-r", f"__node:={self.name}"]
        for f in self.params_files:
            args += ["--params-file", str(f)]
        # '-p node:name:=v' lands in this node's own key, applied after the files' sections;
        # a bare '-p name:=v' would go to '/**' and lose to the node's params-file section.
        for key, value in self.overrides.items():
            args += ["-p", f"{self.name}:{key}:={value}"]
        return args


def config_dir() -> Path:
    """EVRR_CONFIG_DIR, else the checkout's config/, else the installed share/evrr_drivers/config."""
    env = os.environ.get("EVRR_CONFIG_DIR")
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[2] / "config"
    if (checkout / SHARED_PARAMS).is_file():
        return checkout
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE)) / "config"
    except Exception:  # ament index absent (plain pip install): fall back to the prefix
        return Path(sys.prefix) / "share" / PACKAGE / "config"


def jump_pipeline(
    config: Path | None = None,
    backend: str = "sim",
    bag_dir: Path | None = None,
    extra: dict[str, dict[str, str]] | None = None,
) -> list[NodeSpec]:
    """driver_node (the 1 kHz clock), jump_controller, monitor (recorder), in start order."""
    cfg = config or config_dir()
    shared = cfg / SHARED_PARAMS
    extra = extra or {}
    monitor_overrides = dict(extra.get("monitor", {}))
    if bag_dir is not None:
        monitor_overrides["bag_dir"] = str(bag_dir)
    return [
        NodeSpec("evrr_control", "monitor", "monitor", (shared, cfg / "monitor.yaml"),
                 monitor_overrides),
        NodeSpec(PACKAGE, "driver_node", "driver_node", (shared, cfg / "driver.yaml"),
                 {"backend": backend, **extra.get("driver_node", {})}),
        NodeSpec("evrr_control", "jump_controller", "jump_controller",
                 (shared, cfg / "jump_controller.yaml"), dict(extra.get("jump_controller", {}))),
    ]


def resolve_executable(package: str, executable: str) -> str:
    """The same file `ros2 run` would start: our venv's bin, PATH, or <prefix>/lib/<pkg>/."""
    local = Path(sys.executable).parent / executable
    if local.is_file():
        return str(local)
    found = shutil.which(executable)
    if found:
        return found
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "lib" / package / executable
        if prefix and candidate.is_file():
            return str(candidate)
    raise FileNotFoundError(
        f"executable '{executable}' of package '{package}' not found in {local.parent}, PATH or "
        "AMENT_PREFIX_PATH/lib/<pkg>; install the packages (ros2_ws/evrr setup or colcon build)"
    )
