"""Declarative parameter tables: every node parameter declared once, with type, default,
range and description (in the spirit of generate_parameter_library).

The table drives the ParameterDescriptor ranges rclpy enforces, the rejection of unknown
parameters, the README's parameter table and the check that config/ files match the code.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

ParamValue = bool | int | float | str | list


class ParameterConfigError(ValueError):
    """A node's parameters do not fit its declared table (name, type or range)."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: ParamValue
    description: str
    unit: str = ""
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False

    @property
    def type_name(self) -> str:
        return type(self.default).__name__

    def allowed_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.min is not None or self.max is not None:
            lo = "-inf" if self.min is None else f"{self.min:g}"
            hi = "inf" if self.max is None else f"{self.max:g}"
            return f"[{lo}, {hi}]" + (f" {self.unit}" if self.unit else "")
        return f"any {self.type_name}"

    def descriptor(self) -> ParameterDescriptor:
        desc = ParameterDescriptor(
            name=self.name,
            description=f"{self.description} [{self.unit}]" if self.unit else self.description,
            read_only=self.read_only,
            additional_constraints=self.allowed_text(),
        )
        # rclpy enforces these ranges on declare and on every later set.
        if isinstance(self.default, float) and (self.min is not None or self.max is not None):
            desc.floating_point_range = [
                FloatingPointRange(
                    from_value=-math.inf if self.min is None else float(self.min),
                    to_value=math.inf if self.max is None else float(self.max),
                    step=0.0,
                )
            ]
        elif (
            isinstance(self.default, int)
            and not isinstance(self.default, bool)
            and (self.min is not None or self.max is not None)
        ):
            desc.integer_range = [
                IntegerRange(
                    from_value=-(2**62) if self.min is None else int(self.min),
                    to_value=2**62 if self.max is None else int(self.max),
                    step=1,
                )
            ]
        return desc

    def check_value(self, value: Any, where: str) -> None:
        """Validation shared by nodes and offline tools (params-file checks)."""
        if isinstance(self.default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not type(self.default):
            # The range or choices too: what to give instead, in one message.
            constrained = self.choices or self.min is not None or self.max is not None
            allowed = f" ({self.allowed_text()})" if constrained else ""
            raise ParameterConfigError(
                f"{where}: parameter '{self.name}' must be {self.type_name}{allowed}, "
                f"got {type(value).__name__} {value!r}"
            )
        if isinstance(value, float) and not math.isfinite(value):
            raise ParameterConfigError(f"{where}: parameter '{self.name}' must be finite, got {value}")
        if isinstance(value, int | float) and not isinstance(value, bool):
            if (self.min is not None and value < self.min) or (
                self.max is not None and value > self.max
            ):
                raise ParameterConfigError(
                    f"{where}: parameter '{self.name}' = {value!r} is outside {self.allowed_text()}"
                )
        if self.choices and value not in self.choices:
            raise ParameterConfigError(
                f"{where}: parameter '{self.name}' = {value!r} is not {self.allowed_text()}"
            )


# Parameters rclpy declares on every node (Node.__init__), before any table of ours; never
# reported as unknown.
BUILTIN_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("use_sim_time", False, "the node's clock follows /clock"),
    ParamSpec("start_type_description_service", True, "rclpy's type description service"),
)
BUILTIN_PARAMETERS = frozenset(s.name for s in BUILTIN_SPECS)
QOS_OVERRIDES_PREFIX = "qos_overrides."  # read by rclpy when a publisher is created


def check_mapping(specs: Sequence[ParamSpec], values: Mapping[str, Any], where: str) -> None:
    """Validate a params-file section (node's ros__parameters) without ROS."""
    by_name = {s.name: s for s in specs}
    unknown = sorted(set(values) - set(by_name) - BUILTIN_PARAMETERS)
    if unknown:
        raise ParameterConfigError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; declared: {', '.join(by_name)}"
        )
    for name, value in values.items():
        if name in by_name:
            by_name[name].check_value(value, where)


def declare_parameters(node: Node, specs: Iterable[ParamSpec]) -> dict[str, ParamValue]:
    """Declare every parameter of the table on the node; reject unknown, mistyped and
    out-of-range values with ParameterConfigError naming the node, parameter and range."""
    from .overrides import check_node_overrides  # (it imports this module)

    specs = list(specs)
    # The raw -p items first: a wrong type, a lost or misaddressed one is refused by name
    # (rclpy's merged overrides below can no longer show them).
    check_node_overrides(node, specs)
    where = f"node '{node.get_fully_qualified_name()}'"
    overrides: dict[str, Parameter] = node._parameter_overrides  # rclpy has no public getter
    unknown = sorted(
        n for n in set(overrides) - {s.name for s in specs} - BUILTIN_PARAMETERS
        if not n.startswith(QOS_OVERRIDES_PREFIX)
    )
    if unknown:
        raise ParameterConfigError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; "
            f"declared: {', '.join(s.name for s in specs)}"
        )
    # Check every override before declaring anything: a rejected configuration must not leave
    # a node with some parameters declared (and announced on /parameter_events).
    for spec in specs:
        override = overrides.get(spec.name)
        if override is not None:
            value = override.value
            # YAML writes 5 for 5.0; accept ints for float parameters as ROS users expect.
            if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
                overrides[spec.name] = Parameter(spec.name, value=float(value))
            spec.check_value(overrides[spec.name].value, where)
    values: dict[str, ParamValue] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except (InvalidParameterTypeException, InvalidParameterValueException, ParameterException) as exc:
            raise ParameterConfigError(
                f"{where}: parameter '{spec.name}' ({spec.type_name}, {spec.allowed_text()}): {exc}"
            ) from exc
        values[spec.name] = param.value
    # Later sets (ros2 param set) get the same checks: rclpy itself enforces only the ranges.
    by_name = {s.name: s for s in specs}

    def check_set(params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in by_name:
                try:
                    by_name[param.name].check_value(param.value, where)
                except ParameterConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(check_set)
    return values


def markdown_table(specs: Iterable[ParamSpec]) -> str:
    rows = ["| parameter | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    for s in specs:
        rows.append(
            f"| `{s.name}` | {s.type_name} | `{s.default!r}` | {s.allowed_text()} | {s.description} |"
        )
    return "\n".join(rows)
