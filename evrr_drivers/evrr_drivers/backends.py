"""The backend factory: one place that turns the `backend` parameter and its config into a Drive.

BUILDERS is the registry, backend name -> builder(config) -> Drive; BACKENDS (the driver's
`backend` choices) is its keys in order. A builder imports its backend when it is called, so
a backend's libraries are needed only when it is chosen (the sim runs without python-can), and
neither this module nor evrr_drivers.drive imports a backend at import time.

- sim: sim.backend.SimDrive(config).
- canopen: canopen_backend.backend.CanopenDrive on canopen.interface / canopen.channel. The
  sim backend's settings the driver passes along are accepted; on hardware only peak_current
  is used (checked against the drive's units).
- canopen with canopen.emulate = true: build_emulated_canopen(): the simulated drive and an
  EmulatedElmoSlave on a private virtual channel (emulated_elmo.EmulatedElmo); CanopenDrive
  gets only callables (open_bus, on_release, fault_detail, sim_truth), and the slave's thread
  takes the real-time scheduling of the thread of the first exchange() (the control loop's).

A later backend (mujoco, ethercat): a builder `_build_<name>(config: Mapping) -> Drive` that
imports its module inside, and an entry in BUILDERS. An unknown name is a DriveConfigError
naming `backend` and the allowed values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from .units import DriveConfigError

if TYPE_CHECKING:  # only for annotations: importing them here would import every backend
    from .canopen_backend.backend import CanopenDrive
    from .canopen_backend.config import CanopenConfig
    from .drive import Drive
    from .emulated_elmo import EmulatedElmo

Builder = Callable[[Mapping[str, Any]], "Drive"]


def _build_sim(config: Mapping[str, Any]) -> Drive:
    from .sim.backend import SimDrive

    return SimDrive(config)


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
    "canopen": _build_canopen,
}
BACKENDS: tuple[str, ...] = tuple(BUILDERS)


def make_drive(backend: str, config: Mapping[str, Any]) -> Drive:
    """The Drive of `backend` (a key of BUILDERS) built from its config (not opened).
    Unknown backend or bad config -> DriveConfigError naming the field and the allowed."""
    builder = BUILDERS.get(backend) if isinstance(backend, str) else None
    if builder is None:
        raise DriveConfigError("backend", backend, "one of " + ", ".join(BUILDERS))
    return builder(config)


__all__ = ["BACKENDS", "BUILDERS", "Builder", "build_emulated_canopen", "make_drive"]
