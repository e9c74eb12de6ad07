"""The canopen backend's configuration: one declarative table (names 'canopen.*', as the driver
node declares them) and its validated, typed form."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from evrr_msgs_py.params import ParamSpec

from ..bus_config import MAX_CURRENT_KEY, PERIOD_KEY, check_bus_config
from ..units import DriveConfigError

PREFIX = "canopen."
# PERIOD_KEY (s) and MAX_CURRENT_KEY (A; the master's current limit, driver_node iq_limit_a,
# written to the drive as 0x6073): bus_config's, shared with the ethercat backend.
LOCKSTEP_REPLY_KEY = "lockstep_reply_timeout_s"
# A; the motor's peak current (the sim backend's key too): open() checks the drive's per-mille
# can express it
PEAK_CURRENT_KEY = "peak_current"


def _allowed_interfaces() -> tuple[str, ...]:
    """python-can's interfaces; udp_multicast left out on purpose (it puts CAN frames on the LAN
    as IP multicast). Without python-can (a sim-only install) the parameter takes any name and
    the canopen backend, when asked for, says what is missing."""
    try:
        import can
    except ImportError:
        return ()
    return tuple(sorted(set(can.interfaces.VALID_INTERFACES) - {"udp_multicast"}))


ALLOWED_INTERFACES = _allowed_interfaces()

CANOPEN_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec("canopen.interface", "socketcan",
              "python-can interface of the CAN adapter (socketcan, pcan, kvaser, virtual, ...)",
              choices=ALLOWED_INTERFACES or None),
    ParamSpec("canopen.channel", "can0",
              "python-can channel (socketcan: can0; pcan: PCAN_USBBUS1; virtual: any name)"),
    ParamSpec("canopen.bitrate", 1_000_000, "CAN bit rate", "bit/s", min=10_000, max=1_000_000),
    # (min/max: each element's range, checked by the driver's configuration; shown in the table)
    ParamSpec("canopen.node_ids", [1],
              "CANopen node id of each axis's Elmo drive, in axes order: one per axis, each "
              "once (all on one bus, one SYNC)", min=1, max=127),
    ParamSpec("canopen.sdo_timeout_s", 0.3,
              "time the drive has to answer one SDO request during set-up", "s",
              min=0.005, max=10.0),
    ParamSpec("canopen.reply_fraction", 0.8,
              "deadline for the TPDOs of a SYNC, as a fraction of the control period", "",
              min=0.05, max=0.95),
    ParamSpec("canopen.max_missed_cycles", 10,
              "consecutive periods without fresh TPDOs before the drive counts as DISCONNECTED",
              "periods", min=1, max=10_000),
    ParamSpec("canopen.heartbeat_ms", 0,
              "producer heartbeat time written to 0x1017 (0: off)", "ms", min=0, max=60_000),
    ParamSpec("canopen.mode_timeout_s", 0.5,
              "time the drive has to show cyclic synchronous torque in 0x6061", "s",
              min=0.01, max=10.0),
    ParamSpec("canopen.emulate", False,
              "host an emulated Elmo slave (simulated drive and plant) on a private in-process "
              "virtual bus instead of opening a CAN adapter"),
]

NODE_IDS_PARAM = "canopen.node_ids"
NODE_ID_KEY = "canopen.node_id"  # one drive's node id (CanopenConfig.node_id)
NODE_ID_RANGE = (1, 127)
# The drive-level table: the node parameter 'canopen.node_ids' is one 'canopen.node_id' per axis.
_BY_NAME = {spec.name: spec for spec in CANOPEN_PARAM_SPECS if spec.name != NODE_IDS_PARAM}
_BY_NAME[NODE_ID_KEY] = ParamSpec(NODE_ID_KEY, 1, "CANopen node id of the Elmo drive",
                                  min=NODE_ID_RANGE[0], max=NODE_ID_RANGE[1])


@dataclass(frozen=True)
class CanopenConfig:
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    node_id: int = 1
    sdo_timeout_s: float = 0.3
    reply_fraction: float = 0.8
    max_missed_cycles: int = 10
    heartbeat_ms: int = 0
    mode_timeout_s: float = 0.5
    emulate: bool = False
    period_s: float = 0.001
    max_current_a: float = 0.0  # 0: leave the drive's 0x6073 as it is
    # > 0: wait this long for a SYNC's TPDOs instead of reply_fraction of the period (the
    # driver's lockstep clock, emulated slave only)
    lockstep_reply_timeout_s: float = 0.0
    peak_current_a: float | None = None  # None: not given (nothing to check in open())

    def __post_init__(self) -> None:
        check_bus_config(self, _BY_NAME, PREFIX)

    @property
    def reply_timeout_s(self) -> float:
        if self.lockstep_reply_timeout_s > 0.0:
            return self.lockstep_reply_timeout_s
        return self.reply_fraction * self.period_s

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any],
                     other_keys: Iterable[str] = ()) -> tuple[CanopenConfig, dict[str, Any]]:
        """Split a driver config into the 'canopen.*' settings (plus 'control_period',
        'max_current_a', 'lockstep_reply_timeout_s', 'peak_current') and the rest, which must
        be among other_keys (the emulated device's settings); anything else is a
        DriveConfigError naming the key (a typo must not pass). 'control_period' and
        'peak_current' are in both: the emulated drive uses them too."""
        if not isinstance(config, Mapping):
            raise DriveConfigError("config", config, "a mapping of canopen drive settings")
        allowed_rest = set(other_keys)
        items: dict[str, Any] = {}
        rest: dict[str, Any] = {}
        for key, value in config.items():
            if key == "canopen" and isinstance(value, Mapping):  # a nested section
                items.update({PREFIX + str(k): v for k, v in value.items()})
            elif key.startswith(PREFIX) or key in (PERIOD_KEY, MAX_CURRENT_KEY,
                                                   LOCKSTEP_REPLY_KEY, PEAK_CURRENT_KEY):
                items[key] = value
            elif key in allowed_rest:
                rest[key] = value
            else:
                raise DriveConfigError(
                    key, value,
                    "a canopen.* parameter (" + ", ".join(_BY_NAME) + ") or " + PERIOD_KEY
                    + (" or an emulated-drive setting (" + ", ".join(sorted(allowed_rest)) + ")"
                       if allowed_rest else ""))
        values: dict[str, Any] = {}
        for name, value in items.items():
            if name == PERIOD_KEY:
                values["period_s"] = value
                rest[name] = value  # the emulated drive runs at the same period
            elif name == MAX_CURRENT_KEY:
                values["max_current_a"] = value
            elif name == LOCKSTEP_REPLY_KEY:
                values["lockstep_reply_timeout_s"] = float(value)
            elif name == PEAK_CURRENT_KEY:
                rest[name] = value  # the emulated drive's own setting as well
                # Checked in open() when a number; anything else is the emulated drive's to
                # refuse (SimElmoConfig).
                if isinstance(value, int | float) and not isinstance(value, bool):
                    values["peak_current_a"] = float(value)
            elif name not in _BY_NAME:
                raise DriveConfigError(name, value, "a declared parameter: " + ", ".join(_BY_NAME))
            else:
                values[name.removeprefix(PREFIX)] = value
        for key in ("sdo_timeout_s", "reply_fraction", "mode_timeout_s", "period_s",
                    "max_current_a"):
            if isinstance(values.get(key), int) and not isinstance(values.get(key), bool):
                values[key] = float(values[key])
        return cls(**values), rest
