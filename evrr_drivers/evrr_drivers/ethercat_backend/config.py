"""The ethercat backend's configuration: one declarative table (names 'ethercat.*', as a
driver node would declare them) and its validated, typed form."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from evrr_msgs_py.params import ParamSpec

from ..bus_config import MAX_CURRENT_KEY, PERIOD_KEY, check_bus_config
from ..units import DriveConfigError

PREFIX = "ethercat."
PEAK_CURRENT_KEY = "peak_current"  # A, checked against the drive's units

ETHERCAT_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec("ethercat.interface", "eth0",
              "network interface of the EtherCAT segment (a port without an IP address)"),
    ParamSpec("ethercat.netns", "",
              "network namespace holding the interface ('' = the process's own)"),
    ParamSpec("ethercat.allow_ip", False,
              "use an interface that has an IP address (refused by default: a real EtherCAT "
              "port carries none)"),
    ParamSpec("ethercat.vendor_id", 0x9A, "vendor id the slave must report (Elmo: 0x9A)",
              min=0, max=0xFFFFFFFF),
    ParamSpec("ethercat.product_code", 0x00030924,
              "product code the slave must report (0: any)", min=0, max=0xFFFFFFFF),
    ParamSpec("ethercat.revision", 0, "revision the slave must report (0: any)",
              min=0, max=0xFFFFFFFF),
    ParamSpec("ethercat.rated_current_a", 0.0,
              "motor rated current written to 0x6075 and read back (0: read the drive's)",
              "A", min=0.0, max=1000.0),
    ParamSpec("ethercat.max_bad_frames", 3,
              "consecutive cycles with a missing frame or a wrong working counter before the "
              "drive counts as DISCONNECTED (safe stop)", "cycles", min=1, max=10_000),
    ParamSpec("ethercat.state_check_cycles", 10,
              "read every slave's AL state each N cycles (a slave leaving OP is a fault)",
              "cycles", min=1, max=100_000),
    ParamSpec("ethercat.state_timeout_s", 2.0, "time each slave has for PREOP, SAFEOP, OP",
              "s", min=0.01, max=60.0),
    ParamSpec("ethercat.receive_timeout_us", 800,
              "time the process-data frame has to come back", "us", min=50, max=100_000),
    ParamSpec("ethercat.mode_timeout_s", 0.5,
              "time the drive has to show cyclic synchronous torque in 0x6061", "s",
              min=0.01, max=10.0),
    ParamSpec("ethercat.dc_sync0", False,
              "distributed-clock SYNC0 (off: free run, the frame itself paces the drive)"),
    ParamSpec("ethercat.emulate", False,
              "an emulated Elmo slave on a private veth link in a network namespace"),
    ParamSpec("ethercat.emulator_rt_priority", 0,
              "SCHED_FIFO priority of the emulated slaves' process (0: normal scheduling)",
              min=0, max=99),
]

_BY_NAME = {spec.name: spec for spec in ETHERCAT_PARAM_SPECS}


@dataclass(frozen=True)
class EthercatConfig:
    interface: str = "eth0"
    netns: str = ""
    allow_ip: bool = False
    vendor_id: int = 0x9A
    product_code: int = 0x00030924
    revision: int = 0
    rated_current_a: float = 0.0
    max_bad_frames: int = 3
    state_check_cycles: int = 10
    state_timeout_s: float = 2.0
    receive_timeout_us: int = 800
    mode_timeout_s: float = 0.5
    dc_sync0: bool = False
    emulate: bool = False
    emulator_rt_priority: int = 0
    period_s: float = 0.001
    max_current_a: float = 0.0
    peak_current_a: float | None = None

    def __post_init__(self) -> None:
        check_bus_config(self, _BY_NAME, PREFIX)
        if self.dc_sync0:
            # SOEM's ec_configdc + dc_sync need DC registers the emulated slave does not have,
            # and free run is what the 1 kHz loop with one frame per period already gives.
            raise DriveConfigError("ethercat.dc_sync0", True,
                                   "false (distributed-clock SYNC0 is not implemented yet)")

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any], other_keys: Iterable[str] = ()
                     ) -> tuple[EthercatConfig, dict[str, Any]]:
        """('ethercat.*' plus control_period/max_current_a/peak_current, the rest): the rest
        must be among other_keys (the emulated drive's settings); anything else is a
        DriveConfigError naming the key."""
        if not isinstance(config, Mapping):
            raise DriveConfigError("config", config, "a mapping of ethercat drive settings")
        allowed_rest = set(other_keys)
        values: dict[str, Any] = {}
        rest: dict[str, Any] = {}
        items: dict[str, Any] = {}
        for key, value in config.items():
            if key == "ethercat" and isinstance(value, Mapping):
                items.update({PREFIX + str(k): v for k, v in value.items()})
            else:
                items[key] = value
        for key, value in items.items():
            if key == PERIOD_KEY:
                values["period_s"] = float(value) if isinstance(value, int) else value
                rest[key] = value
            elif key == MAX_CURRENT_KEY:
                values["max_current_a"] = float(value) if isinstance(value, int) else value
            elif key == PEAK_CURRENT_KEY:
                rest[key] = value
                if isinstance(value, int | float) and not isinstance(value, bool):
                    values["peak_current_a"] = float(value)
            elif key.startswith(PREFIX):
                if key not in _BY_NAME:
                    raise DriveConfigError(key, value, "a declared parameter: "
                                           + ", ".join(_BY_NAME))
                name = key.removeprefix(PREFIX)
                if name in ("state_timeout_s", "mode_timeout_s", "rated_current_a") and \
                        isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)
                values[name] = value
            elif key in allowed_rest:
                rest[key] = value
            else:
                raise DriveConfigError(key, value, "an ethercat.* parameter ("
                                       + ", ".join(_BY_NAME) + ") or " + PERIOD_KEY
                                       + " or an emulated-drive setting")
        return cls(**values), rest
