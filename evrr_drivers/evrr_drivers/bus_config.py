"""What the bus backends' configs (canopen, ethercat) check alike: each field against its
parameter's table entry, the control period and the current limit written to 0x6073."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from evrr_msgs_py.params import ParameterConfigError, ParamSpec

from .units import DriveConfigError

PERIOD_KEY = "control_period"  # s; the same key as the sim backend's (SimElmoConfig)
MAX_CURRENT_KEY = "max_current_a"  # A, written to 0x6073 (0: left as it is)


def _number(value: Any) -> bool:
    return isinstance(value, float | int) and not isinstance(value, bool)


def check_bus_config(config: Any, specs: Mapping[str, ParamSpec], prefix: str) -> None:
    """DriveConfigError naming the parameter for the first field of the (dataclass) config
    outside its table entry (prefix + field name), a period outside [0.1 ms, 100 ms] or a
    current limit outside [0, 1000] A."""
    for f in fields(config):
        spec = specs.get(prefix + f.name)
        if spec is None:
            continue
        try:
            spec.check_value(getattr(config, f.name), f"{prefix.rstrip('.')} backend")
        except ParameterConfigError as exc:
            raise DriveConfigError(spec.name, getattr(config, f.name),
                                   spec.allowed_text()) from exc
    if not _number(config.period_s) or not 1e-4 <= config.period_s <= 0.1:
        raise DriveConfigError(PERIOD_KEY, config.period_s, "a number in [0.0001, 0.1] s")
    m = config.max_current_a
    if not _number(m) or not 0.0 <= m <= 1000.0:
        raise DriveConfigError(MAX_CURRENT_KEY, m, "a number in [0, 1000] A (0: leave the "
                               "drive's 0x6073 max current as it is)")
