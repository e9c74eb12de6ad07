"""Command-line parameter overrides a node cannot apply are errors, never a silent default.

rcl 9.2.8 / rclpy 7.1.6 (what ROS 2 Jazzy runs; tests/test_overrides.py holds the evidence)
lose a `-p` without a word in four ways:
  * Wrong type over a params file. rcl stores a `-p` value next to the file's value of another
    type and rclpy reads the first field set (bool, int, double, string, the arrays):
    `--params-file driver.yaml -p driver_node:watchdog_ms:=abc` ran with the file's 5.0.
  * Precedence. `-p name:=v` writes the '/**' section, `-p node:name:=v` the 'node' section;
    rclpy applies the sections matching a node in the order each first appears on the
    command line, a later one winning, and within a section the later write wins. So a node
    section seen after '/**' (every file of config/ has one) beats a bare -p, and a -p before
    a --params-file loses to the file.
  * A node-scoped `-p other:name:=v` for a node the process does not run is ignored.
  * (A builtin of the wrong type, `-p use_sim_time:=abc`, is a traceback from rclpy's Node.)

The mechanism: the nodes read the raw `-p` items of their command line themselves and compare
them with what rclpy applied. run_nodes() records the argv it gives rclpy.init()
(remember_command_line); declare_parameters() calls check_node_overrides() before declaring
anything. Every -p addressed to the node (bare, or `-p <its name>:...`) must name a parameter
of its table and fit its type and range, typed as rcl types it (rcl_value); and for each
parameter the node must have got the value of the last such -p. Otherwise a
ParameterConfigError (exit 2) names the node, the -p, the value and the expected type/range,
or the source that won (winning_source) and how to give the override instead. Once the nodes
exist, check_node_targets() refuses a node-scoped -p that matched none of them; the builtins
are checked before rclpy.init (check_builtin_overrides).

A bare -p keeps rcl's precedence and is refused when it loses, instead of being made to win:
the same command line then means the same to every ROS 2 node and tool (ros2 param dump, a
C++ node beside ours), and the refusal names the portable form, `-p NODE:NAME:=VALUE` after
the --params-file. evrr_jump and evrr_launch check their `--set` values against the node
tables (check_override_text) before starting anything; `--set` becomes such a node-scoped -p
after the files, so it cannot lose to precedence.
"""

from __future__ import annotations

import difflib
import math
import re
import sys
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .params import BUILTIN_SPECS, QOS_OVERRIDES_PREFIX, ParameterConfigError, ParamSpec
from .params_file import load_params_file

WILDCARD = "/**"

# rcl's own options that take a value (the value is never an option of its own).
_VALUED_OPTIONS = frozenset({"-p", "--param", "--params-file", "-r", "--remap", "-e",
                             "--enclave", "--log-level", "--log-file-name",
                             "--log-config-file"})


# --------------------------------------------------------------------------- rcl's typing
# rcl_yaml_param_parser's get_value(): unquoted scalars are bool (this table), int (strtol
# base 0, no overflow), double (its .inf/.nan list, then strtod, no ERANGE), else string.
_TRUE = frozenset({"Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"})
_FALSE = frozenset({"N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"})
_YAML_SPECIAL = {**dict.fromkeys((".nan", ".NaN", ".NAN"), math.nan),
                 **dict.fromkeys((".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF"), math.inf),
                 **dict.fromkeys(("-.inf", "-.Inf", "-.INF"), -math.inf)}
_STRTOL = re.compile(r"([+-]?)(?:0[xX]([0-9a-fA-F]+)|(0[0-7]*)|([1-9][0-9]*))")
_STRTOD_WORD = re.compile(r"([+-]?)(inf|infinity|nan(?:\([0-9A-Za-z_]*\))?)", re.IGNORECASE)
_STRTOD_DEC = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_STRTOD_HEX = re.compile(r"[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)"
                         r"(?:[pP][+-]?[0-9]+)?")
_INT64 = (-(2**63), 2**63 - 1)


def _strtol(text: str) -> int | None:
    m = _STRTOL.fullmatch(text)
    if m is None:
        return None
    sign, hexa, octal, dec = m.groups()
    n = int(hexa, 16) if hexa else int(octal, 8) if octal else int(dec)
    n = -n if sign == "-" else n
    return n if _INT64[0] <= n <= _INT64[1] else None  # ERANGE: rcl tries a double


def _strtod(text: str) -> float | None:
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    m = _STRTOD_WORD.fullmatch(text)
    if m is not None:
        value = math.nan if m.group(2).lower().startswith("nan") else math.inf
        return -value if m.group(1) == "-" else value
    if _STRTOD_DEC.fullmatch(text):
        value = float(text)
        mantissa = re.split(r"[eE]", text)[0]
    elif _STRTOD_HEX.fullmatch(text):
        value = float.fromhex(text)
        mantissa = re.split(r"[pP]", text[text.lower().index("x") + 1:])[0]
    else:
        return None
    # ERANGE (overflow, or underflow to zero or a subnormal): rcl keeps the text as a string.
    if math.isinf(value) or (abs(value) < sys.float_info.min and re.search(r"[1-9a-fA-F]",
                                                                           mantissa)):
        return None
    return value


def _scalar(event: yaml.ScalarEvent) -> Any:
    text = event.value
    if event.style in ("'", '"') or (event.tag or "").endswith(":str"):
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    for parse in (_strtol, _strtod):
        value = parse(text)
        if value is not None:
            return value
    return text


def rcl_value(text: str, where: str = "") -> Any:
    """A `-p` value (or a --set value) as rcl types it: bool, int, float, str or a list of
    one of them; None or [] when rcl leaves the parameter unset (nothing, an empty list).
    ParameterConfigError (after `where: `) for what rcl refuses (a mapping, nested or mixed
    sequences)."""
    def refuse(why: str) -> ParameterConfigError:
        prefix = f"{where}: " if where else ""
        return ParameterConfigError(f"{prefix}{text!r} is not a ROS parameter value ({why}): "
                                    "a scalar or a flat sequence of one type, e.g. 5.0, abc, "
                                    "[1, 2]")
    try:
        events = list(yaml.parse(text, Loader=yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise refuse(f"not valid YAML: {str(exc).splitlines()[0]}") from exc
    content = [e for e in events if not isinstance(e, yaml.StreamStartEvent | yaml.StreamEndEvent
                                                   | yaml.DocumentStartEvent
                                                   | yaml.DocumentEndEvent)]
    if not content:
        return None
    if len(content) == 1 and isinstance(content[0], yaml.ScalarEvent):
        return _scalar(content[0])
    inner = content[1:-1]
    if not (isinstance(content[0], yaml.SequenceStartEvent)
            and isinstance(content[-1], yaml.SequenceEndEvent)
            and all(isinstance(e, yaml.ScalarEvent) for e in inner)):
        raise refuse("a mapping, a nested sequence or several values")
    items = [_scalar(e) for e in inner]
    if len({type(v) for v in items}) > 1:
        raise refuse("a sequence of mixed types")
    return items


def _unset(value: Any) -> bool:
    """rcl gives no type to these: the node's own default or normalisation decides."""
    return value is None or value == []


def same_value(a: Any, b: Any) -> bool:
    """Equal as a ROS parameter: an int equals the float (YAML writes 5 for 5.0), a bool
    never equals a number."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b, strict=True))
    numbers = (int, float)
    if (isinstance(a, numbers) and isinstance(b, numbers)
            and not isinstance(a, bool) and not isinstance(b, bool)):
        return a == b
    return type(a) is type(b) and a == b


# --------------------------------------------------------------------------- the command line
@dataclass(frozen=True)
class ParamArg:
    """One `-p [node:]name:=text` of a --ros-args section, at argv[position]."""

    position: int
    node: str | None  # None: a bare -p, rcl's '/**' section
    name: str
    text: str

    @property
    def key(self) -> str:
        return WILDCARD if self.node is None else self.node

    @property
    def label(self) -> str:
        return f"-p {'' if self.node is None else self.node + ':'}{self.name}:={self.text}"

    def value(self) -> Any:
        return rcl_value(self.text)


def ros_options(argv: Sequence[str]) -> Iterator[tuple[int, str, str | None]]:
    """(position, option, its value or None) of every item rcl reads: those between
    --ros-args and the next `--` (there may be several such sections)."""
    inside = False
    i = 0
    while i < len(argv):
        arg = str(argv[i])
        if arg == "--ros-args":
            inside = True
        elif inside and arg == "--":
            inside = False
        elif inside:
            valued = arg in _VALUED_OPTIONS
            yield i, arg, (str(argv[i + 1]) if valued and i + 1 < len(argv) else None)
            i += 1 if valued else 0
        i += 1


def param_args(argv: Sequence[str]) -> list[ParamArg]:
    args = []
    for position, option, item in ros_options(argv):
        if option not in ("-p", "--param") or item is None:
            continue
        target, sep, text = item.partition(":=")
        if not sep:
            continue  # rcl refuses it at rclpy.init()
        node, colon, name = target.partition(":")
        args.append(ParamArg(position, node if colon else None, name if colon else node, text))
    return args


def section_matches(key: str, fqn: str) -> bool:
    """rclpy's rule: '/' prepended, '/*' -> '(/\\w+)' (so '/**' -> '(/\\w+)*'), a full match
    of the node's fully qualified name."""
    pattern = (key if key.startswith("/") else "/" + key).replace("/*", r"(/\w+)")
    try:
        return re.fullmatch(pattern, fqn) is not None
    except re.error:
        return False


def _flat_items(params: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for name, value in params.items():
        if isinstance(value, Mapping):  # rcl joins nested keys with '.'
            yield from _flat_items(value, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", value


@dataclass(frozen=True)
class Source:
    """Where a parameter's value came from: a params-file section (with the file's value) or
    a -p (its value is arg.value())."""

    position: int
    key: str
    path: Path | None = None
    arg: ParamArg | None = None
    value: Any = None

    def describe(self) -> str:
        return self.arg.label if self.arg is not None else \
            f"the '{self.key}' section of {self.path}"


Sections = dict[str, dict[str, Source]]


def _merged_sources(argv: Sequence[str]) -> Sections:
    """rcl's merge of the params files and -p items of argv: section key (in the order each
    first appears) -> parameter -> its source (the later write within a section). A params
    file that does not read is a ParameterConfigError naming it (load_params_file; run_nodes'
    preflight refuses it before any node exists)."""
    sections: Sections = {}
    args = {a.position: a for a in param_args(argv)}
    for position, option, value in ros_options(argv):
        if option == "--params-file" and value is not None:
            path = Path(value)
            for key, params in load_params_file(path).items():
                section = sections.setdefault(key, {})
                for n, v in _flat_items(params):
                    section[n] = Source(position, key, path=path, value=v)
        elif position in args:
            arg = args[position]
            sections.setdefault(arg.key, {})[arg.name] = Source(position, arg.key, arg=arg)
    return sections


def _winner(sections: Sections, fqn: str, name: str) -> Source | None:
    found = None
    for key, section in sections.items():
        if name in section and section_matches(key, fqn):
            found = section[name]  # the later matching section wins
    return found


def winning_source(argv: Sequence[str], fqn: str, name: str) -> Source | None:
    """The source rclpy takes the node's `name` from (rcl's merge: sections keyed by their
    first appearance, the later write within a section, the later matching section)."""
    return _winner(_merged_sources(argv), fqn, name)


# --------------------------------------------------------------------------- the checks
def unknown_message(name: str, node: str, known: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return f"unknown parameter '{name}' of node '{node}'{hint}; known: {', '.join(known)}"


def check_override_text(specs: Sequence[ParamSpec], node: str, name: str, text: str,
                        label: str) -> None:
    """An override given as text (`--set node:name=text`, a -p) against the node's table, as
    the node will see it. ParameterConfigError naming the node, the override, the value and
    what the parameter must be."""
    if name.startswith(QOS_OVERRIDES_PREFIX):
        return
    by_name = {s.name: s for s in (*specs, *BUILTIN_SPECS)}
    where = f"node '{node}': {label}"
    spec = by_name.get(name)
    if spec is None:
        raise ParameterConfigError(f"{where}: {unknown_message(name, node, [s.name for s in specs])}")
    value = rcl_value(text, where)
    if not _unset(value):
        spec.check_value(value, where)


def check_param_args(argv: Sequence[str], fqn: str, name: str, specs: Sequence[ParamSpec],
                     applied: Mapping[str, Any] | None) -> None:
    """The -p items of argv addressed to node `fqn` (named `name`): each known, of the right
    type and range, and the last one for each parameter in force (`applied`: what rclpy
    gives the node, name -> value; None: judge by rcl's merge alone)."""
    mine = [a for a in param_args(argv) if a.node is None or section_matches(a.node, fqn)]
    for arg in mine:
        check_override_text(specs, fqn, arg.name, arg.text, arg.label)
    last = {a.name: a for a in mine if not a.name.startswith(QOS_OVERRIDES_PREFIX)}
    sections = _merged_sources(argv) if last else {}
    for param, arg in last.items():
        wanted = arg.value()
        winner = _winner(sections, fqn, param)
        if _unset(wanted) or applied is None:  # nothing typed to compare: rcl's merge decides
            in_force = winner is None or winner.arg == arg
        else:
            in_force = param in applied and same_value(applied[param], wanted)
        if in_force:
            continue
        raise ParameterConfigError(
            f"node '{fqn}': " + _lost_message(arg, winner, name, applied, param))


def _lost_message(arg: ParamArg, winner: Source | None, node_name: str,
                  applied: Mapping[str, Any] | None, param: str) -> str:
    known = applied is not None and param in applied
    got = f"{param} = {applied[param]!r}" if known else param
    if winner is None or winner.arg == arg:
        what = f"{got} ({type(applied[param]).__name__})" if known else "no value"
        return (f"{arg.label} did not take effect: the node got {what} from its other "
                "sources (rcl keeps an earlier value of another type)")
    head = f"{arg.label} is overridden by {got} from {winner.describe()}"
    if winner.key == arg.key:
        fix = ("put the -p after the --params-file" if winner.path is not None
               else "give the parameter once")
        return f"{head}, given after it (the later one wins): {fix}"
    if arg.node is None and winner.key == node_name:
        return (f"{head}: a bare -p sets the '/**' section, which the node's own section "
                f"beats; use -p {node_name}:{param}:={arg.text} (after the --params-file)")
    return (f"{head}: the '{winner.key}' section applies after the '{arg.key}' one (rcl "
            "applies the sections matching a node in the order each first appears on the "
            "command line)")


def check_builtin_overrides(argv: Sequence[str]) -> None:
    """rclpy's own parameters, before rclpy.init (a wrong type is a traceback in Node())."""
    builtins = {s.name: s for s in BUILTIN_SPECS}
    for arg in param_args(argv):
        spec = builtins.get(arg.name)
        value = arg.value() if spec is not None else None
        if spec is not None and not _unset(value):
            spec.check_value(value, arg.label)


def check_node_targets(argv: Sequence[str], fqns: Sequence[str]) -> None:
    """Every node-scoped -p names a node of this process (rcl ignores the others)."""
    stray = [a for a in param_args(argv)
             if a.node is not None and not any(section_matches(a.node, f) for f in fqns)]
    if stray:
        raise ParameterConfigError("; ".join(
            f"{a.label} names node '{a.node}', which this process does not run (its nodes: "
            f"{', '.join(fqns)})" for a in stray))


# The argv each rclpy Context was initialised with (rclpy keeps no copy).
_COMMAND_LINES: weakref.WeakKeyDictionary[Any, tuple[str, ...]] = weakref.WeakKeyDictionary()


def remember_command_line(context: Any, argv: Sequence[str]) -> None:
    _COMMAND_LINES[context] = tuple(str(a) for a in argv)


def check_node_overrides(node: Any, specs: Sequence[ParamSpec]) -> None:
    """check_param_args for an rclpy node, against what rclpy gave it; nothing to check for a
    context whose command line was not recorded (run_nodes records it)."""
    argv = _COMMAND_LINES.get(node.context)
    if argv is None:
        return
    overrides = node._parameter_overrides  # rclpy has no public getter
    applied = {n: p.value for n, p in overrides.items()}
    check_param_args(argv, node.get_fully_qualified_name(), node.get_name(), specs, applied)

