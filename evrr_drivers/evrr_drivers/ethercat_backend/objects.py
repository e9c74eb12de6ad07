"""CoE object indices (CiA 301 / CiA 402 / ETG.1000.6) used by the EtherCAT master and the
emulated Elmo, and the PDO layout the master assigns: the same CiA 402 objects as the
CANopen backend's."""

from __future__ import annotations

from dataclasses import dataclass

DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
DEVICE_NAME = 0x1008
IDENTITY = 0x1018
RXPDO_MAP = 0x1600  # 0x1600..0x1603
TXPDO_MAP = 0x1A00  # 0x1A00..0x1A03
SM_COMM_TYPE = 0x1C00
RXPDO_ASSIGN = 0x1C12  # SM2 (outputs)
TXPDO_ASSIGN = 0x1C13  # SM3 (inputs)

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_CURRENT = 0x6073  # per-mille of rated current
MOTOR_RATED_CURRENT = 0x6075  # mA
TORQUE_ACTUAL = 0x6077
CURRENT_ACTUAL = 0x6078
TARGET_POSITION = 0x607A
POSITION_ENCODER_RESOLUTION = 0x608F
DIGITAL_INPUTS = 0x60FD
DIGITAL_OUTPUTS = 0x60FE
SUPPORTED_DRIVE_MODES = 0x6502

CIA402_PROFILE = 402
SUPPORTS_CST_BIT = 1 << 9


@dataclass(frozen=True, slots=True)
class Mapped:
    """One PDO mapping entry (0x16xx/0x1Axx sub n): index, sub-index, bits."""

    index: int
    subindex: int
    bits: int

    @property
    def entry(self) -> int:
        return (self.index << 16) | (self.subindex << 8) | self.bits

    @classmethod
    def from_entry(cls, value: int) -> Mapped:
        return cls((value >> 16) & 0xFFFF, (value >> 8) & 0xFF, value & 0xFF)

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex:02X}/{self.bits}"


# The master's cyclic layout: CST torque command out; state, feedback and error code in.
RXPDO_OBJECTS = (Mapped(CONTROLWORD, 0, 16), Mapped(TARGET_TORQUE, 0, 16))
TXPDO_OBJECTS = (
    Mapped(STATUSWORD, 0, 16),
    Mapped(POSITION_ACTUAL, 0, 32),
    Mapped(VELOCITY_ACTUAL, 0, 32),
    Mapped(CURRENT_ACTUAL, 0, 16),
    Mapped(ERROR_CODE, 0, 16),
)
