"""The backend factory (evrr_drivers.backends): each backend assembled from the driver's config,
the unknown-backend error, the emulated canopen drive on a private bus with no simulator inside
CanopenDrive, the sim without python-can, and no import cycle among the drive modules."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import textwrap
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import evrr_drivers.drive as drive_module
import pytest
from evrr_drivers.backends import BACKENDS, BUILDERS, build_emulated_canopen, make_drive
from evrr_drivers.bringup import BACKEND_CHOICES
from evrr_drivers.canopen_backend import CanopenDrive, EmulatedElmoSlave
from evrr_drivers.canopen_backend.config import LOCKSTEP_REPLY_KEY
from evrr_drivers.emulated_elmo import EmulatedElmo
from evrr_drivers.sim import SimDrive, SimulatedElmoDrive
from evrr_drivers.units import DriveConfigError
from evrr_msgs_py.drive import DriveRequestKind, DriveState

from tests.support.ros_processes import ros_env

PACKAGE_DIR = Path(drive_module.__file__).resolve().parent
PERIOD = 1e-3
# Every SYNC's TPDOs waited for (the lockstep reply timeout): no load can time them out.
PATIENT = {"control_period": PERIOD, LOCKSTEP_REPLY_KEY: 5.0}


@pytest.fixture(autouse=True)
def fast_thread_switching() -> Iterator[None]:
    # Master, slave notifier and test threads share the GIL (as in test_canopen_backend).
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    yield
    sys.setswitchinterval(old)


def enable(drive, cycles: int = 10) -> list[DriveState]:
    drive.request(DriveRequestKind.ENABLE)
    states = []
    for _ in range(cycles):
        states.append(drive.exchange(0.0).state)
        if states[-1] is DriveState.OPERATION_ENABLED:
            break
    return states


def run_python(code: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=300, env=dict(os.environ) if env is None else env)


# --------------------------------------------------------------------------- the registry
def test_the_registry_is_the_backend_choices_and_drive_reexports_the_factory() -> None:
    assert BACKENDS == tuple(BUILDERS) == ("sim", "mujoco", "canopen", "ethercat")
    assert drive_module.make_drive is make_drive
    assert drive_module.BACKENDS is BACKENDS
    # the launchers' --backend choices (bringup stays import-light, so it keeps its own copy)
    assert BACKEND_CHOICES == BACKENDS


@pytest.mark.parametrize("name", ["profinet", "", "SIM", None, ["sim"]])
def test_an_unknown_backend_names_the_parameter_and_the_allowed(name: object) -> None:
    with pytest.raises(DriveConfigError, match=r"backend.*allowed one of sim, mujoco, canopen, ethercat") as err:
        make_drive(name, {})
    assert err.value.field == "backend" and err.value.value == name


# --------------------------------------------------------------------------- each backend
def test_sim_backend() -> None:
    drive = make_drive("sim", {"control_period": PERIOD, "q2_0": -2.0})
    assert isinstance(drive, SimDrive)
    drive.open()
    try:
        assert enable(drive)[-1] is DriveState.OPERATION_ENABLED
        assert drive.sim_truth() is not None
    finally:
        drive.close()


def test_canopen_backend_on_the_configured_bus() -> None:
    channel = f"test-factory-{uuid.uuid4().hex[:10]}"
    sim = SimDrive({})
    sim.open()
    with EmulatedElmoSlave(sim.device, node_id=4, channel=channel) as slave:
        # The sim settings the driver passes along with any canopen config are accepted.
        drive = make_drive("canopen", {"canopen.interface": "virtual", "canopen.channel": channel,
                                       "canopen.node_id": 4, "canopen.sdo_timeout_s": 2.0,
                                       "q2_0": -2.0, **PATIENT})
        assert isinstance(drive, CanopenDrive) and not drive.config.emulate
        assert "exchange" not in vars(drive)  # no emulator: nothing set up around the loop
        drive.open()
        try:
            assert slave.nmt_state == "OPERATIONAL"
            assert enable(drive)[-1] is DriveState.OPERATION_ENABLED
            assert drive.sim_truth() is None  # hardware has no ground truth
        finally:
            drive.close()
    sim.close()


def test_make_drive_builds_the_emulated_canopen_backend() -> None:
    drive = make_drive("canopen", {"canopen.emulate": True, **PATIENT})
    assert isinstance(drive, CanopenDrive) and drive.config.emulate
    drive.open()
    try:
        assert enable(drive)[-1] is DriveState.OPERATION_ENABLED
        assert drive.sim_truth() is not None
    finally:
        drive.close()
    assert drive.sim_truth() is None


def test_emulated_canopen_has_a_private_bus_and_no_simulator_in_the_drive() -> None:
    drive, emulator = build_emulated_canopen({"q2_0": -2.0, **PATIENT})
    other, other_emulator = build_emulated_canopen(PATIENT)
    assert emulator.channel != other_emulator.channel
    simulator_types = (SimDrive, SimulatedElmoDrive, EmulatedElmoSlave, EmulatedElmo)

    def holds_no_simulator() -> None:
        # Hooks are plain callables; no attribute is the simulator, its slave or the emulator.
        for name, value in vars(drive).items():
            assert not isinstance(value, simulator_types), name

    holds_no_simulator()
    channels = can.interfaces.virtual.channels
    drive.open()
    try:
        holds_no_simulator()
        # Only the master's end and the slave's are on the channel, the slave on the sim device.
        assert len(channels[emulator.channel]) == 2
        assert drive._bus.channel_id == emulator.channel  # the bus the factory handed over
        assert emulator.slave.device is emulator.sim.device
        assert enable(drive)[-1] is DriveState.OPERATION_ENABLED
        assert drive.sim_truth().q2 == emulator.sim_truth().q2
        # The fault text carries the emulated drive's own words.
        emulator.sim.device.inject_fault(0x2310, "factory test fault")
        for _ in range(10):
            fb = drive.exchange(0.0)
            if fb.state is DriveState.FAULT:
                break
        assert fb.state is DriveState.FAULT
        assert "0x2310" in fb.fault_text and "factory test fault" in fb.fault_text, fb.fault_text
    finally:
        drive.close()
    assert not channels.get(emulator.channel)  # both ends shut down
    assert emulator.slave is None and drive.sim_truth() is None
    other.close()  # never opened: nothing was started


def test_canopen_drive_alone_does_not_host_the_emulator() -> None:
    with pytest.raises(DriveConfigError, match=r"canopen\.emulate.*evrr_drivers\.backends"):
        CanopenDrive({"canopen.emulate": True})


def test_emulated_settings_are_checked_when_built() -> None:
    with pytest.raises(DriveConfigError, match=r"q2_0"):
        build_emulated_canopen({"q2_0": 1.0})
    with pytest.raises(DriveConfigError, match=r"no_such_key"):
        make_drive("canopen", {"canopen.emulate": True, "no_such_key": 1})


def test_the_slave_takes_the_scheduling_of_the_first_exchange_thread(monkeypatch) -> None:
    """Set up by the factory around the first exchange() (the loop thread gets its real-time
    policy only once it runs), once; then CanopenDrive.exchange itself, untouched."""
    drive, emulator = build_emulated_canopen(PATIENT)
    assert "exchange" in vars(drive)
    drive.open()
    calls: list[tuple[int, int, int]] = []
    try:
        assert emulator.follow_caller_scheduling() is False  # a SCHED_OTHER caller: unchanged
        monkeypatch.setattr(emulator.slave, "match_scheduling",
                            lambda policy, prio: calls.append((policy, prio,
                                                               threading.get_ident())) or True)
        monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_FIFO)
        monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(42))
        loop = threading.Thread(target=drive.exchange, args=(0.0,))
        loop.start()
        loop.join(10.0)
        drive.exchange(0.0)
        assert calls == [(os.SCHED_FIFO, 42, loop.ident)]
        assert "exchange" not in vars(drive)
    finally:
        monkeypatch.undo()
        drive.close()


# --------------------------------------------------------------------------- imports
def test_the_sim_backend_and_the_driver_node_run_without_python_can(ros_domain) -> None:
    result = run_python("""
        import importlib.abc
        import sys

        class NoCan(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.partition(".")[0] in ("can", "canopen"):
                    raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
                return None

        sys.meta_path.insert(0, NoCan())
        try:
            import can  # noqa: F401
        except ModuleNotFoundError:
            pass
        else:
            raise SystemExit("the blocker did not block")

        from evrr_drivers.drive import DriveConfigError, make_drive
        from evrr_msgs_py.drive import DriveRequestKind, DriveState

        drive = make_drive("sim", {"control_period": 0.001})
        drive.open()
        drive.request(DriveRequestKind.ENABLE)
        states = [drive.exchange(0.0).state for _ in range(8)]
        assert states[-1] is DriveState.OPERATION_ENABLED, states
        assert drive.sim_truth() is not None
        drive.close()
        try:
            make_drive("canopen", {})
        except DriveConfigError as exc:
            print("canopen:", exc)
        # The driver node itself: declared, configured and activated on the sim, no CAN.
        import os
        import rclpy
        from rclpy.context import Context
        from rclpy.parameter import Parameter
        from evrr_drivers.driver.node import DriverNode

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        context = Context()
        rclpy.init(context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
        node = DriverNode(context=context, parameter_overrides=[
            Parameter("sched_priority", value=0), Parameter("lock_memory", value=False)])
        assert node.lifecycle_state() == "active", node.lifecycle_state()
        node.close()
        node.destroy_node()
        context.try_shutdown()
        leaked = sorted(m for m in sys.modules if m.partition(".")[0] in ("can", "canopen"))
        assert not leaked, leaked
        print("sim ok")
    """, env=ros_env(ros_domain))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "sim ok" in result.stdout
    assert "backend = 'canopen'" in result.stdout
    assert "canopen backend unavailable" in result.stdout


# The modules that assemble drives; their packages come with them.
FACTORY_MODULES = [
    "evrr_drivers.drive",
    "evrr_drivers.backends",
    "evrr_drivers.emulated_elmo",
    "evrr_drivers.sim.backend",
    "evrr_drivers.canopen_backend.backend",
]


@pytest.mark.slow
def test_the_drive_modules_import_fresh_in_every_order() -> None:
    """Each order in one process, every evrr_drivers module forgotten before the next: an
    import cycle shows as a partly initialised module for some module imported first."""
    result = run_python(f"""
        import importlib
        import itertools
        import sys

        failures = []
        orders = list(itertools.permutations({FACTORY_MODULES!r}))
        for order in orders:
            for name in [m for m in sys.modules if m.partition(".")[0] == "evrr_drivers"]:
                del sys.modules[name]
            try:
                for name in order:
                    importlib.import_module(name)
            except Exception as exc:
                failures.append(f"{{order}}: {{exc!r}}")
        print(len(orders), "orders")
        print("\\n".join(failures[:5]))
        sys.exit(1 if failures else 0)
    """)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "120 orders" in result.stdout


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(node: ast.Import | ast.ImportFrom, path: Path) -> tuple[str, set[str]]:
    """(the absolute module an import statement of `path` names, the names it takes from it
    as absolute names: `from X import a` may load the submodule X.a)."""
    if isinstance(node, ast.Import):
        return "", {a.name for a in node.names}
    target = node.module or ""
    if node.level:
        name = _module_name(path)
        base = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for _ in range(node.level - 1):
            base = base.rpartition(".")[0]
        target = f"{base}.{target}" if target else base
    return target, {f"{target}.{a.name}" for a in node.names}


def _top_level_imports(path: Path, modules: set[str]) -> set[str]:
    """The package's modules `path` imports when it is imported (not inside functions, not
    under `if TYPE_CHECKING:`)."""
    found: set[str] = set()
    body = list(ast.parse(path.read_text()).body)
    while body:
        node = body.pop(0)
        if isinstance(node, ast.Try):
            body.extend(node.body)
        elif isinstance(node, ast.If) and "TYPE_CHECKING" not in ast.unparse(node.test):
            body.extend(node.body + node.orelse)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            target, names = _imported(node, path)
            # `from pkg import submodule` needs the submodule (pkg's __init__ is its parent).
            found.update((names & modules) or {target})
    return found & modules


def test_no_module_level_import_cycle_among_the_drive_modules() -> None:
    files = [PACKAGE_DIR / f for f in ("drive.py", "backends.py", "emulated_elmo.py", "units.py",
                                       "cia402.py")]
    files += sorted((PACKAGE_DIR / "sim").glob("*.py"))
    files += sorted((PACKAGE_DIR / "canopen_backend").glob("*.py"))
    modules = {_module_name(f) for f in files}
    graph = {_module_name(f): _top_level_imports(f, modules) for f in files}
    assert "evrr_drivers.backends" in graph["evrr_drivers.drive"]  # the scan sees imports
    # drive.py and the factory import no backend when they are imported.
    for name in ("evrr_drivers.drive", "evrr_drivers.backends"):
        assert not {m for m in graph[name] if ".sim" in m or ".canopen_backend" in m}, name
    # CanopenDrive's module knows nothing of the simulator, not even inside a function.
    backend_py = PACKAGE_DIR / "canopen_backend" / "backend.py"
    for node in ast.walk(ast.parse(backend_py.read_text())):
        if isinstance(node, ast.Import | ast.ImportFrom):
            target, names = _imported(node, backend_py)
            for name in {target} | names:
                assert not name.startswith("evrr_drivers.sim"), ast.unparse(node)

    def cycle_from(start: str, path: list[str]) -> list[str] | None:
        for nxt in sorted(graph.get(path[-1], ())):
            if nxt == start:
                return [*path, nxt]
            if nxt not in path:
                found = cycle_from(start, [*path, nxt])
                if found:
                    return found
        return None

    cycles = [c for m in sorted(graph) if (c := cycle_from(m, [m]))]
    assert not cycles, " -> ".join(cycles[0])
