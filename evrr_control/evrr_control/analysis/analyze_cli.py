"""analyze: recompute a recorded jump from the raw motor state, print the report, plot it.

    analyze BAG [--png PATH] [--json PATH] [--params-file FILE ...] [--repair] [--no-plot]
                [--filmstrip [PATH]]
    analyze BAG BAG ... [--summary runs.csv] [--compare-png runs.png]   (several jumps)

BAG is a rosbag2 bag directory (ours or any rosbag2 bag with the /evrr topics), a crashed bag
directory without metadata.yaml, or a bare .mcap file; --repair takes a bag directory or the
.mcap file inside one and never rewrites an intact bag. With several bags each is reported (and
plotted next to itself) as alone, then a comparison table follows (evrr_control.analysis.compare).
--filmstrip renders the jump's crouch, burst, take-off, apex and touchdown with MuJoCo
(evrr_control.sim_mujoco.filmstrip; needs `pip install mujoco` and Debian's libosmesa6).
Exit codes: 0 complete report(s), 3 a partial report (topics, phases or the end of the recording
missing: the report says what; a filmstrip asked for and not made says why on stderr), 4 a
complete report (and plot) but no filmstrip (the bag lacks the knee/torso data, or MuJoCo
cannot render: the message says which, and how to install),
2 bad input (not a bag, unreadable, bad parameters), 1 an unexpected failure; with several bags
the worst of them (1, then 2, then 4, then 3).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from evrr_msgs_py.params import ParameterConfigError

if TYPE_CHECKING:  # the analysis modules are imported when used (a fast --help)
    from ..recording.mcap_bag import BagRepair
    from .jump_analysis import JumpAnalysis

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_BAD_INPUT = 2
EXIT_PARTIAL = 3
EXIT_FILMSTRIP = 4  # a complete report and plot, the filmstrip could not be made
FILMSTRIP_NAME = "jump_filmstrip.png"
_DEFAULT = Path("<next to the plot>")  # --filmstrip without a PATH


def default_png(bag: Path) -> Path:
    """runs/<time>/bag -> runs/<time>/jump_analysis.png; x.mcap -> x.png."""
    return bag.with_suffix(".png") if bag.is_file() else bag.parent / "jump_analysis.png"


def default_filmstrip(bag: Path, png: Path | None = None) -> Path:
    """Next to the bag's plot: runs/<time>/jump_filmstrip.png; x.mcap -> x_filmstrip.png."""
    plot = png or default_png(bag)
    if plot.name == "jump_analysis.png":
        return plot.with_name(FILMSTRIP_NAME)
    return plot.with_name(plot.stem + "_filmstrip.png")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="analyze", description=__doc__.split("\n\n")[0],
        epilog="exit codes: 0 complete, 3 partial report, 4 no filmstrip (report done), "
               "2 bad input, 1 failure",
    )
    p.add_argument("bags", type=Path, nargs="+", metavar="bag",
                   help="bag directory or .mcap file (several: compared)")
    p.add_argument("--png", type=Path, default=None,
                   help="plot file (default: jump_analysis.png next to the bag directory; "
                        "one bag only)")
    p.add_argument("--no-plot", action="store_true", help="do not write the PNG(s)")
    p.add_argument("--filmstrip", type=Path, nargs="?", const=_DEFAULT, default=None,
                   metavar="PATH",
                   help="also render the jump as a filmstrip PNG with MuJoCo (crouch, burst, "
                        f"take-off, apex, touchdown; default PATH: {FILMSTRIP_NAME} next to "
                        "the plot). Needs pip install mujoco and apt-get install libosmesa6")
    p.add_argument("--json", type=Path, default=None,
                   help="also write the report as JSON (one bag only)")
    p.add_argument("--summary", type=Path, default=None,
                   help="write one CSV row per bag (the report's figures)")
    p.add_argument("--compare-png", type=Path, default=None,
                   help="plot the bursts of all bags on one figure")
    p.add_argument("--params-file", type=Path, action="append", default=[],
                   help="ROS params file with model.* parameters (overrides the bag's model)")
    p.add_argument("--min-ratio", type=float, default=None,
                   help="floor of |k| in omega_J = omega_m / k (default: the monitor's)")
    p.add_argument("--repair", action="store_true",
                   help="first make a crashed bag whole in place (bag directory or its .mcap): "
                        "an intact bag is left alone, a rewritten file's original is kept "
                        "(<name>.mcap.truncated, metadata.yaml.bak), every custom-data record "
                        "(evrr.model_parameters, ...) is kept")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(None if argv is None else list(argv))
    from ..monitor.formulas import DEFAULT_MIN_RATIO
    from .jump_analysis import model_values_from_files

    min_ratio = DEFAULT_MIN_RATIO if args.min_ratio is None else args.min_ratio
    if not min_ratio > 0.0:
        print(f"error: --min-ratio must be > 0, got {min_ratio}", file=sys.stderr)
        return EXIT_BAD_INPUT
    one_file = args.filmstrip is not None and args.filmstrip is not _DEFAULT
    if len(args.bags) > 1 and (args.png is not None or args.json is not None or one_file):
        print("error: --png and --json name one file (so does --filmstrip PATH): give one "
              "bag, or use --summary and --compare-png for several", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        overrides = model_values_from_files(args.params_file) if args.params_file else None
    except ParameterConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    codes, results = [], []
    for i, bag in enumerate(args.bags):
        if i:
            print()
        code, result = _analyse_one(bag, args, min_ratio, overrides)
        codes.append(code)
        if result is not None:
            results.append(result)
    if len(args.bags) > 1 or args.summary is not None or args.compare_png is not None:
        codes.append(_compare(results, args))
    return _worst(codes)


def _worst(codes: list[int]) -> int:
    for code in (EXIT_RUNTIME, EXIT_BAD_INPUT, EXIT_FILMSTRIP, EXIT_PARTIAL):
        if code in codes:
            return code
    return EXIT_OK


def repair_line(rep: BagRepair) -> str:
    """What --repair did, in one line."""
    s, kept = rep.summary, ", ".join(map(str, rep.backups))
    if rep.action == "intact":
        return (f"intact: {s.bag_dir} ({s.mcap_path.name} complete, metadata.yaml matches it, "
                f"{s.message_count} messages): nothing to repair, left as it is")
    if rep.action == "metadata":
        return (f"repaired {s.bag_dir}: {rep.reason}; wrote metadata.yaml ({s.message_count} "
                f"messages), {s.mcap_path.name} untouched"
                + (f"; the previous metadata.yaml is kept as {kept}" if kept else ""))
    return (f"repaired {s.bag_dir}: {rep.reason}; rewrote {s.mcap_path.name} with the "
            f"{s.message_count} messages up to its last complete record; the original is "
            f"kept as {kept}")


def _analyse_one(bag_path: Path, args: argparse.Namespace, min_ratio: float,
                 overrides: dict | None) -> tuple[int, JumpAnalysis | None]:
    """Report (and plot) one bag: (exit code, the analysis or None)."""
    from ..recording.mcap_bag import BagFormatError, repair_bag
    from .bag_reader import BagReadError, read_bag
    from .jump_analysis import analyse, analysis_json, format_analysis, platform_for

    if args.repair:
        try:
            print(repair_line(repair_bag(bag_path)), flush=True)
        except BagFormatError as exc:
            print(f"error: --repair: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT, None
        except OSError as exc:  # e.g. a read-only bag directory: nothing was replaced
            print(f"error: --repair: cannot write in {exc.filename or bag_path}: "
                  f"{exc.strerror or exc}", file=sys.stderr)
            return EXIT_BAD_INPUT, None
    try:
        bag = read_bag(bag_path)
        platform, source = platform_for(
            bag, overrides, "params file(s) " + ", ".join(map(str, args.params_file)))
    except (BagReadError, BagFormatError, ParameterConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT, None

    result = None
    filmstrip_ok = True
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

                png = write_png(result, args.png or default_png(bag_path))
                print(f"plot: {png}")
            else:
                print("no plot: the bag holds no /evrr/motor_state sample", file=sys.stderr)
        if args.filmstrip is not None:
            path = default_filmstrip(bag_path, args.png) if args.filmstrip is _DEFAULT \
                else args.filmstrip
            filmstrip_ok = write_filmstrip(result, path)
    except BrokenPipeError:  # output piped into `head`: not our failure
        sys.stderr.close()
        return (EXIT_OK if result is None or result.complete else EXIT_PARTIAL), result
    except Exception as exc:  # an analysis bug must still end with a clear message
        import traceback

        traceback.print_exc()
        print(f"error: analysis failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_RUNTIME, None
    if not filmstrip_ok and result.complete:
        return EXIT_FILMSTRIP, result
    return (EXIT_OK if result.complete else EXIT_PARTIAL), result


def write_filmstrip(result: JumpAnalysis, path: Path) -> bool:
    """Render the filmstrip; False (the reason on stderr, no file) when it cannot be."""
    from ..model.errors import ModelParameterError
    from ..sim_mujoco.errors import MujocoUnavailableError
    from ..sim_mujoco.filmstrip import RendererUnavailableError
    from ..sim_mujoco.filmstrip import write_filmstrip as render
    from .frames import FilmstripDataError, filmstrip_frames

    try:
        strip = filmstrip_frames(result)
        bag = result.bag_path
        name = f"{bag.parent.name}/{bag.name}" if bag.name == "bag" else bag.name
        title = (f"EVRR-K jump filmstrip: {name}   leg from {strip.source}   (blue line: the "
                 "torso at the crouch; ruler ticks every 10 cm)")
        render(result.platform, strip.frames, path, title)
    except (FilmstripDataError, RendererUnavailableError, MujocoUnavailableError) as exc:
        print(f"error: no filmstrip: {exc}", file=sys.stderr)
        return False
    except ModelParameterError as exc:  # a platform the MuJoCo model cannot represent
        print(f"error: no filmstrip: the MuJoCo model cannot draw this platform: {exc}",
              file=sys.stderr)
        return False
    for note in strip.notes:
        print(f"filmstrip note: {note}")
    print(f"filmstrip: {path}")
    return True


def _compare(results: list[JumpAnalysis], args: argparse.Namespace) -> int:
    from .compare import comparison_rows, format_comparison, write_csv, write_overlay_png

    if not results:
        print("error: no bag could be analysed: nothing to compare", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        rows = comparison_rows(results)
        print("\n" + format_comparison(rows), flush=True)
        if args.summary is not None:
            print(f"summary: {write_csv(rows, args.summary)}")
        if args.compare_png is not None:
            print(f"comparison plot: {write_overlay_png(results, args.compare_png)}")
    except OSError as exc:
        print(f"error: cannot write the comparison: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
