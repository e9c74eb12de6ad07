"""`physics_ablation`: the paper's H from the shipped model toward the paper's assumptions,
one change at a time, on both engines and the paper's simplified model (a markdown table).

    physics_ablation [--platform config/platform_1dof.yaml] [--q2-0 -2.27] [--out FILE.md]

Prints the table (and writes it to --out, which must not exist).  Exit codes: 0 done, 2 bad
input (a bad or missing platform file, --q2-0 outside the knee range, an existing --out,
mujoco not installed: pip install mujoco).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..model.errors import ModelParameterError
from .cli_common import BadInputError, add_platform_options, bad, parse, platform_and_start
from .errors import MujocoUnavailableError

PROG = "physics_ablation"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_platform_options(p)
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="also write the markdown table here (must not exist)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parse(build_parser(), argv)
    if isinstance(args, int):
        return args
    if args.out is not None and args.out.exists():
        return bad(PROG, f"--out {args.out}: exists")
    try:
        platform_path, platform = platform_and_start(args)
    except BadInputError as exc:
        return bad(PROG, str(exc))
    from .ablation import ablation, format_markdown

    try:
        table = format_markdown(ablation(platform, args.q2_0, args.substeps))
    except MujocoUnavailableError as exc:
        return bad(PROG, str(exc))
    except ModelParameterError as exc:  # the platform cannot be modelled (e.g. l1 != l2)
        return bad(PROG, f"--platform {platform_path}: {exc}")
    print(table, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
        print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
