"""The backend factory: one place that turns the `backend` parameter and its config into a Drive.

BUILDERS is the registry, backend name -> builder(config) -> Drive; BACKENDS (the driver's
`backend` choices) is its keys in order. A builder imports its backend when it is called, so
a backend's libraries are needed only when it is chosen (the sim runs without python-can), and
neither this module nor evrr_drivers.drive imports a backend at import time.

- sim: sim.backend.SimDrive(config).
- mujoco: sim.mujoco_drive.MujocoDrive(config): the same simulated Elmo on MuJoCo's physics
  (evrr_control.sim_mujoco.MujocoPlant); one axis.
- canopen: canopen_backend.backend.CanopenDrive on canopen.interface / canopen.channel. The
  sim backend's settings the driver passes along are accepted; on hardware only peak_current
  is used (checked against the drive's units).
- canopen with canopen.emulate = true: build_emulated_canopen(): the simulated drive and an
  EmulatedElmoSlave on a private virtual channel (emulated_elmo.EmulatedElmo); CanopenDrive
  gets only callables (open_bus, on_release, fault_detail, sim_truth), and the slave's thread
  takes the real-time scheduling of the thread of the first exchange() (the control loop's).

N axes on one bus (what the driver node runs, DriveAxes below): make_axes(backend, config)
with config = a backend's one-drive config (shared by every axis) plus AXES_KEY: one mapping per
axis, {'name': ..., and the keys where this axis differs (e.g. 'q2_0', 'max_current_a',
'canopen.node_id')}. AXES_BUILDERS holds a builder per backend:
- sim: sim.axes.SimAxes: one simulated drive and plant per axis, stepped in axis order.
- canopen: canopen_backend.backend.CanopenAxes: one bus, one canopen.Network, a node per axis;
  each period the RPDOs of every node, ONE SYNC, then every node's TPDOs. With canopen.emulate
  the EmulatedElmo hosts one slave per node id on the private virtual bus.

- ethercat: ethercat_backend.backend.EthercatDrive / EthercatAxes: a pysoem (SOEM) master on
  ethercat.interface (in ethercat.netns), one slave per axis in line order, ONE LRW frame per
  period for all of them (working counter checked every cycle). With ethercat.emulate the
  master's raw socket is on one end of a veth pair in a network namespace of its own and the
  emulated Elmo slaves (ethercat_emulator, a separate process: pysoem holds the GIL while it
  waits for a frame) answer on the other end; root is needed for both. pysoem is imported only
  when the backend is built.

A later backend: a builder `_build_<name>(config: Mapping) -> Drive` that
imports its module inside, and an entry in BUILDERS (and AXES_BUILDERS). An unknown name is a
DriveConfigError naming `backend` and the allowed values.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from .units import DriveConfigError

if TYPE_CHECKING:  # only for annotations: importing them here would import every backend
    from evrr_msgs_py.drive import DriveRequestKind, DriveState
    from evrr_msgs_py.sim import SimTruth

    from .canopen_backend.backend import CanopenAxes, CanopenDrive
    from .canopen_backend.config import CanopenConfig
    from .drive import Drive, DriveFeedback
    from .emulated_elmo import EmulatedElmo
    from .units import ElmoUnits

Builder = Callable[[Mapping[str, Any]], "Drive"]
AxesBuilder = Callable[[Mapping[str, Any]], "DriveAxes"]
AXES_KEY = "axes"
NAME_KEY = "name"


class DriveAxes(ABC):
    """N CiA 402 drives (axes) of one backend on one bus, exchanged against ONE SYNC per
    control period: what the driver's cycle runs (a one-axis Drive runs as SingleAxis). Axis i
    is names[i] everywhere (targets, feedback, units). Requests and safe stops go to every
    axis: the axes power up and stop together."""

    backend_name: str
    names: tuple[str, ...]

    @property
    @abstractmethod
    def units(self) -> tuple[ElmoUnits, ...]:
        """Each axis's Elmo units (the canopen backend reads them from its drives in open())."""

    @abstractmethod
    def open(self) -> None:
        """Every axis set up and left disabled (may block). DriveConfigError / DriveError."""

    @abstractmethod
    def request(self, kind: DriveRequestKind) -> None:
        """The power-state goal of every axis (non-blocking, walked by the exchanges)."""

    @abstractmethod
    def exchange(self, iq_targets: Sequence[float]) -> Sequence[DriveFeedback]:
        """ONE control period for every axis: target i to axis i, one feedback per axis."""

    @abstractmethod
    def safe_stop(self, reason: str) -> None:
        """Every axis: zero target from now on, quick stop, then disable."""

    @abstractmethod
    def close(self) -> None:
        """Every axis: zero current, disabled, bus released. Idempotent."""

    @property
    @abstractmethod
    def states(self) -> tuple[DriveState, ...]:
        """The state read in the last period, per axis."""

    @property
    @abstractmethod
    def statuswords(self) -> tuple[int, ...]:
        """The statusword read in the last period, per axis."""

    def sim_truth(self) -> SimTruth | None:
        """The first axis's simulation ground truth; None on real hardware."""
        return None

    # Optional: a one-axis backend may offer exchange_one(iq) -> DriveFeedback, its axis's
    # period without the sequences (the driver's one-axis cycle calls it every period).


class SequencedAxes(DriveAxes):
    """DriveAxes over a bus whose axes (self.axes) each keep the Elmo units read in open()
    (`units`, None before) and their CiA 402 sequencing (`seq`, a DriveSequencing): the
    canopen and ethercat masters."""

    axes: Sequence[Any]

    @property
    def units(self) -> tuple[ElmoUnits, ...]:
        if any(a.units is None for a in self.axes):
            from .units import DriveError

            raise DriveError(f"{self.backend_name} drive units are read from the drives "
                             "(0x6075) in open()")
        return tuple(a.units for a in self.axes)

    @property
    def states(self) -> tuple[DriveState, ...]:
        return tuple(a.seq.state for a in self.axes)

    @property
    def statuswords(self) -> tuple[int, ...]:
        return tuple(a.seq.statusword for a in self.axes)


class SingleAxis(DriveAxes):
    """A one-axis Drive (make_drive's) as DriveAxes, the axis named `name`."""

    def __init__(self, drive: Drive, name: str = "knee") -> None:
        self.drive = drive
        self.backend_name = drive.backend_name
        self.names = (name,)
        one = self.exchange_one = drive.exchange  # the cycle's one-axis path calls it directly
        self.exchange = lambda iq_targets: (one(iq_targets[0]),)
        truth_values = getattr(drive, "sim_truth_values", None)
        if truth_values is not None:
            self.sim_truth_values = truth_values

    @property
    def units(self) -> tuple[ElmoUnits, ...]:
        return (self.drive.units,)

    def open(self) -> None:
        self.drive.open()

    def request(self, kind: DriveRequestKind) -> None:
        self.drive.request(kind)

    def exchange(self, iq_targets: Sequence[float]) -> Sequence[DriveFeedback]:
        return (self.drive.exchange(iq_targets[0]),)  # (replaced per instance in __init__)

    def safe_stop(self, reason: str) -> None:
        self.drive.safe_stop(reason)

    def close(self) -> None:
        self.drive.close()

    @property
    def states(self) -> tuple[DriveState, ...]:
        return (self.drive.state,)

    @property
    def statuswords(self) -> tuple[int, ...]:
        return (int(getattr(self.drive, "statusword", 0)),)

    def sim_truth(self) -> SimTruth | None:
        return self.drive.sim_truth()


def as_axes(drive: Drive | DriveAxes, name: str = "knee") -> DriveAxes:
    """DriveAxes as they are; a one-axis Drive as SingleAxis."""
    return drive if isinstance(drive, DriveAxes) else SingleAxis(drive, name)


def axes_settings(config: Mapping[str, Any]) -> tuple[dict[str, Any], list[tuple[str, dict]]]:
    """(the shared one-drive config, [(axis name, its overrides)]) of a make_axes config;
    no axes, a nameless or repeated axis, or an axis that is not a mapping -> DriveConfigError
    naming 'axes'."""
    if not isinstance(config, Mapping):
        raise DriveConfigError("config", config, "a mapping of drive settings")
    shared = {k: v for k, v in config.items() if k != AXES_KEY}
    axes = config.get(AXES_KEY, [{NAME_KEY: "knee"}])
    if isinstance(axes, str | bytes | Mapping) or not isinstance(axes, Sequence) or not axes:
        raise DriveConfigError(AXES_KEY, axes, "a non-empty list of axes ({'name': ...})")
    out: list[tuple[str, dict]] = []
    for axis in axes:
        name = axis.get(NAME_KEY) if isinstance(axis, Mapping) else None
        if not isinstance(name, str) or not name:
            raise DriveConfigError(AXES_KEY, axis, "a mapping with a non-empty 'name'")
        if name in (n for n, _ in out):
            raise DriveConfigError(AXES_KEY, name, "each axis name once")
        out.append((name, {k: v for k, v in axis.items() if k != NAME_KEY}))
    return shared, out


def _build_sim(config: Mapping[str, Any]) -> Drive:
    from .sim.backend import SimDrive

    return SimDrive(config)


def _build_mujoco(config: Mapping[str, Any]) -> Drive:
    from .sim.mujoco_drive import MujocoDrive

    return MujocoDrive(config)


def _canopen_config(config: Mapping[str, Any]) -> tuple[CanopenConfig, dict[str, Any]]:
    """(CanopenConfig, the emulated drive's settings); python-can or canopen missing ->
    DriveConfigError naming the backend."""
    try:
        from .canopen_backend import backend as _needs_python_can  # noqa: F401
        from .canopen_backend.config import CanopenConfig
    except ImportError as exc:
        raise DriveConfigError("backend", "canopen",
                               f"an installed backend (canopen backend unavailable: {exc})"
                               ) from exc
    from .sim.backend import sim_config_keys

    # The driver passes the sim settings with any canopen config (the emulated drive's).
    return CanopenConfig.from_mapping(config, sim_config_keys())


def _build_canopen(config: Mapping[str, Any]) -> Drive:
    cfg, settings = _canopen_config(config)
    if cfg.emulate:
        return _emulated_canopen(cfg, settings)[0]
    from .canopen_backend.backend import CanopenDrive

    return CanopenDrive(cfg)


def _build_ethercat(config: Mapping[str, Any]) -> Drive:
    from .ethercat_backend.backend import build_ethercat

    return build_ethercat(config)


def _build_ethercat_axes(config: Mapping[str, Any]) -> DriveAxes:
    from .ethercat_backend.backend import build_ethercat_axes

    return build_ethercat_axes(config)


def _build_sim_axes(config: Mapping[str, Any]) -> DriveAxes:
    from .sim.axes import SimAxes

    return SimAxes(config)


def _build_canopen_axes(config: Mapping[str, Any]) -> DriveAxes:
    shared, axes = axes_settings(config)
    per_axis = [_canopen_config({**shared, **overrides}) for _, overrides in axes]
    configs = [cfg for cfg, _ in per_axis]
    names = tuple(name for name, _ in axes)
    from .canopen_backend.backend import CanopenAxes

    if configs[0].emulate:
        return _emulated_canopen_axes(configs, [s for _, s in per_axis], names)[0]
    return CanopenAxes(configs, names)


def build_emulated_canopen_axes(config: Mapping[str, Any]) -> tuple[CanopenAxes, EmulatedElmo]:
    """build_emulated_canopen for N axes (make_axes' config): the bus and its emulator (one
    slave per node id, each on its own simulated drive and plant)."""
    shared, axes = axes_settings(config)
    per_axis = [_canopen_config({**shared, **overrides}) for _, overrides in axes]
    configs = [dataclasses.replace(cfg, emulate=True) for cfg, _ in per_axis]
    return _emulated_canopen_axes(configs, [s for _, s in per_axis],
                                  tuple(name for name, _ in axes))


def _emulated_canopen_axes(configs: Sequence[CanopenConfig], settings: Sequence[Mapping],
                           names: tuple[str, ...]) -> tuple[CanopenAxes, EmulatedElmo]:
    from .canopen_backend.backend import CanopenAxes
    from .emulated_elmo import EmulatedElmo

    emulator = EmulatedElmo(settings, [cfg.node_id for cfg in configs])
    axes = CanopenAxes(configs, names, open_bus=emulator.open_bus, on_release=emulator.release,
                       fault_details=[emulator.fault_detail_of(i) for i in range(len(configs))],
                       sim_truth=emulator.sim_truth)
    _before_first_call(axes, "exchange", emulator.follow_caller_scheduling)
    return axes, emulator


def build_emulated_canopen(config: Mapping[str, Any]) -> tuple[CanopenDrive, EmulatedElmo]:
    """The canopen backend on the emulated Elmo (canopen.emulate implied), and the emulator
    (its slave and simulated drive, for tests and tools; the drive works without it kept)."""
    cfg, settings = _canopen_config(config)
    return _emulated_canopen(dataclasses.replace(cfg, emulate=True), settings)


def _emulated_canopen(cfg: CanopenConfig, settings: Mapping[str, Any]
                      ) -> tuple[CanopenDrive, EmulatedElmo]:
    from .canopen_backend.backend import CanopenDrive
    from .emulated_elmo import EmulatedElmo

    emulator = EmulatedElmo(settings, cfg.node_id)
    drive = CanopenDrive(cfg, open_bus=emulator.open_bus, on_release=emulator.release,
                         fault_detail=emulator.fault_detail, sim_truth=emulator.sim_truth)
    _before_first_call(drive, "exchange", emulator.follow_caller_scheduling)
    return drive, emulator


def _before_first_call(obj: Any, name: str, hook: Callable[[], object]) -> None:
    """obj.<name>(...) calls hook() once first, from the caller's thread (the loop's, which
    gets its scheduling only once it runs); then the class's method is back, at no cost."""
    method = getattr(obj, name)
    pending = True

    def first_call(*args: Any, **kwargs: Any) -> Any:
        nonlocal pending
        if pending:  # a caller holding on to this function gets the hook once as well
            pending = False
            vars(obj).pop(name, None)
            hook()
        return method(*args, **kwargs)

    setattr(obj, name, first_call)


BUILDERS: dict[str, Builder] = {
    "sim": _build_sim,
    "mujoco": _build_mujoco,  # one axis (MuJoCo's callback is process-wide): SingleAxis
    "canopen": _build_canopen,
    "ethercat": _build_ethercat,
}
BACKENDS: tuple[str, ...] = tuple(BUILDERS)
AXES_BUILDERS: dict[str, AxesBuilder] = {
    "sim": _build_sim_axes,
    "canopen": _build_canopen_axes,
    "ethercat": _build_ethercat_axes,
}


def make_drive(backend: str, config: Mapping[str, Any]) -> Drive:
    """The Drive of `backend` (a key of BUILDERS) built from its config (not opened).
    Unknown backend or bad config -> DriveConfigError naming the field and the allowed."""
    builder = BUILDERS.get(backend) if isinstance(backend, str) else None
    if builder is None:
        raise DriveConfigError("backend", backend, "one of " + ", ".join(BUILDERS))
    return builder(config)


def make_axes(backend: str, config: Mapping[str, Any]) -> DriveAxes:
    """The DriveAxes of `backend` (N axes on one bus, config as the module says), not opened.
    A backend with a one-drive builder only (BUILDERS) runs one axis, as SingleAxis. Unknown
    backend or bad config -> DriveConfigError naming the field and the allowed."""
    builder = AXES_BUILDERS.get(backend) if isinstance(backend, str) else None
    if builder is not None:
        return builder(config)
    if not isinstance(backend, str) or backend not in BUILDERS:
        raise DriveConfigError("backend", backend, "one of " + ", ".join(BUILDERS))
    shared, axes = axes_settings(config)
    if len(axes) != 1:
        raise DriveConfigError(AXES_KEY, [name for name, _ in axes],
                               f"one axis: backend '{backend}' drives one drive")
    name, overrides = axes[0]
    return SingleAxis(make_drive(backend, {**shared, **overrides}), name)


__all__ = ["AXES_BUILDERS", "AXES_KEY", "BACKENDS", "BUILDERS", "Builder", "DriveAxes",
           "SequencedAxes", "SingleAxis", "as_axes", "axes_settings", "build_emulated_canopen",
           "build_emulated_canopen_axes", "make_axes", "make_drive"]
