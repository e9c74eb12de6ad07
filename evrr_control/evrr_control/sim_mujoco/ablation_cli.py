"""`physics_ablation`: the paper's H from the shipped model toward the paper's assumptions,
one change at a time, on both engines and the paper's simplified model (a markdown table).

    physics_ablation [--platform config/platform_1dof.yaml] [--q2-0 -2.27] [--out FILE.md]

Prints the table (and writes it to --out, which must not exist).  Exit codes: 0 done, 2 bad
input (a bad or missing platform file, --q2-0 outside the knee range, an existing --out,
mujoco not installed: pip install mujoco).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from evrr_msgs_py.params import ParameterConfigError

from ..model.errors import ModelParameterError
from .errors import MujocoUnavailableError
from .plant import DEFAULT_SUBSTEPS
from .platform_file import default_platform_path, load_platform


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="physics_ablation", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--platform", type=Path, default=None,
                   help="platform params file (default: config/platform_1dof.yaml)")
    p.add_argument("--q2-0", type=float, default=-2.27, dest="q2_0", metavar="RAD",
                   help="initial knee angle, inside the knee range (default -2.27)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="also write the markdown table here (must not exist)")
    p.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS,
                   help=f"MuJoCo substeps per 1 ms period (default {DEFAULT_SUBSTEPS}; more: a "
                        "smaller step)")
    return p


def _bad(message: str) -> int:
    print(f"physics_ablation: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for a bad option
        return int(exc.code or 0)
    platform_path = args.platform if args.platform is not None else default_platform_path()
    if args.out is not None and args.out.exists():
        return _bad(f"--out {args.out}: exists")
    if args.substeps < 1:
        return _bad(f"--substeps {args.substeps}: must be >= 1")
    try:
        platform = load_platform(platform_path)
    except ParameterConfigError as exc:
        return _bad(f"--platform {platform_path}: {exc}")
    from .ablation import ablation, format_markdown
    from .crosscheck import check_start_angle

    try:
        if not math.isfinite(args.q2_0):
            raise ModelParameterError("q2_0", args.q2_0, "a finite number")
        check_start_angle(args.q2_0, platform)
    except ModelParameterError as exc:
        return _bad(f"--q2-0 {args.q2_0}: {exc}")
    try:
        table = format_markdown(ablation(platform, args.q2_0, args.substeps))
    except MujocoUnavailableError as exc:
        return _bad(str(exc))
    except ModelParameterError as exc:  # the platform cannot be modelled (e.g. l1 != l2)
        return _bad(f"--platform {platform_path}: {exc}")
    print(table, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
        print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
