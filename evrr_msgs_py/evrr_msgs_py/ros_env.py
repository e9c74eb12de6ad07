"""ROS environment defaults for every process the project starts (the network rule).

DDS discovery multicasts on the default interface unless told otherwise; we keep it on this
host unless the user chose a range. Must run before rclpy.init().
"""

from __future__ import annotations

import os
from collections.abc import Mapping, MutableMapping

DISCOVERY_RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ID_VAR = "ROS_DOMAIN_ID"
DEFAULT_DISCOVERY_RANGE = "LOCALHOST"
VALID_DISCOVERY_RANGES = ("OFF", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")
# rmw_fastrtps maps a domain id to UDP ports 7400 + 250*id; ids above 232 overflow the port range.
DOMAIN_ID_MAX = 232


class RosEnvironmentError(ValueError):
    """A ROS environment variable holds a value ROS would reject or misuse."""


def valid_domain_id(text: str) -> bool:
    """An integer 0..DOMAIN_ID_MAX, in decimal digits."""
    return text.isdecimal() and 0 <= int(text) <= DOMAIN_ID_MAX


def validate_environment(env: Mapping[str, str]) -> None:
    """Raise RosEnvironmentError naming the variable and its allowed values."""
    domain = env.get(DOMAIN_ID_VAR, "").strip()
    if domain and not valid_domain_id(domain):
        raise RosEnvironmentError(
            f"{DOMAIN_ID_VAR}={domain!r} is invalid: allowed integers 0..{DOMAIN_ID_MAX}"
        )
    rng = env.get(DISCOVERY_RANGE_VAR, "").strip()
    if rng and rng not in VALID_DISCOVERY_RANGES:
        raise RosEnvironmentError(
            f"{DISCOVERY_RANGE_VAR}={rng!r} is invalid: allowed {', '.join(VALID_DISCOVERY_RANGES)}"
        )


def apply_network_defaults(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the user set it; validate the rest."""
    target = os.environ if env is None else env
    if not target.get(DISCOVERY_RANGE_VAR):
        target[DISCOVERY_RANGE_VAR] = DEFAULT_DISCOVERY_RANGE
    validate_environment(target)
    return target


def child_environment(
    base: Mapping[str, str] | None = None, domain_id: int | None = None
) -> dict[str, str]:
    """Environment for a child process: the network rule applied, optionally a domain id."""
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env[DOMAIN_ID_VAR] = str(domain_id)
    apply_network_defaults(env)
    return env
