"""analyze: recompute a recorded jump from the raw motor state, print the report, plot it.

    analyze BAG [--png PATH] [--json PATH] [--params-file FILE ...] [--repair] [--no-plot]

BAG is a rosbag2 bag directory (ours or any rosbag2 bag with the /evrr topics), a crashed bag
directory without metadata.yaml, or a bare .mcap file. Exit codes: 0 complete report,
3 partial report (topics, phases or the end of the recording missing: the report says what),
2 bad input (not a bag, unreadable, bad parameters), 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from evrr_msgs_py.params import ParameterConfigError

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_BAD_INPUT = 2
EXIT_PARTIAL = 3


def default_png(bag: Path) -> Path:
    """runs/<time>/bag -> runs/<time>/jump_analysis.png; x.mcap -> x.png."""
    return bag.with_suffix(".png") if bag.is_file() else bag.parent / "jump_analysis.png"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="analyze", description=__doc__.split("\n\n")[0],
        epilog="exit codes: 0 complete, 3 partial report, 2 bad input, 1 failure",
    )
    p.add_argument("bag", type=Path, help="bag directory or .mcap file")
    p.add_argument("--png", type=Path, default=None,
                   help="plot file (default: jump_analysis.png next to the bag directory)")
    p.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    p.add_argument("--json", type=Path, default=None, help="also write the report as JSON")
    p.add_argument("--params-file", type=Path, action="append", default=[],
                   help="ROS params file with model.* parameters (overrides the bag's model)")
    p.add_argument("--min-ratio", type=float, default=None,
                   help="floor of |k| in omega_J = omega_m / k (default: the monitor's)")
    p.add_argument("--repair", action="store_true",
                   help="first rewrite a crashed bag in place (summary, footer, metadata.yaml)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(None if argv is None else list(argv))
    from ..monitor.formulas import DEFAULT_MIN_RATIO
    from ..recording.mcap_bag import BagFormatError, recover_bag
    from .bag_reader import BagReadError, read_bag
    from .jump_analysis import (
        analyse,
        analysis_json,
        format_analysis,
        model_values_from_files,
        platform_for,
    )

    min_ratio = DEFAULT_MIN_RATIO if args.min_ratio is None else args.min_ratio
    if not min_ratio > 0.0:
        print(f"error: --min-ratio must be > 0, got {min_ratio}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        overrides = model_values_from_files(args.params_file) if args.params_file else None
        if args.repair:
            summary = recover_bag(args.bag)
            print(f"repaired {summary.bag_dir}: {summary.message_count} messages kept")
        bag = read_bag(args.bag)
        platform, source = platform_for(
            bag, overrides, "params file(s) " + ", ".join(map(str, args.params_file)))
    except (BagReadError, BagFormatError, ParameterConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        result = analyse(bag, platform, source, min_ratio)
        print(format_analysis(result), flush=True)
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(analysis_json(result), indent=2))
            print(f"json: {args.json}")
        if not args.no_plot:
            if result.series["stamp_ns"].size:
                from .plots import write_png

                png = write_png(result, args.png or default_png(args.bag))
                print(f"plot: {png}")
            else:
                print("no plot: the bag holds no /evrr/motor_state sample", file=sys.stderr)
    except BrokenPipeError:  # output piped into `head`: not our failure
        sys.stderr.close()
        return EXIT_OK if result.complete else EXIT_PARTIAL
    except Exception as exc:  # an analysis bug must still end with a clear message
        import traceback

        traceback.print_exc()
        print(f"error: analysis failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    return EXIT_OK if result.complete else EXIT_PARTIAL


if __name__ == "__main__":
    raise SystemExit(main())
