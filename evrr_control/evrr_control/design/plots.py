"""PNG plots of the optimizer's best designs (matplotlib's Agg canvas; no pyplot, no display).

For every initial angle, one figure comparing the best EVRR-K with the best FRR-K against the
knee angle: k(q2), the motor-to-CoM ratio k*lambda, motor power, motor speed and the work done
by the motor; and one summary figure of the jump heights.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..model import Leg, MotorModel, make_transmission, rad_s_to_rpm
from ..model.takeoff import JumpResult, simulate_jump
from .optimize import EVRR, FRR, DesignOutcome, StudyResult, flexion_deg
from .study import DEG, MM, DesignStudy

COLORS = {EVRR: "tab:blue", FRR: "tab:orange"}


def simulate_best(study: DesignStudy, outcome: DesignOutcome) -> JumpResult | None:
    """The time series of an outcome's design (None if it cannot jump)."""
    if not outcome.can_jump or outcome.params is None:
        return None
    return simulate_jump(make_transmission(outcome.params), study.leg, study.motor,
                         outcome.q2_0, dt=study.dt, t_max=study.t_max, record_series=True,
                         q2_takeoff=study.q2_takeoff, g=study.g)


def label(outcome: DesignOutcome) -> str:
    p = outcome.params
    if outcome.kind == EVRR and p is not None:
        return (f"{EVRR} r={p.r / MM:.1f} mm, S0={p.S0 / MM:.1f} mm, "
                f"dth={p.delta_theta / DEG:.1f} deg: H={outcome.height:.3f} m")
    if p is not None:
        return f"{FRR} k={p.k:.2f}: H={outcome.height:.3f} m"
    return f"{outcome.kind}: cannot jump"


def plot_study(result: StudyResult, out_dir: str | Path) -> list[Path]:
    """Write best_designs_<flexion>deg.png per initial angle and heights.png; return paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [plot_angle(result, a, out) for a in range(len(result.angles))]
    paths.append(plot_heights(result, out / "heights.png"))
    return paths


def plot_angle(result: StudyResult, index: int, out_dir: Path) -> Path:
    study = result.study
    angle = result.angles[index]
    leg, motor = Leg(study.leg), MotorModel(study.motor)
    fig = Figure(figsize=(15, 8.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3)
    ax_k, ax_kl, ax_p, ax_w, ax_e, ax_txt = axes.ravel()
    q_grid = np.linspace(angle.q2_0, study.q2_takeoff, 400)
    for outcome in (angle.evrr, angle.frr):
        jump = simulate_best(study, outcome)
        if jump is None or jump.series is None:
            continue
        s = jump.series
        color, name = COLORS[outcome.kind], outcome.kind
        trans = make_transmission(outcome.params)
        k = np.asarray(trans.ratio(q_grid), dtype=float)
        ax_k.plot(-q_grid / DEG, k, color=color, label=name)
        ax_kl.plot(-q_grid / DEG, k / np.asarray(leg.com_jacobian(q_grid)), color=color,
                   label=name)
        flex = -s["q2"] / DEG
        ax_p.plot(flex, s["motor_power"], color=color, label=name)
        ax_w.plot(flex, np.asarray(rad_s_to_rpm(s["omega_m"])), color=color, label=name)
        work = np.concatenate(([0.0], np.cumsum(0.5 * (s["motor_power"][1:]
                                                       + s["motor_power"][:-1])
                                                * np.diff(s["t"]))))
        ax_e.plot(flex, work, color=color, label=f"{name} (W_to = {jump.w_takeoff:.0f} J)")
    for w, text in ((motor.omega_high_loss, "high-loss"), (motor.omega_no_load, "no-load")):
        ax_w.axhline(float(rad_s_to_rpm(w)), color="grey", ls="--", lw=0.8)
        ax_w.text(-study.q2_takeoff / DEG, float(rad_s_to_rpm(w)), text, va="bottom",
                  fontsize=8, color="grey")
    ax_p.axhline(motor.p_peak, color="grey", ls="--", lw=0.8)
    _style(ax_k, "reduction ratio k(q2)", "k (motor rad / joint rad)")
    _style(ax_kl, "motor-to-CoM ratio k lambda", "k / J (motor rad / m)")
    ax_kl.set_yscale("log")
    _style(ax_p, "motor power tau_m omega_m", "W")
    _style(ax_w, "motor speed", "rpm")
    _style(ax_e, "work done by the motor", "J")
    ax_txt.axis("off")
    lines = [f"q2_0 = {angle.q2_0:.4f} rad ({flexion_deg(angle.q2_0):.0f} deg flexion)", "",
             label(angle.evrr), label(angle.frr)]
    if angle.improvement_percent is not None:
        lines += ["", f"EVRR-K vs FRR-K: {angle.improvement_percent:+.1f} %"]
    ax_txt.text(0.0, 1.0, "\n".join(lines), va="top", fontsize=10, family="monospace",
                wrap=True)
    fig.suptitle(f"Best designs, study '{study.name}'")
    path = out_dir / f"best_designs_{flexion_deg(angle.q2_0):.0f}deg.png"
    fig.savefig(path, dpi=90)
    return path


def plot_heights(result: StudyResult, path: Path) -> Path:
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    x = np.arange(len(result.angles))
    for offset, kind in ((-0.2, EVRR), (0.2, FRR)):
        heights = [getattr(a, "evrr" if kind == EVRR else "frr").height for a in result.angles]
        ax.bar(x + offset, heights, width=0.4, color=COLORS[kind], label=kind)
    for i, a in enumerate(result.angles):
        if a.improvement_percent is not None:
            top = max(a.evrr.height, a.frr.height)
            ax.text(i, top * 1.02, f"{a.improvement_percent:+.0f} %", ha="center", fontsize=9)
    ax.set_xticks(x, [f"{flexion_deg(a.q2_0):.0f} deg" for a in result.angles])
    ax.set_xlabel("initial knee flexion")
    ax.set_ylabel("jump height H (m)")
    ax.set_title(f"Best designs per initial angle, study '{result.study.name}'")
    ax.legend()
    fig.savefig(path, dpi=90)
    return path


def _style(ax, title: str, ylabel: str) -> None:
    ax.set_title(title)
    ax.set_xlabel("knee flexion -q2 (deg)")
    ax.set_ylabel(ylabel)
    ax.invert_xaxis()  # extension runs left to right
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
