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
import sys
import time
from pathlib import Path

from ..model.errors import ModelParameterError
from .cli_common import BadInputError, add_platform_options, bad, parse, platform_and_start
from .errors import MujocoUnavailableError

PROG = "physics_crosscheck"
JSON_NAME = "crosscheck.json"
PNG_NAME = "crosscheck.png"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_platform_options(p)
    p.add_argument("--out-dir", type=Path, default=None,
                   help="where the JSON and PNG go; must not exist or be empty "
                        "(default: runs/physics_crosscheck_<UTC time>)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help=f"JSON path (default: OUT_DIR/{JSON_NAME})")
    return p


def _out_dir(arg: Path | None) -> Path:
    if arg is None:
        return Path("runs") / time.strftime("physics_crosscheck_%Y%m%dT%H%M%SZ", time.gmtime())
    if arg.exists() and (not arg.is_dir() or any(arg.iterdir())):
        raise BadInputError(f"--out-dir {arg}: exists and is not an empty directory")
    return arg


def main(argv: list[str] | None = None) -> int:
    args = parse(build_parser(), argv)
    if isinstance(args, int):
        return args
    try:
        out_dir = _out_dir(args.out_dir)
        platform_path, platform = platform_and_start(args)
    except BadInputError as exc:
        return bad(PROG, str(exc))
    from .crosscheck import crosscheck, result_to_dict
    from .crosscheck_plot import write_overlay

    try:
        result = crosscheck(platform, args.q2_0, substeps=args.substeps)
    except MujocoUnavailableError as exc:
        return bad(PROG, str(exc))
    except ModelParameterError as exc:  # the platform cannot be modelled (e.g. l1 != l2)
        return bad(PROG, f"--platform {platform_path}: {exc}")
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
        print(f"{PROG}: targets missed: " + ", ".join(result.failed_targets()), file=sys.stderr)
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
