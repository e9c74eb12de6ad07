"""`mechanism_explorer`: the reduction ratio k(q2) of the ball-screw crank for given parameters,
and its sensitivity to r and S0 (the paper's parameter-sensitivity figure), as a table, a JSON
file and a PNG.

    mechanism_explorer --r-mm 47 --s0-mm 259 --lead-mm 10 --dtheta-deg 0 \\
        --sweep-r-mm 25,35,47,60,75 --sweep-s0-mm 100,150,200,250 --out-dir results/explorer

Exit codes: 0 done, 2 bad input (named option and allowed range), 1 failure writing outputs.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model import BallScrewCrank, BallScrewParams, ModelParameterError
from ..model.params import platform_mechanism
from .report import write_json
from .study import DEG, MM


@dataclass(frozen=True)
class Curve:
    label: str
    params: BallScrewParams
    ratio: np.ndarray  # k at the table's angles
    k_max: float
    q2_peak: float


def parse_list(option: str, text: str) -> list[float]:
    """"25,35,47" -> [25.0, 35.0, 47.0]; every value > 0."""
    values = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        try:
            v = float(part)
        except ValueError:
            raise ModelParameterError(option, part, "a comma-separated list of numbers") from None
        values.append(_positive(option, v, "mm"))
    if not values:
        raise ModelParameterError(option, text, "at least one value")
    return values


def _positive(option: str, value: float, unit: str) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise ModelParameterError(option, value, f"> 0 {unit}")
    return value


def curve(label: str, r_mm: float, s0_mm: float, lead_mm: float, dtheta_deg: float,
          q2: np.ndarray) -> Curve:
    params = BallScrewParams(r=r_mm * MM, S0=s0_mm * MM, Q=lead_mm * MM,
                             delta_theta=dtheta_deg * DEG)
    crank = BallScrewCrank(params)
    k_max, q2_peak = crank.peak_ratio
    return Curve(label, params, np.asarray(crank.ratio(q2), dtype=float), float(k_max),
                 float(q2_peak))


def format_tables(flexion_deg: np.ndarray, groups: dict[str, list[Curve]]) -> str:
    lines = []
    for title, curves in groups.items():
        lines.append(f"{title}: k(q2) (motor rad per joint rad)")
        head = f"{'flexion deg':>11} " + " ".join(f"{c.label:>12}" for c in curves)
        lines += [head, "-" * len(head)]
        for i, f in enumerate(flexion_deg):
            lines.append(f"{f:11.1f} " + " ".join(f"{c.ratio[i]:12.3f}" for c in curves))
        lines.append(f"{'k_max':>11} " + " ".join(f"{c.k_max:12.3f}" for c in curves))
        lines.append(f"{'peak at deg':>11} "
                     + " ".join(f"{-c.q2_peak / DEG:12.1f}" for c in curves))
        lines.append("")
    return "\n".join(lines).rstrip()


def plot(flexion_deg: np.ndarray, groups: dict[str, list[Curve]], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5 * len(groups), 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(1, len(groups)))
    for ax, (title, curves) in zip(axes, groups.items(), strict=True):
        for c in curves:
            ax.plot(flexion_deg, c.ratio, label=c.label)
        ax.set_title(title)
        ax.set_xlabel("knee flexion -q2 (deg)")
        ax.set_ylabel("k (motor rad / joint rad)")
        ax.invert_xaxis()
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)
    return path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mechanism_explorer", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    # Defaults: the platform's mechanism (evrr_model.md §7; config/platform_1dof.yaml's
    # model.ball_screw.*), from the model's preset rather than literals that can drift.
    plat = platform_mechanism()
    p.add_argument("--r-mm", type=float, default=round(plat.r / MM, 6),
                   help="crank length r (default: the platform's, %(default)g)")
    p.add_argument("--s0-mm", type=float, default=round(plat.S0 / MM, 6),
                   help="frame offset S0 (default: the platform's, %(default)g)")
    p.add_argument("--lead-mm", type=float, default=round(plat.Q / MM, 6),
                   help="screw lead Q (default: the platform's, %(default)g)")
    p.add_argument("--dtheta-deg", type=float, default=round(plat.delta_theta / DEG, 6),
                   help="assembly offset delta_theta, in [-90, 90] (default: the platform's, "
                        "%(default)g)")
    p.add_argument("--sweep-r-mm", default="25,35,47,60,75", help="r values for the r sweep")
    p.add_argument("--sweep-s0-mm", default="100,150,200,250",
                   help="S0 values for the S0 sweep")
    p.add_argument("--step-deg", type=float, default=15.0,
                   help="table step in knee flexion (default 15 deg; the plot is finer)")
    p.add_argument("--out-dir", type=Path, default=Path("results/explorer"))
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        r = _positive("--r-mm", args.r_mm, "mm")
        s0 = _positive("--s0-mm", args.s0_mm, "mm")
        lead = _positive("--lead-mm", args.lead_mm, "mm")
        if not (math.isfinite(args.dtheta_deg) and -90.0 <= args.dtheta_deg <= 90.0):
            raise ModelParameterError("--dtheta-deg", args.dtheta_deg, "in [-90, 90] deg")
        step = args.step_deg
        if not (math.isfinite(step) and 0.0 < step <= 180.0):
            raise ModelParameterError("--step-deg", step, "in (0, 180] deg")
        sweep_r = parse_list("--sweep-r-mm", args.sweep_r_mm)
        sweep_s0 = parse_list("--sweep-s0-mm", args.sweep_s0_mm)
    except ModelParameterError as err:
        print(f"mechanism_explorer: error: {err}", file=sys.stderr)
        return 2

    flexion = np.arange(180.0, -1e-9, -step)
    q2 = -flexion * DEG
    dth = args.dtheta_deg
    groups = {
        f"r={r:g} mm, S0={s0:g} mm, dth={dth:g} deg": [curve("base", r, s0, lead, dth, q2)],
        f"r sweep (S0={s0:g} mm)": [curve(f"r={v:g}", v, s0, lead, dth, q2) for v in sweep_r],
        f"S0 sweep (r={r:g} mm)": [curve(f"S0={v:g}", r, v, lead, dth, q2) for v in sweep_s0],
    }
    print(format_tables(flexion, groups))
    fine = np.linspace(180.0, 0.0, 361)
    fine_groups = {t: [curve(c.label, c.params.r / MM, c.params.S0 / MM, lead, dth,
                             -fine * DEG) for c in cs] for t, cs in groups.items()}
    doc = {
        "lead_mm": lead, "delta_theta_deg": dth, "flexion_deg": flexion.tolist(),
        "groups": {t: [{"label": c.label, "r_mm": c.params.r / MM, "S0_mm": c.params.S0 / MM,
                        "k": c.ratio.tolist(), "k_max": c.k_max,
                        "peak_flexion_deg": -c.q2_peak / DEG} for c in cs]
                   for t, cs in groups.items()},
    }
    try:
        print(f"\nJSON: {write_json(doc, args.out_dir / 'mechanism_explorer.json')}")
        if not args.no_plot:
            args.out_dir.mkdir(parents=True, exist_ok=True)
            print(f"plot: {plot(fine, fine_groups, args.out_dir / 'mechanism_explorer.png')}")
    except OSError as err:
        print(f"mechanism_explorer: error: cannot write to {args.out_dir}: {err}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
