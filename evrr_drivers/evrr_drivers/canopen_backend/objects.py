"""Object dictionary indices used by the Elmo CANopen backend (CiA 301 / CiA 402), and the PDO
mapping the master configures. The objects themselves are described in elmo.eds."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .pdo_layout import MappedObject

DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
COMMUNICATION_CYCLE_PERIOD = 0x1006  # us
PRODUCER_HEARTBEAT_TIME = 0x1017  # ms
IDENTITY = 0x1018

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064  # counts
VELOCITY_ACTUAL = 0x606C  # counts/s
TARGET_TORQUE = 0x6071  # per-mille of rated
MAX_TORQUE = 0x6072  # per-mille of rated
MAX_CURRENT = 0x6073  # per-mille of rated current
MOTOR_RATED_CURRENT = 0x6075  # mA
MOTOR_RATED_TORQUE = 0x6076  # mN m (Elmo: equal to the rated current in mA)
TORQUE_ACTUAL = 0x6077  # per-mille of rated
CURRENT_ACTUAL = 0x6078  # per-mille of rated current
POSITION_ENCODER_RESOLUTION = 0x608F  # sub1 increments / sub2 motor revolutions
INTERPOLATION_TIME_PERIOD = 0x60C2  # sub1 value, sub2 index (period = value * 10**index s)
SUPPORTED_DRIVE_MODES = 0x6502

CIA402_PROFILE = 402  # low 16 bits of 0x1000
SUPPORTS_CST_BIT = 1 << 9  # 0x6502 bit 9: cyclic synchronous torque

# The PDO set-up of the 1 kHz exchange (the master writes it, reads it back and checks it).
RPDO1_OBJECTS = (MappedObject(CONTROLWORD, 0, 16), MappedObject(TARGET_TORQUE, 0, 16))
TPDO1_OBJECTS = (
    MappedObject(STATUSWORD, 0, 16),
    MappedObject(CURRENT_ACTUAL, 0, 16),
    MappedObject(ERROR_CODE, 0, 16),
)
TPDO2_OBJECTS = (MappedObject(POSITION_ACTUAL, 0, 32), MappedObject(VELOCITY_ACTUAL, 0, 32))


def elmo_eds_path() -> Path:
    """The object dictionary file shipped with the package."""
    return Path(str(resources.files(__package__).joinpath("elmo.eds")))
