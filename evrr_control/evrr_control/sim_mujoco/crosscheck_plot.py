"""The cross-check's overlay PNG: both engines' bursts on the same axes."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .crosscheck import CrosscheckResult, EngineRun

STYLES = {"plant": {"color": "tab:blue", "lw": 2.0, "label": "project plant (RK4)"},
          "mujoco": {"color": "tab:orange", "lw": 1.2, "ls": "--", "label": "MuJoCo"}}


def _panels(run: EngineRun) -> list[tuple[str, object]]:
    tr = run.trace
    return [("knee angle q2 (rad)", tr["q2"]), ("torso (hip) height (m)", tr["hip_height"]),
            ("torso (hip) speed (m/s)", tr.hip_speed), ("ground force (N)", tr["ground_force"]),
            ("joint torque (N m)", tr["joint_torque"]), ("joint power (W)", tr.joint_power)]


def write_overlay(result: CrosscheckResult, path: Path) -> Path:
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    for run in (result.plant, result.mujoco):
        t_ms = run.trace["t"] * 1e3
        style = STYLES[run.name]
        for ax, (title, y) in zip(axes.flat, _panels(run), strict=True):
            ax.plot(t_ms, y, **style)
            ax.set_title(title, fontsize=10)
            if run.takeoff is not None:
                ax.axvline(run.takeoff.t * 1e3, color=style["color"], lw=0.8, ls=":")
    for ax in axes[-1]:
        ax.set_xlabel("time from the burst (ms)")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=9)
    status = "all targets met" if result.passed else "FAILED: " + ", ".join(
        result.failed_targets())
    fig.suptitle(f"physics_crosscheck from q2_0 = {result.q2_0:.4f} rad: H plant "
                 f"{result.plant.height:.4f} m, MuJoCo {result.mujoco.height:.4f} m "
                 f"({status}; dotted: take-off)", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
