"""Several recorded jumps side by side (`analyze BAG BAG ... --summary runs.csv --compare-png`):
one row per bag with the report's figures, as a table, a CSV file and an overlay plot of the
bursts (joint torque vs joint speed, joint power vs knee angle), so runs, designs or gains can be
compared without writing a script."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from .jump_analysis import JumpAnalysis
from .plots import DEG, burst_mask  # plots selects the Agg backend (no screen)

# (JumpReport field, table header, unit, scale from the field's value, CSV column)
COLUMNS: tuple[tuple[str, str, str, float, str], ...] = (
    ("estimated_height_m", "H", "m", 1.0, "height_m"),
    ("peak_joint_torque_nm", "peak tau_J", "N m", 1.0, "peak_joint_torque_nm"),
    ("peak_joint_speed_rad_s", "peak omega_J", "rad/s", 1.0, "peak_joint_speed_rad_s"),
    ("peak_joint_power_w", "peak P_J", "W", 1.0, "peak_joint_power_w"),
    ("max_motor_speed_rpm", "max motor", "rpm", 1.0, "max_motor_speed_rpm"),
    ("takeoff_angle_rad", "take-off q2", "deg", DEG, "takeoff_angle_deg"),
    ("takeoff_time_s", "take-off t", "s", 1.0, "takeoff_time_s"),
    ("takeoff_com_velocity_m_s", "take-off v", "m/s", 1.0, "takeoff_com_velocity_m_s"),
)


def comparison_rows(results: list[JumpAnalysis]) -> list[dict[str, object]]:
    """One dict per bag, keyed by the CSV columns: bag, complete, the report's figures in the
    table's units (NaN where missing), missing."""
    rows = []
    for a in results:
        row: dict[str, object] = {"bag": str(a.bag_path), "complete": a.complete}
        for field, _, _, scale, column in COLUMNS:
            row[column] = float(getattr(a.report, field)) * scale
        row["missing"] = a.report.missing
        rows.append(row)
    return rows


def format_comparison(rows: list[dict[str, object]]) -> str:
    head = f"{'bag':<32}" + "".join(f"{h:>14}" for _, h, _, _, _ in COLUMNS)
    units = f"{'':<32}" + "".join(f"{'[' + u + ']':>14}" for _, _, u, _, _ in COLUMNS)
    lines = [f"Comparison of {len(rows)} jump{'' if len(rows) == 1 else 's'}", head, units]
    for row in rows:
        name = Path(str(row["bag"]))
        label = (name.parent.name + "/" + name.name) if name.name == "bag" else name.name
        cells = "".join(
            f"{v:>14.4g}" if math.isfinite(v := float(row[column])) else f"{'-':>14}"  # type: ignore[arg-type]
            for _, _, _, _, column in COLUMNS)
        lines.append(f"{label[-32:]:<32}{cells}" + ("" if row["complete"] else "  (partial)"))
    heights = [float(r["height_m"]) for r in rows  # type: ignore[arg-type]
               if math.isfinite(float(r["height_m"]))]  # type: ignore[arg-type]
    if len(heights) > 1:
        lines.append(f"H over {len(heights)} jumps: mean {np.mean(heights):.4g} m, "
                     f"std {np.std(heights, ddof=1):.3g} m, min {min(heights):.4g}, "
                     f"max {max(heights):.4g}")
    return "\n".join(lines)


def write_csv(rows: list[dict[str, object]], path: Path) -> Path:
    """The rows, in the units their column names say; empty cells where a figure is missing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = ["bag", "complete", *(c for _, _, _, _, c in COLUMNS), "missing"]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                             for k, v in row.items()})
    return path


def write_overlay_png(results: list[JumpAnalysis], path: Path) -> Path:
    """The bursts of every bag on two panels: tau_J vs omega_J and P_J vs q2."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    for a in results:
        s = a.series
        if not s["stamp_ns"].size:
            continue
        burst = burst_mask(a)
        h = a.report.estimated_height_m
        label = a.bag_path.parent.name if a.bag_path.name == "bag" else a.bag_path.name
        if math.isfinite(h):
            label += f" (H {h * 100:.1f} cm)"
        ax1.plot(s["omega_j"][burst], s["tau_j"][burst], lw=1.3, label=label)
        ax2.plot(s["q2"][burst] * DEG, s["power"][burst], lw=1.3, label=label)
    ax1.set_xlabel("joint speed omega_J [rad/s]")
    ax1.set_ylabel("joint torque tau_J [N m]")
    ax1.set_title("burst: joint torque vs joint speed")
    ax2.set_xlabel("knee angle q2 [deg] (0 = straight)")
    ax2.set_ylabel("joint power P_J [W]")
    ax2.set_title("burst: joint power vs knee angle")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"EVRR-K: {len(results)} jumps compared")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
