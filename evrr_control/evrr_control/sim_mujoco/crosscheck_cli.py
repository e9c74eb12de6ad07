"""`physics_crosscheck`: the same open-loop burst on the project's plant and on MuJoCo.

    physics_crosscheck [--platform config/platform_1dof.yaml] [--q2-0 -2.27]
        [--out-dir DIR] [--json PATH] [--substeps 5]

Writes DIR/crosscheck.json (or --json PATH) with each engine's take-off time, angle, CoM
velocity and the paper's H, their differences and pass/fail per target, and DIR/crosscheck.png
(q2, torso height and speed, ground force, joint torque and power, both engines overlaid).
Exit codes: 0 all targets met, 1 a target missed (named on stderr), 2 bad input (a bad or
missing platform file, --q2-0 outside the knee range, an existing non-empty --out-dir,
mujoco not installed: pip install mujoco).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from evrr_msgs_py.params import ParameterConfigError

from ..model.errors import ModelParameterError
from .errors import MujocoUnavailableError
from .plant import DEFAULT_SUBSTEPS
from .platform_file import default_platform_path, load_platform

JSON_NAME = "crosscheck.json"
PNG_NAME = "crosscheck.png"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="physics_crosscheck", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--platform", type=Path, default=None,
                   help="platform params file (default: config/platform_1dof.yaml)")
    p.add_argument("--q2-0", type=float, default=-2.27, dest="q2_0", metavar="RAD",
                   help="initial knee angle, inside the knee range (default -2.27)")
    p.add_argument("--out-dir", type=Path, default=None,
                   help="where the JSON and PNG go; must not exist or be empty "
                        "(default: runs/physics_crosscheck_<UTC time>)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help=f"JSON path (default: OUT_DIR/{JSON_NAME})")
    p.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS,
                   help=f"MuJoCo substeps per 1 ms period (default {DEFAULT_SUBSTEPS}; more: a "
                        "smaller step)")
    return p


def _out_dir(arg: Path | None) -> Path:
    if arg is None:
        return Path("runs") / time.strftime("physics_crosscheck_%Y%m%dT%H%M%SZ", time.gmtime())
    if arg.exists() and (not arg.is_dir() or any(arg.iterdir())):
        raise ValueError(f"--out-dir {arg}: exists and is not an empty directory")
    return arg


def _bad(message: str) -> int:
    print(f"physics_crosscheck: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for a bad option
        return int(exc.code or 0)
    platform_path = args.platform if args.platform is not None else default_platform_path()
    try:
        out_dir = _out_dir(args.out_dir)
        platform = load_platform(platform_path)
    except (ValueError, ParameterConfigError) as exc:
        return _bad(f"--platform {platform_path}: {exc}" if not str(exc).startswith("--")
                    else str(exc))
    if not math.isfinite(args.q2_0):
        return _bad(f"--q2-0 {args.q2_0}: not a finite number")
    if args.substeps < 1:
        return _bad(f"--substeps {args.substeps}: must be >= 1")
    try:
        from .crosscheck import check_start_angle, crosscheck, result_to_dict
        from .crosscheck_plot import write_overlay

        check_start_angle(args.q2_0, platform)
    except ModelParameterError as exc:
        return _bad(f"--q2-0 {args.q2_0}: {exc}")
    try:
        result = crosscheck(platform, args.q2_0, substeps=args.substeps)
    except MujocoUnavailableError as exc:
        return _bad(str(exc))
    except ModelParameterError as exc:  # the platform cannot be modelled (e.g. l1 != l2)
        return _bad(f"--platform {platform_path}: {exc}")
    doc = result_to_dict(result)
    doc["platform"] = str(platform_path)
    json_path = args.json if args.json is not None else out_dir / JSON_NAME
    png = write_overlay(result, out_dir / PNG_NAME)
    doc["png"] = str(png)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    print(format_summary(doc))
    print(f"written: {json_path}, {png}")
    if not result.passed:
        print("physics_crosscheck: targets missed: " + ", ".join(result.failed_targets()),
              file=sys.stderr)
        return 1
    return 0


def format_summary(doc: dict) -> str:
    scale = {"takeoff_time": (1e3, "ms"), "takeoff_angle": (1.0, "rad"),
             "com_velocity": (1.0, "m/s"), "height": (1.0, "m")}
    lines = [f"{'target':<14} {'plant':>10} {'MuJoCo':>10} {'difference':>14} {'limit':>10}"]
    for name, t in doc["targets"].items():
        k, unit = scale[name]

        def show(x: float | None, k: float = k) -> str:
            return "n/a" if x is None else f"{x * k:.4f}"
        diff = "n/a" if t["difference"] is None else (
            f"{100 * t['difference']:+.2g} %" if t["relative"]
            else f"{t['difference'] * k:+.2g} {unit}")
        limit = f"{100 * t['limit']:g} %" if t["relative"] else f"{t['limit'] * k:g} {unit}"
        lines.append(f"{name:<14} {show(t['plant']):>10} {show(t['mujoco']):>10} {diff:>14} "
                     f"{limit:>10}  {'ok' if t['pass'] else 'MISSED'}")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
