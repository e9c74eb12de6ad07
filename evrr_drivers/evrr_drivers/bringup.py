"""The jump pipeline as data: which nodes, with which parameters files and overrides.

One description serves both starters: launch/jump.launch.py (ros2 launch on a ROS machine)
and evrr_drivers.launcher (our own process launcher where the `launch` package is absent).
"""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Sequence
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
    # {node name: {parameter: value}}; a process hosting composed nodes has several.
    overrides: dict[str, dict[str, str]] = field(default_factory=dict)
    composed: bool = False  # several nodes in one process: no __node remap
    # A managed node the starter takes to this lifecycle state through the lifecycle
    # services (like a controller spawner); the node itself starts unconfigured. None: not
    # managed by the starter (a node without a lifecycle, or one on its own autostart).
    lifecycle_goal: str | None = None

    @property
    def fqn(self) -> str:
        return "/" + self.name

    def ros_args(self) -> list[str]:
        args = ["--ros-args"]
        if not self.composed:
            args += ["-r", f"__node:={self.name}"]
        for f in self.params_files:
            args += ["--params-file", str(f)]
        # '-p node:name:=v' lands in this node's own key, applied after the files' sections;
        # a bare '-p name:=v' would go to '/**' and lose to the node's params-file section.
        for node, params in self.overrides.items():
            for key, value in params.items():
                args += ["-p", f"{node}:{key}:={value}"]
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


CONFIG_DIR_HELP = ("directory of the params files platform_1dof.yaml, driver.yaml, "
                   "jump_controller.yaml and monitor.yaml (default: $EVRR_CONFIG_DIR, else the "
                   "checkout's config/, else the installed share/evrr_drivers/config)")

PIPELINE_FORMS = ("composed", "processes")
CLOCKS = ("realtime", "lockstep")
# driver_node's 'autostart' choices (driver.config.AUTOSTART_CHOICES; this module stays
# import-light for launch files, tests/test_driver_lifecycle.py checks the two agree).
DRIVER_STATES = ("active", "inactive", "unconfigured")


OVERRIDE_NODES = ("driver_node", "jump_controller", "monitor")

# The launchers' --backend (evrr_drivers.backends.BACKENDS; tests/test_backend_factory.py
# checks the two agree, this module stays import-light).
BACKEND_CHOICES = ("sim", "mujoco", "canopen", "ethercat")
BACKEND_HELP = ("drive backend: sim (the simulated Elmo on the platform model), mujoco (the "
                "same simulated Elmo on MuJoCo's physics), canopen (a real Elmo on can0, "
                "driver_node's canopen.* parameters; add --set driver_node:canopen.emulate=true "
                "for the emulated one) or ethercat (Elmo drives over EtherCAT on "
                "ethercat.interface, root; --set driver_node:ethercat.emulate=true for emulated "
                "slaves on a private veth link) (default: %(default)s)")


def backend_refusal(backend: str, extra: dict[str, dict[str, str]]) -> str | None:
    """Why this user cannot run `backend` (None if it can): checked before any process
    starts, so nothing is enabled. The ethercat backend needs root (raw sockets; with
    ethercat.emulate also network namespaces); the driver inherits our privileges."""
    if backend != "ethercat":
        return None
    from .ethercat_backend.netns import missing_privileges

    emulate = _is_true(extra.get("driver_node", {}).get("ethercat.emulate"))
    missing = missing_privileges(emulate)
    return ("--backend ethercat needs " + "; ".join(missing)) if missing else None


def parse_overrides(items: Sequence[str]) -> dict[str, dict[str, str]]:
    """['driver_node:watchdog_ms=20', ...] -> {'driver_node': {'watchdog_ms': '20'}} (the
    values stay text: rcl parses them as YAML, like `-p`). ValueError names a malformed item."""
    extra: dict[str, dict[str, str]] = {}
    for item in items:
        node, sep1, rest = item.partition(":")
        key, sep2, value = rest.partition("=")
        if not (sep1 and sep2 and node in OVERRIDE_NODES and key):
            raise ValueError(f"--set {item!r}: expected NODE:PARAM=VALUE with NODE one of "
                             f"{', '.join(OVERRIDE_NODES)}")
        extra.setdefault(node, {})[key] = value
    return extra


def node_param_tables() -> dict[str, list]:
    """The parameter table of each node --set may address (imported here: the node modules
    pull in rclpy and the model)."""
    from evrr_control.monitor import node as monitor

    from evrr_control import controller

    from .driver import config as driver_node

    return {"driver_node": driver_node.ALL_PARAM_SPECS,
            "jump_controller": controller.ALL_PARAM_SPECS, "monitor": monitor.PARAM_SPECS}


def check_overrides(extra: dict[str, dict[str, str]]) -> None:
    """--set values against the node's own table, typed as rcl will type them, before any
    process starts: a wrong type, an unknown name or a value out of range is a
    ParameterConfigError (a ValueError) naming the node, the --set, the value and what the
    parameter must be. (rcl would keep a file's value of another type without a word.)"""
    from evrr_msgs_py.overrides import check_override_text

    tables = node_param_tables()
    for node, params in extra.items():
        for key, value in params.items():
            check_override_text(tables[node], node, key, value, f"--set {node}:{key}={value}")


def lockstep_overrides(form: str, operators: Sequence[str] = ()) -> dict[str, dict[str, str]]:
    """What `clock: lockstep` sets on every node of a pipeline: use_sim_time everywhere, the
    driver's clock and its participants (the monitor; a separate controller, which also
    answers every state; the operators that schedule commands, e.g. evrr_jump's)."""
    participants = ["monitor", *(["jump_controller"] if form == "processes" else []),
                    *operators]
    driver = {"use_sim_time": "true", "clock": "lockstep",
              "lockstep.participants": "[" + ", ".join(f"'{p}'" for p in participants) + "]",
              "lockstep.command_source": "jump_controller" if form == "processes" else "''"}
    if form == "processes":
        # The EventsExecutor: every state waits for its answer, so the executor's cost per
        # callback is the clock's pace (measured: 16 s instead of 29 s for the whole
        # evrr_jump run); it serves callbacks in arrival order, which keeps a drive request
        # (acknowledged before its command is sent) ahead of that command. (The shipped
        # default too; set here so a params file asking for 'single' cannot change it.)
        driver["executor"] = "events"
    return {"driver_node": driver, "jump_controller": {"use_sim_time": "true"},
            "monitor": {"use_sim_time": "true"}}


def _is_true(text: str | None) -> bool:
    return str(text).strip().lower() in ("true", "1", "yes", "on")


def check_clock(params: dict[str, dict[str, str]]) -> None:
    """One clock for the whole pipeline: use_sim_time on a node needs the driver's lockstep
    clock (nothing else publishes /clock, its timers would never fire), and the lockstep
    clock needs use_sim_time on every node (a node on wall time cannot be paced by it).
    ValueError names the node and the setting."""
    lockstep = params["driver_node"].get("clock", "realtime").strip("'\" ") == "lockstep"
    for node, values in params.items():
        sim_time = _is_true(values.get("use_sim_time"))
        if sim_time and not lockstep:
            raise ValueError(f"{node}:use_sim_time=true without the driver's lockstep clock: "
                             "nothing would publish /clock and the node's timers would never "
                             "fire (use --clock lockstep)")
        if lockstep and not sim_time:
            raise ValueError(f"driver_node:clock=lockstep but {node} is not on simulation time "
                             f"({node}:use_sim_time is not true; use --clock lockstep)")


def jump_pipeline(
    config: Path | None = None,
    backend: str = "sim",
    bag_dir: Path | None = None,
    extra: dict[str, dict[str, str]] | None = None,
    form: str = "composed",
    clock: str = "realtime",
    operators: Sequence[str] = (),
    driver_state: str = "active",
) -> list[NodeSpec]:
    """The monitor (recorder) first, then the driver (the 1 kHz clock) and the controller:
    composed in one process (jump_pipeline: the controller stepped in the driver's cycle, no
    DDS hop on the 1 kHz path) or as two processes (driver_node, jump_controller).
    clock='lockstep': simulation time owned by the driver (lockstep_overrides); `operators`
    are further lockstep participants (nodes that hold the clock for their commands).
    driver_state: the lifecycle state to leave driver_node in: active, or inactive /
    unconfigured for a lifecycle manager (or the user: /driver_node/change_state) to take it
    on. As separate processes the driver starts unconfigured and the starter drives it there
    through its lifecycle services (NodeSpec.lifecycle_goal, as a controller spawner does).
    Composed, the driver is the controller's host in one process: it goes there by itself
    (its 'autostart'), no service round trip in the start-up."""
    if form not in PIPELINE_FORMS:
        raise ValueError(f"pipeline form {form!r} unknown; allowed: {', '.join(PIPELINE_FORMS)}")
    if driver_state not in DRIVER_STATES:
        raise ValueError(f"driver state {driver_state!r} unknown; allowed: "
                         f"{', '.join(DRIVER_STATES)}")
    if clock not in CLOCKS:
        raise ValueError(f"clock {clock!r} unknown; allowed: {', '.join(CLOCKS)}")
    cfg = config or config_dir()
    shared = cfg / SHARED_PARAMS
    extra = extra or {}
    check_overrides(extra)
    base = lockstep_overrides(form, operators) if clock == "lockstep" else {}
    monitor = {**base.get("monitor", {}), **extra.get("monitor", {})}
    if bag_dir is not None:
        monitor["bag_dir"] = str(bag_dir)
    autostart = driver_state if form == "composed" else "unconfigured"
    driver = {"backend": backend, "autostart": autostart, **base.get("driver_node", {}),
              **extra.get("driver_node", {})}
    controller = {**base.get("jump_controller", {}), **extra.get("jump_controller", {})}
    check_clock({"driver_node": driver, "jump_controller": controller, "monitor": monitor})
    specs = [NodeSpec("evrr_control", "monitor", "monitor", (shared, cfg / "monitor.yaml"),
                      {"monitor": monitor})]
    if form == "composed":
        specs.append(NodeSpec(
            PACKAGE, "jump_pipeline", "jump_pipeline",
            (shared, cfg / "driver.yaml", cfg / "jump_controller.yaml"),
            {"driver_node": driver, "jump_controller": controller}, composed=True))
    else:
        specs.append(NodeSpec(PACKAGE, "driver_node", "driver_node",
                              (shared, cfg / "driver.yaml"), {"driver_node": driver},
                              lifecycle_goal=driver_state))
        specs.append(NodeSpec("evrr_control", "jump_controller", "jump_controller",
                              (shared, cfg / "jump_controller.yaml"),
                              {"jump_controller": controller}))
    return specs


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
