"""The cross-check: the same open-loop burst on the project's plant and on MuJoCo.

Targets (never widened): take-off time within 2 ms, take-off angle within 0.01 rad, CoM
velocity at take-off within 1 %, the paper's height H within 2 % (relative to the project's
plant).  Each engine's H uses its own mass, gravity and straight-leg CoM height.  Besides the
targets, an energy balance per engine (its energy() change against the drive's and the
friction's work) says which engine integrates badly when they disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..model.errors import ModelParameterError
from ..model.plant import PlatformPlant
from ..platform_params import Platform
from .burst import EnergyBalance, Takeoff, Trace, energy_balance, locate_takeoff, run_burst
from .plant import DEFAULT_INTEGRATOR, DEFAULT_SUBSTEPS, MujocoPlant

DEFAULT_Q2_0 = -2.27  # rad: the experiment's initial angle (130 deg of flexion)


@dataclass(frozen=True)
class Target:
    name: str
    limit: float
    unit: str
    relative: bool  # the difference relative to the plant's value

    def difference(self, plant: float, mujoco: float) -> float:
        d = mujoco - plant
        return d / plant if self.relative else d

    def met(self, plant: float, mujoco: float) -> bool:
        return abs(self.difference(plant, mujoco)) <= self.limit


TARGETS = (
    Target("takeoff_time", 0.002, "s", False),
    Target("takeoff_angle", 0.01, "rad", False),
    Target("com_velocity", 0.01, "relative", True),
    Target("height", 0.02, "relative", True),
)


@dataclass
class EngineRun:
    """One engine's burst and what follows from it."""

    name: str
    trace: Trace
    takeoff: Takeoff | None
    mass: float
    g: float
    y_com_straight: float
    balance: EnergyBalance | None

    @property
    def height(self) -> float:
        """The paper's H (m); NaN without a take-off."""
        if self.takeoff is None:
            return math.nan
        return self.takeoff.height(self.mass, self.g, self.y_com_straight)

    @property
    def apex_height(self) -> float:
        """The simulated CoM apex above its straight-leg height (friction in flight included;
        not H, which is computed at take-off)."""
        i = self.trace.apex_index
        return float(self.trace["y_com"][i]) - self.y_com_straight if i >= 0 else math.nan

    def values(self) -> dict[str, float]:
        to = self.takeoff
        nan = math.nan
        return {"takeoff_time": to.t if to else nan, "takeoff_angle": to.q2 if to else nan,
                "com_velocity": to.com_velocity if to else nan, "height": self.height}


@dataclass
class CrosscheckResult:
    q2_0: float
    dt: float
    plant: EngineRun
    mujoco: EngineRun
    substeps: int
    integrator: str

    def checks(self) -> list[tuple[Target, float, float, float, bool]]:
        """(target, plant value, MuJoCo value, difference, met) per target."""
        p, m = self.plant.values(), self.mujoco.values()
        out = []
        for target in TARGETS:
            a, b = p[target.name], m[target.name]
            ok = math.isfinite(a) and math.isfinite(b) and target.met(a, b)
            diff = target.difference(a, b) if math.isfinite(a) and math.isfinite(b) else math.nan
            out.append((target, a, b, diff, ok))
        return out

    @property
    def passed(self) -> bool:
        return all(c[-1] for c in self.checks())

    def failed_targets(self) -> list[str]:
        return [c[0].name for c in self.checks() if not c[-1]]


def check_start_angle(q2_0: float, platform: Platform) -> float:
    """q2_0 strictly inside the knee's range (between the hard stops)."""
    p = platform.plant_params
    if not (math.isfinite(q2_0) and p.q2_min < q2_0 < p.q2_max):
        raise ModelParameterError("q2_0", q2_0,
                                  f"inside the knee range ({p.q2_min:g}, {p.q2_max:g}) rad")
    return float(q2_0)


def _engine(name: str, plant: Any, platform: Platform, q2_0: float, mass: float,
            y_com_straight: float) -> EngineRun:
    trace = run_burst(plant, platform.motor, q2_0)
    takeoff = locate_takeoff(trace)
    p = platform.plant_params
    balance = None
    if takeoff is not None:
        balance = energy_balance(trace, platform.motor.kt, p.screw_efficiency, p.track_viscous,
                                 p.track_coulomb, p.coulomb_velocity_scale, takeoff.samples[0])
    return EngineRun(name, trace, takeoff, mass, p.g, y_com_straight, balance)


def crosscheck(platform: Platform, q2_0: float = DEFAULT_Q2_0, *, dt: float = 1e-3,
               substeps: int = DEFAULT_SUBSTEPS, integrator: str = DEFAULT_INTEGRATOR,
               mjcf: str | None = None, write_params: bool = True) -> CrosscheckResult:
    """Run the burst on both engines (MujocoUnavailableError without mujoco)."""
    q2_0 = check_start_angle(q2_0, platform)
    plant = PlatformPlant(platform.leg, platform.transmission, platform.motor,
                          platform.plant_params, dt, q2_0)
    mj = MujocoPlant.from_platform(platform, dt, q2_0, substeps=substeps,
                                   integrator=integrator, mjcf=mjcf, write_params=write_params)
    leg = platform.leg
    return CrosscheckResult(
        q2_0, dt,
        _engine("plant", plant, platform, q2_0, leg.total_mass, leg.com_height_straight),
        _engine("mujoco", mj, platform, q2_0, mj.total_mass, mj.com_height_straight),
        substeps, integrator)


def _engine_dict(run: EngineRun) -> dict[str, Any]:
    to = run.takeoff
    doc: dict[str, Any] = {
        "took_off": to is not None,
        "takeoff_time_s": to.t if to else None,
        "takeoff_angle_rad": to.q2 if to else None,
        "takeoff_knee_speed_rad_s": to.q2_dot if to else None,
        "takeoff_com_height_m": to.y_com if to else None,
        "com_velocity_m_s": to.com_velocity if to else None,
        "takeoff_energy_J": to.energy(run.mass, run.g) if to else None,
        "height_H_m": run.height if to else None,
        "apex_above_straight_m": run.apex_height if run.trace.apex_index >= 0 else None,
        "mass_kg": run.mass,
        "com_height_straight_m": run.y_com_straight,
        "samples": len(run.trace["t"]),
    }
    if run.balance is not None:
        b = run.balance
        doc["energy_balance_to_takeoff"] = {
            "energy_change_J": b.energy_change, "drive_work_J": b.drive_work,
            "friction_work_J": b.friction_work, "residual_J": b.residual,
            "relative_residual": b.relative_residual}
    return doc


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def result_to_dict(result: CrosscheckResult) -> dict[str, Any]:
    """The JSON document (no NaN: missing values are null)."""
    targets = {}
    for target, a, b, diff, ok in result.checks():
        targets[target.name] = {"plant": _finite(a), "mujoco": _finite(b),
                                "difference": _finite(diff), "limit": target.limit,
                                "unit": target.unit, "relative": target.relative, "pass": ok}
    return {
        "tool": "physics_crosscheck",
        "q2_0_rad": result.q2_0,
        "control_period_s": result.dt,
        "burst": "Iq = MotorModel.achievable_current(92 A, omega_m) each period, "
                 "tau_m = K_T Iq, until take-off; then zero torque to the apex",
        "height_definition": "H = W_takeoff / (M g) - y_CoM,straight (evrr_model.md §4, "
                             "§10 (a)), each engine with its own M, g, y_CoM,straight",
        "engines": {"plant": _engine_dict(result.plant), "mujoco": _engine_dict(result.mujoco)},
        "mujoco_numerics": {"substeps_per_period": result.substeps,
                            "timestep_s": result.dt / result.substeps,
                            "integrator": result.integrator},
        "targets": targets,
        "pass": result.passed,
    }
