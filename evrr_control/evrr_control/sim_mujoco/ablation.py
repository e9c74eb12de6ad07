"""The ablation: from the shipped model toward the paper's assumptions, one change at a time.

Each row adds one change to the row above (cumulative) and gives the paper's H (evrr_model.md
§4, §10 (a)) of the same burst on both engines (the project's plant and MuJoCo, each taking
off where its ground force reaches zero) and, in the last columns, the paper's simplified
model (evrr_control.model.takeoff.simulate_jump: the whole mass moving with the CoM, no link
or rotor inertia, no screw loss, no friction, take-off forced at the straight leg) with that
row's motor:

1. the shipped model (config/platform_1dof.yaml);
2. screw efficiency 1;
3. no rail friction;
4. the motor envelope's power and speed limits x 1.2 (p_peak, omega_high_loss,
   omega_no_load; peak torque unchanged);
5. the same x 1.5 (instead of x 1.2);
6. the current loop without the back-EMF limit: the x 1.5 envelope's constant torque and
   constant power only (a datasheet-style table out to 4 x its no-load speed).

Take-off forced at the straight leg is the simplified model's rule, its column in every row.
On the engines it has no equivalent that keeps its meaning: a leg with inertia cannot keep
pushing up to the straight leg (§10), and holding its foot down until then (the ground
pulling) ends with the CoM nearly at rest, since y_CoM_dot = J q2_dot and J(0) = 0: the
CoM's motion has gone into the links' and the rotor's rotation.  That held-foot run is
reported below the table (forced_height; on the project's plant a held-foot variant of its
stance integration, on MuJoCo a joint equality holding the rail), with row 3's settings.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..model.motor import MotorModel
from ..model.params import MotorParams
from ..model.plant import PlatformPlant
from ..model.takeoff import DEFAULT_TAKEOFF_ANGLE, simulate_jump
from ..platform_params import Platform
from .burst import BURST_CURRENT, Plant, locate_takeoff, run_burst
from .crosscheck import DEFAULT_Q2_0, check_start_angle
from .plant import DEFAULT_SUBSTEPS, MujocoPlant

TABLE_POINTS = 400  # the no-back-EMF envelope table: constant torque, then p / omega
TABLE_END = 4.0  # x the no-load speed


@dataclass(frozen=True)
class Variant:
    name: str
    platform: Platform


@dataclass(frozen=True)
class Row:
    variant: Variant
    plant_height: float
    mujoco_height: float
    simplified_height: float


@dataclass(frozen=True)
class Ablation:
    q2_0: float
    rows: list[Row]
    held_foot: tuple[float, float]  # H (plant, MuJoCo), foot held to the straight leg, row 3


class HeldFootPlant(PlatformPlant):
    """The project's plant with the foot held on the ground: its stance integration (RK4 of
    the constrained ODE, the same right-hand side) at every substep, never taking off, so
    the ground force may turn negative (reported as the plant reports it: clipped at 0)."""

    def _substeps(self, h: float, tau_m: float, n: int) -> int:
        return n  # every substep through _advance

    def _advance(self, h: float, tau_m: float, depth: int = 0) -> None:
        a1 = self._accel(self._q, self._qd, 0.0, tau_m, False)[0]
        self._q, self._qd = self._rk4_stance(self._q, self._qd, h, tau_m, a1)
        self._k1 = None


def _scaled_motor(p: MotorParams, factor: float) -> MotorParams:
    return dataclasses.replace(p, p_peak=p.p_peak * factor,
                               omega_high_loss=p.omega_high_loss * factor,
                               omega_no_load=p.omega_no_load * factor)


def _without_back_emf(p: MotorParams) -> MotorParams:
    """The envelope with the voltage (back-EMF) limit removed, as a table: tau_peak up to
    omega_break, then p_peak / omega."""
    w_b = p.omega_break
    speeds = np.concatenate(([0.0], np.geomspace(w_b, TABLE_END * p.omega_no_load,
                                                 TABLE_POINTS)))
    torques = np.minimum(p.tau_peak, p.p_peak / np.maximum(speeds, w_b))
    return dataclasses.replace(p, envelope_speeds=tuple(float(w) for w in speeds),
                               envelope_torques=tuple(float(t) for t in torques))


def _with_motor(pf: Platform, params: MotorParams) -> Platform:
    return dataclasses.replace(pf, motor=MotorModel(params), motor_params=params)


def variants(platform: Platform) -> list[Variant]:
    """The cumulative chain of the module's docstring."""
    out = [Variant("shipped model", platform)]
    pf = dataclasses.replace(platform, plant_params=dataclasses.replace(
        platform.plant_params, screw_efficiency=1.0))
    out.append(Variant("+ screw efficiency 1", pf))
    pf = dataclasses.replace(pf, plant_params=dataclasses.replace(
        pf.plant_params, track_viscous=0.0, track_coulomb=0.0))
    out.append(Variant("+ no rail friction", pf))
    base = pf.motor_params
    out.append(Variant("+ envelope power/speed limits x1.2",
                       _with_motor(pf, _scaled_motor(base, 1.2))))
    x15 = _scaled_motor(base, 1.5)
    out.append(Variant("+ envelope power/speed limits x1.5 (instead of x1.2)",
                       _with_motor(pf, x15)))
    out.append(Variant("+ current loop without the back-EMF limit",
                       _with_motor(pf, _without_back_emf(x15))))
    return out


def forced_height(plant: Plant, motor: MotorModel, q2_0: float, mass: float, g: float,
                  y_com_straight: float, q2_takeoff: float = DEFAULT_TAKEOFF_ANGLE,
                  t_max: float = 1.0) -> float:
    """H with the foot held down until q2 reaches q2_takeoff (NaN if it never does): the
    state interpolated linearly in q2 between the samples around it."""
    prev = plant.reset(q2_0)
    for _ in range(math.ceil(t_max / plant.dt)):
        iq = motor.achievable_current(BURST_CURRENT, prev.omega_m)
        s = plant.step(motor.kt * iq)
        if s.q2 >= q2_takeoff:
            u = (q2_takeoff - prev.q2) / (s.q2 - prev.q2)
            v = prev.y_com_dot + u * (s.y_com_dot - prev.y_com_dot)
            y = prev.y_com + u * (s.y_com - prev.y_com)
            return (0.5 * mass * v * v + mass * g * y) / (mass * g) - y_com_straight
        prev = s
    return math.nan


def _free_height(plant: Plant, motor: MotorModel, q2_0: float, mass: float, g: float,
                 y_com_straight: float) -> float:
    takeoff = locate_takeoff(run_burst(plant, motor, q2_0))
    return takeoff.height(mass, g, y_com_straight) if takeoff is not None else math.nan


def _engines(pf: Platform, q2_0: float, substeps: int, held: bool
             ) -> tuple[float, float]:
    """H on the project's plant and on MuJoCo (held: the foot held to the straight leg)."""
    g = pf.plant_params.g
    plant_cls = HeldFootPlant if held else PlatformPlant
    plant = plant_cls(pf.leg, pf.transmission, pf.motor, pf.plant_params, 1e-3, q2_0)
    mj = MujocoPlant.from_platform(pf, 1e-3, q2_0, substeps=substeps, hold_foot=held)
    height = forced_height if held else _free_height
    return (height(plant, pf.motor, q2_0, pf.leg.total_mass, g, pf.leg.com_height_straight),
            height(mj, pf.motor, q2_0, mj.total_mass, g, mj.com_height_straight))


def evaluate(variant: Variant, q2_0: float, substeps: int = DEFAULT_SUBSTEPS) -> Row:
    pf = variant.platform
    h_plant, h_mj = _engines(pf, q2_0, substeps, held=False)
    simple = simulate_jump(pf.transmission, pf.leg, pf.motor, q2_0, g=pf.plant_params.g)
    return Row(variant, h_plant, h_mj, simple.height if simple.can_jump else math.nan)


def ablation(platform: Platform, q2_0: float = DEFAULT_Q2_0,
             substeps: int = DEFAULT_SUBSTEPS) -> Ablation:
    q2_0 = check_start_angle(q2_0, platform)
    chain = variants(platform)
    rows = [evaluate(v, q2_0, substeps) for v in chain]
    return Ablation(q2_0, rows, _engines(chain[2].platform, q2_0, substeps, held=True))


def format_markdown(result: Ablation) -> str:
    rows = result.rows
    base = rows[0].plant_height

    def m(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{x:.4f}"

    def pct(x: float, ref: float = base) -> str:
        if not (math.isfinite(x) and ref):
            return "n/a"
        v = round(100.0 * (x / ref - 1.0), 1)
        return f"{v if v else 0.0:+.1f} %"  # no "-0.0 %"

    lines = [
        "Paper's H (m; W_takeoff / (M g) - y_CoM,straight, the CoM's apex above its "
        "straight-leg height) of the open-loop burst (Iq = 92 A within the motor's envelope) "
        f"from q2_0 = {result.q2_0:.4f} rad.  Each row adds one change to the row above; the "
        "engines take off where their ground force reaches zero, the simplified model at the "
        "straight leg.",
        "",
        "| # | change | H plant (m) | H MuJoCo (m) | MuJoCo vs plant | plant vs shipped | "
        "H simplified model (m) | simplified vs shipped plant |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(rows, 1):
        lines.append(
            f"| {i} | {r.variant.name} | {m(r.plant_height)} | {m(r.mujoco_height)} | "
            f"{pct(r.mujoco_height, r.plant_height)} | {pct(r.plant_height)} | "
            f"{m(r.simplified_height)} | {pct(r.simplified_height)} |")
    hp, hm = result.held_foot
    lines += [
        "",
        "Simplified model: evrr_control.model.takeoff (the paper's optimisation model: the "
        "whole mass moving with the CoM, no link or rotor inertia, no screw loss or friction, "
        f"take-off at q2 = {DEFAULT_TAKEOFF_ANGLE} rad), with each row's motor.",
        "",
        f"Take-off forced at the straight leg on the engines (row 3's settings, the foot held "
        f"on the ground, which may pull, until q2 = {DEFAULT_TAKEOFF_ANGLE} rad): H plant "
        f"{m(hp)} m, MuJoCo {m(hm)} m.  With its foot held, a leg with inertia arrives at "
        "the straight leg with the CoM nearly at rest (y_CoM_dot = J q2_dot, J(0) = 0): the "
        "simplified model's straight-leg take-off presumes a massless leg.",
    ]
    return "\n".join(lines) + "\n"
