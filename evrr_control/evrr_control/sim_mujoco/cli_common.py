"""What physics_crosscheck and physics_ablation share: the platform, start-angle and substep
options, their checks (a bad input is a message naming the option, exit 2) and the parse."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from evrr_msgs_py.params import ParameterConfigError

from ..model.errors import ModelParameterError
from .plant import DEFAULT_SUBSTEPS
from .platform_file import default_platform_path, load_platform


class BadInputError(ValueError):
    """A command-line input the command refuses (the message names the option)."""


def add_platform_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--platform", type=Path, default=None,
                   help="platform params file (default: config/platform_1dof.yaml)")
    p.add_argument("--q2-0", type=float, default=-2.27, dest="q2_0", metavar="RAD",
                   help="initial knee angle, inside the knee range (default -2.27)")
    p.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS,
                   help=f"MuJoCo substeps per 1 ms period (default {DEFAULT_SUBSTEPS}; more: a "
                        "smaller step)")


def parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace | int:
    """The parsed options, or argparse's exit code (0 for --help, 2 for a bad option)."""
    try:
        return parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def platform_and_start(args: argparse.Namespace) -> tuple[Path, Any]:
    """(platform file, platform) with --q2-0 and --substeps checked; BadInputError otherwise."""
    from .crosscheck import check_start_angle

    path = args.platform if args.platform is not None else default_platform_path()
    if args.substeps < 1:
        raise BadInputError(f"--substeps {args.substeps}: must be >= 1")
    try:
        platform = load_platform(path)
    except ParameterConfigError as exc:
        raise BadInputError(f"--platform {path}: {exc}") from exc
    try:
        if not math.isfinite(args.q2_0):
            raise ModelParameterError("q2_0", args.q2_0, "a finite number")
        check_start_angle(args.q2_0, platform)
    except ModelParameterError as exc:
        raise BadInputError(f"--q2-0 {args.q2_0}: {exc}") from exc
    return path, platform


def bad(prog: str, message: str) -> int:
    print(f"{prog}: {message}", file=sys.stderr)
    return 2
