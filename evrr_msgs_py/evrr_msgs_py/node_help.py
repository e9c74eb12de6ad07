"""`-h`/`--help` for the node executables (driver_node, jump_pipeline, jump_controller,
monitor): what the node is, how its parameters are given, its parameter table and exit codes,
printed before anything touches ROS. Without it a node ignores the flag and starts running
(rclpy passes non-ROS arguments through untouched).
"""

from __future__ import annotations

import sys
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass

from .params import ParamSpec

HELP_FLAGS = ("-h", "--help")
WIDTH = 96

EXIT_CODES_TEXT = (
    "exit codes: 0 stopped cleanly (SIGINT/SIGTERM), 1 runtime failure, 2 bad configuration "
    "(environment, params file, a parameter's name, type or range; nothing is started)"
)


@dataclass(frozen=True)
class ParamSection:
    """One block of a node's parameters: where they are set and their table."""

    title: str
    specs: Sequence[ParamSpec]
    listed: bool = True  # False: only named with where they are documented (shared model)


def help_requested(argv: Sequence[str]) -> bool:
    """-h/--help anywhere in argv[1:]. Before --ros-args it is the executable's own option;
    after it rcl would refuse it as an unknown ROS argument, so it can only mean help."""
    return any(arg in HELP_FLAGS for arg in list(argv)[1:])


def _wrap(text: str, indent: str) -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=indent, subsequent_indent=indent) or [indent]


def format_node_help(prog: str, summary: str, sections: Sequence[ParamSection],
                     options: Sequence[tuple[str, str]] = (), example: str = "") -> str:
    """The help text: usage, summary, how parameters are given, options, parameters, exit
    codes. `options` are (flags, text) pairs of the executable's own options besides -h."""
    own = "".join(f" [{flags.split(',')[0].split()[0]} ...]" for flags, _ in options)
    lines = [f"usage: {prog} [-h]{own} [--ros-args --params-file FILE ... "
             "-p [NODE:]NAME:=VALUE ...]", ""]
    for para in summary.strip().split("\n\n"):
        lines += _wrap(" ".join(para.split()), "")
        lines.append("")
    lines += _wrap("A ROS 2 node: its parameters come from params files and -p overrides "
                   "after --ros-args (rcl's syntax; '-p NODE:NAME:=VALUE' beats the files' "
                   "node sections). Every value is checked against the table below before "
                   "anything starts.", "")
    if example:
        lines += ["", "e.g. (from the checkout root):", f"  {example}"]
    lines += ["", "options:", "  -h, --help", "      print this help and exit 0 (nothing is "
              "started, no ROS initialisation)"]
    for flags, text in options:
        lines.append(f"  {flags}")
        lines += _wrap(text, "      ")
    for section in sections:
        lines.append("")
        if not section.listed:
            lines += _wrap(section.title, "")
            continue
        lines += _wrap(f"{section.title}:", "")
        for spec in section.specs:
            lines.append(f"  {spec.name} ({spec.type_name}, default {spec.default!r}, "
                         f"{spec.allowed_text()})")
            lines += _wrap(spec.description, "      ")
    lines += ["", *_wrap(EXIT_CODES_TEXT, "")]
    return "\n".join(lines) + "\n"


def print_node_help(prog: str, summary: str, sections: Sequence[ParamSection],
                    options: Sequence[tuple[str, str]] = (), example: str = "") -> int:
    """Print the help on stdout; the exit code (0)."""
    sys.stdout.write(format_node_help(prog, summary, sections, options, example))
    sys.stdout.flush()
    return 0


def summary_of(doc: str | None, paragraphs: int = 1) -> str:
    """A module docstring's first paragraph(s)."""
    return "\n\n".join((doc or "").strip().split("\n\n")[:paragraphs])
