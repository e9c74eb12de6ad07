"""The four panels an engineer compares with the paper's experiment (matplotlib, Agg).

1. Iq command and Iq actual over time, phases shaded;
2. joint torque vs joint speed;
3. motor torque vs motor speed with the motor's torque envelope (MotorModel.max_torque);
4. knee angle vs joint power.
The burst window is drawn strongly, the rest of the recording faintly. Degrees and rpm on the
axes (SI inside).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from evrr_msgs_py.jump import JumpPhase

from ..model.motor import rad_s_to_rpm
from .jump_analysis import JumpAnalysis

PHASE_COLORS = {
    JumpPhase.IDLE: "#eeeeee", JumpPhase.POSITIONING: "#cfe2f3", JumpPhase.READY: "#d9ead3",
    JumpPhase.BURST: "#f4cccc", JumpPhase.FLIGHT: "#fff2cc", JumpPhase.LANDING: "#d9d2e9",
    JumpPhase.DONE: "#e6e6e6", JumpPhase.FAULT: "#ea9999",
}
DEG = 180.0 / math.pi


def burst_mask(a: JumpAnalysis) -> np.ndarray:
    stamps = a.series["stamp_ns"]
    bursts = [iv for iv in a.intervals if iv.phase == JumpPhase.BURST]
    if not bursts:
        if a.takeoff is not None:
            return stamps <= a.takeoff.stamp_ns
        return np.ones(stamps.shape, bool)
    iv = bursts[-1]
    end = iv.end_ns if iv.end_ns is not None else (int(stamps[-1]) if stamps.size else 0)
    return (stamps >= iv.start_ns) & (stamps <= end)


def _time_window(a: JumpAnalysis) -> tuple[float, float] | None:
    """x-range of panel 1 (s from the burst): the jump, not a long idle before it."""
    stamps = a.series["stamp_ns"]
    if not stamps.size:
        return None
    t0 = a.t0_ns
    start = next((iv.start_ns for iv in a.intervals if iv.phase == JumpPhase.BURST), None)
    if start is None:
        return None
    end_iv = [iv for iv in a.intervals if iv.phase in (JumpPhase.DONE, JumpPhase.FAULT)]
    end = end_iv[-1].start_ns if end_iv else int(stamps[-1])
    return (start - t0) * 1e-9 - 0.3, (end - t0) * 1e-9 + 0.3


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="gray")


def write_png(a: JumpAnalysis, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    s = a.series
    t0 = a.t0_ns
    t = (s["stamp_ns"] - t0) * 1e-9
    burst = burst_mask(a)
    rest = ~burst
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    (ax1, ax2), (ax3, ax4) = axes

    # 1. Iq command and actual, phases shaded.
    for iv in a.intervals:
        end = iv.end_ns if iv.end_ns is not None else (int(s["stamp_ns"][-1]) if t.size else
                                                       iv.start_ns)
        ax1.axvspan((iv.start_ns - t0) * 1e-9, (end - t0) * 1e-9,
                    color=PHASE_COLORS.get(iv.phase, "#ffffff"), alpha=0.8, lw=0,
                    label=iv.phase.value)
    if t.size:
        ax1.plot(t, s["iq"], color="tab:blue", lw=1.2, label="Iq actual")
    if a.command_iq.size:
        ax1.step((a.command_stamps_ns - t0) * 1e-9, a.command_iq, where="post",
                 color="tab:red", lw=1.0, label="Iq command")
    elif t.size:
        _no_data(ax1, "no /evrr/current_command in the bag")
    if not t.size:
        _no_data(ax1, "no /evrr/motor_state in the bag")
    window = _time_window(a)
    if window is not None:
        ax1.set_xlim(*window)
    handles, labels = ax1.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=False))
    ax1.legend(unique.values(), unique.keys(), fontsize=7, loc="upper right", ncol=2)
    ax1.set_xlabel("time from burst start [s]")
    ax1.set_ylabel("q-axis current [A]")
    ax1.set_title("Iq command and actual")

    # 2. joint torque vs joint speed.
    if t.size:
        ax2.plot(s["omega_j"][rest], s["tau_j"][rest], ".", ms=1.5, color="0.75",
                 label="rest of the record")
        ax2.plot(s["omega_j"][burst], s["tau_j"][burst], "-", lw=1.5, color="tab:red",
                 label="burst")
        ax2.legend(fontsize=8)
    else:
        _no_data(ax2, "no motor state")
    ax2.set_xlabel("joint speed omega_J [rad/s]")
    ax2.set_ylabel("joint torque tau_J [N m]")
    ax2.set_title("joint torque vs joint speed")

    # 3. motor torque vs motor speed with the envelope.
    motor = a.platform.motor
    w = np.linspace(0.0, motor.omega_no_load * 1.05, 400)
    env = np.asarray(motor.max_torque(w), dtype=float)
    rpm = np.asarray(rad_s_to_rpm(w), dtype=float)
    ax3.plot(rpm, env, "k-", lw=1.5, label="motor envelope")
    ax3.plot(-rpm, -env, "k--", lw=0.8)
    if t.size:
        ms_rpm = np.asarray(rad_s_to_rpm(s["motor_speed"]), dtype=float)
        ax3.plot(ms_rpm[rest], s["motor_torque"][rest], ".", ms=1.5, color="0.75")
        ax3.plot(ms_rpm[burst], s["motor_torque"][burst], "-", lw=1.5, color="tab:red",
                 label="burst")
    ax3.axvline(rad_s_to_rpm(motor.omega_high_loss), color="tab:orange", lw=0.8, ls=":",
                label="high-loss speed")
    ax3.legend(fontsize=8)
    ax3.set_xlabel("motor speed [rpm]")
    ax3.set_ylabel("motor torque K_T Iq [N m]")
    ax3.set_title("motor torque vs motor speed")

    # 4. knee angle vs joint power.
    if t.size:
        ax4.plot(s["q2"][rest] * DEG, s["power"][rest], ".", ms=1.5, color="0.75")
        ax4.plot(s["q2"][burst] * DEG, s["power"][burst], "-", lw=1.5, color="tab:red",
                 label="burst")
        if a.takeoff is not None:
            ax4.axvline(a.takeoff.q2 * DEG, color="tab:green", lw=1.0, ls="--",
                        label=f"take-off ({a.takeoff.source})")
        ax4.legend(fontsize=8)
    else:
        _no_data(ax4, "no motor state")
    ax4.set_xlabel("knee angle q2 [deg] (0 = straight)")
    ax4.set_ylabel("joint power P_J [W]")
    ax4.set_title("knee angle vs joint power")

    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    r = a.report
    title = f"EVRR-K jump: {a.bag_path.name}"
    if math.isfinite(r.estimated_height_m):
        title += f"   H = {r.estimated_height_m * 100:.1f} cm"
    if not a.complete:
        title += "   (partial: see report)"
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
