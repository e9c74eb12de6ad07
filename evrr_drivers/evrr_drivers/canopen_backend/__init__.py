"""The canopen backend: an Elmo drive over CANopen (python-can + the canopen library), and the
emulated Elmo slave that stands in for it on a virtual bus. The names below are loaded when
first used, so importing the parameters (canopen_backend.config) needs no python-can."""

from importlib import import_module
from typing import Any

_WHERE = {
    "CanopenAxes": ".backend",
    "CanopenAxis": ".axis",
    "CanopenDrive": ".backend",
    "EmulatedBus": ".emulated_slave",
    "PdoStats": ".backend",
    "CANOPEN_PARAM_SPECS": ".config",
    "CanopenConfig": ".config",
    "EmulatedElmoSlave": ".emulated_slave",
    "SlaveCounters": ".emulated_slave",
    "elmo_eds_path": ".objects",
    "MappedObject": ".pdo_layout",
    "PdoLayout": ".pdo_layout",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(_WHERE[name], __name__), name)
