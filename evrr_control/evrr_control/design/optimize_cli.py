"""`optimize`: run a knee design study (grid + local refinement), print the results table,
write a JSON file and PNG plots of the best designs.

    optimize --study config/design_study_fullscale.yaml --out-dir results/design
    optimize --resolution r_mm=5,S0_mm=25 --no-refine      # a coarser, quicker study

Exit codes: 0 done, 2 bad input (study file, option, or more work than the limits of
evrr_control.design.study allow: grid designs x time steps, refinement time steps; reported
before any simulation runs), 1 failure while writing the outputs. Progress and its ETA go to
stderr (--no-progress: none).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..model import ModelParameterError
from .optimize import run_study
from .report import format_table, result_to_dict, write_json
from .study import RESOLUTION_KEYS, StudyError, check_work, load_study

DEFAULT_STUDY = Path("config/design_study_fullscale.yaml")


def default_study_path() -> Path:
    """config/design_study_fullscale.yaml from the working directory, else the checkout's."""
    if DEFAULT_STUDY.exists():
        return DEFAULT_STUDY
    repo = Path(__file__).resolve().parents[3] / DEFAULT_STUDY
    return repo if repo.exists() else DEFAULT_STUDY


def parse_resolution(items: list[str]) -> dict[str, float]:
    """["r_mm=2,S0_mm=10", "k=1"] -> {"r_mm": 2.0, "S0_mm": 10.0, "k": 1.0}."""
    steps: dict[str, float] = {}
    for item in items:
        for part in filter(None, (p.strip() for p in item.split(","))):
            key, sep, value = part.partition("=")
            if not sep or key not in RESOLUTION_KEYS:
                raise StudyError("--resolution", part,
                                 "KEY=STEP with KEY one of " + ", ".join(RESOLUTION_KEYS))
            try:
                steps[key] = float(value)
            except ValueError:
                raise StudyError(f"--resolution {key}", value, "a number > 0") from None
    return steps


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="optimize", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--study", type=Path, default=None,
                   help=f"study file (default: {DEFAULT_STUDY})")
    p.add_argument("--out-dir", type=Path, default=Path("results/design"),
                   help="where the JSON and PNG files go (default: results/design)")
    p.add_argument("--resolution", action="append", default=[], metavar="KEY=STEP[,...]",
                   help="override grid steps in the file's units: "
                        + ", ".join(RESOLUTION_KEYS))
    p.add_argument("--no-refine", action="store_true", help="grid only")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress lines (elapsed time and ETA, on stderr)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for a bad option
        return int(exc.code or 0)
    try:
        study = load_study(args.study if args.study is not None else default_study_path())
        steps = parse_resolution(args.resolution)
        if steps:
            study = study.with_resolution(steps)
        refine = False if args.no_refine else None
        check_work(study, refine)  # before any simulation
    except ModelParameterError as err:
        print(f"optimize: error: {err}", file=sys.stderr)
        return 2

    result = run_study(study, refine=refine, progress=not args.no_progress)
    print(format_table(result))
    try:
        json_path = write_json(result_to_dict(result), args.out_dir / f"design_{study.name}.json")
        print(f"\nJSON: {json_path}")
        if not args.no_plots:
            from .plots import plot_study  # matplotlib only when plotting

            for path in plot_study(result, args.out_dir):
                print(f"plot: {path}")
    except OSError as err:
        print(f"optimize: error: cannot write to {args.out_dir}: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
