"""The simulated hardware: a simulated Elmo drive (CiA 402, current loop, encoder, faults) on
the model's PlatformPlant, and the in-process 'sim' backend of the Drive interface."""

from .backend import SimDrive, sim_config_keys
from .simulated_elmo import (
    ERROR_INJECTED,
    ERROR_OVERCURRENT,
    ERROR_OVERSPEED,
    ERROR_UNDERVOLTAGE,
    SimElmoConfig,
    SimulatedElmoDrive,
)

__all__ = [
    "ERROR_INJECTED",
    "ERROR_OVERCURRENT",
    "ERROR_OVERSPEED",
    "ERROR_UNDERVOLTAGE",
    "SimDrive",
    "SimElmoConfig",
    "SimulatedElmoDrive",
    "sim_config_keys",
]
