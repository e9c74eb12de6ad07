"""The canopen backend: an Elmo drive over CANopen (python-can + the canopen library), and the
emulated Elmo slave that stands in for it on a virtual bus."""

from .backend import CanopenDrive, PdoStats
from .config import CANOPEN_PARAM_SPECS, CanopenConfig
from .emulated_slave import EmulatedElmoSlave, SlaveCounters
from .objects import elmo_eds_path
from .pdo_layout import MappedObject, PdoLayout

__all__ = [
    "CANOPEN_PARAM_SPECS",
    "CanopenConfig",
    "CanopenDrive",
    "EmulatedElmoSlave",
    "MappedObject",
    "PdoLayout",
    "PdoStats",
    "SlaveCounters",
    "elmo_eds_path",
]
