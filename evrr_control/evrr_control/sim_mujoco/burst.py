"""The open-loop burst both engines run, and where its take-off is.

The burst (evrr_model.md §7, phase 2, without the positioning): from rest at q2_0 with the foot
on the ground, every control period the drive reaches Iq = MotorModel.achievable_current(92 A,
omega_m) at the current motor speed and the plant holds tau_m = K_T Iq over the period; from
the first period that starts in flight, zero torque (ballistic) until the CoM's apex.

Take-off is located between the 1 kHz samples, the same way for both engines: the ground force
of the last stance samples extrapolated to zero (a quadratic through the last three), the
state at that instant interpolated (q2: cubic Hermite with q2_dot; velocities and the CoM
height: a quadratic through the samples around it; accelerations are continuous at take-off,
since the ground force reaches zero continuously).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..model.motor import MotorModel
from ..model.plant import PlantState

BURST_CURRENT = 92.0  # A: the paper's peak Iq, commanded open loop
FIELDS = ("t", "q2", "q2_dot", "theta_m", "y_com", "y_com_dot", "hip_height", "foot_height",
          "ground_force", "joint_torque", "iq", "energy")


class Plant(Protocol):
    """What the burst needs: PlatformPlant and MujocoPlant both have it."""

    dt: float

    def reset(self, q2: float, q2_dot: float = 0.0, foot_height: float = 0.0,
              foot_velocity: float = 0.0, t: float = 0.0) -> PlantState: ...

    def step(self, motor_torque: float) -> PlantState: ...

    def energy(self) -> float: ...


@dataclass
class Trace:
    """One burst, sampled every control period (SI)."""

    columns: dict[str, np.ndarray]
    takeoff_index: int  # first flight sample (-1: no take-off)
    apex_index: int  # sample of the highest CoM in flight (-1: none)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def joint_power(self) -> np.ndarray:
        return self.columns["joint_torque"] * self.columns["q2_dot"]

    @property
    def hip_speed(self) -> np.ndarray:
        return np.gradient(self.columns["hip_height"], self.columns["t"])


@dataclass(frozen=True)
class Takeoff:
    """The take-off instant and state, interpolated between samples."""

    t: float
    q2: float
    q2_dot: float
    y_com: float
    com_velocity: float
    samples: tuple[int, int] = field(default=(-1, -1))  # (last stance, first flight)

    def energy(self, mass: float, g: float) -> float:
        """W_takeoff = 1/2 M v^2 + M g y_CoM (paper Eq. 13)."""
        return 0.5 * mass * self.com_velocity**2 + mass * g * self.y_com

    def height(self, mass: float, g: float, y_com_straight: float) -> float:
        """The paper's H = W_takeoff / (M g) - y_CoM,s (§4, §10 (a))."""
        return self.energy(mass, g) / (mass * g) - y_com_straight


def run_burst(plant: Plant, motor: MotorModel, q2_0: float, *,
              iq_command: float = BURST_CURRENT, t_burst_max: float = 0.5,
              t_flight_max: float = 1.0) -> Trace:
    """The burst from rest at q2_0, then ballistic flight to the apex (or touchdown)."""
    state = plant.reset(q2_0)
    rows = [_row(state, 0.0, plant.energy())]
    takeoff = apex = -1
    steps_burst = math.ceil(t_burst_max / plant.dt)
    steps_flight = math.ceil(t_flight_max / plant.dt)
    for i in range(1, steps_burst + steps_flight + 1):
        burst = takeoff < 0 and state.in_contact
        iq = motor.achievable_current(iq_command, state.omega_m) if burst else 0.0
        state = plant.step(motor.kt * iq)
        rows.append(_row(state, iq, plant.energy()))
        if takeoff < 0:
            if not state.in_contact:
                takeoff = i
            elif i >= steps_burst:
                break  # no take-off: the burst failed
        elif state.in_contact or state.y_com_dot <= 0.0:
            apex = i if not state.in_contact else i - 1
            break
    cols = {name: np.array([r[k] for r in rows]) for k, name in enumerate(FIELDS)}
    return Trace(cols, takeoff, apex)


def _row(s: PlantState, iq: float, energy: float) -> tuple[float, ...]:
    return (s.t, s.q2, s.q2_dot, s.theta_m, s.y_com, s.y_com_dot, s.hip_height, s.foot_height,
            s.ground_force, s.joint_torque, iq, energy)


def locate_takeoff(trace: Trace) -> Takeoff | None:
    """The take-off between the last stance sample and the first flight sample."""
    j = trace.takeoff_index
    if j < 2:
        return None
    t, f = trace["t"], trace["ground_force"]
    n = j - 1  # last stance sample
    dt = t[j] - t[n]
    lo = max(0, n - 2)
    s = _zero_crossing(t[lo:n + 1] - t[n], f[lo:n + 1], dt)
    t_to = t[n] + s
    # Hermite for q2 on [n, j]; quadratics through (n-1, n, j) for the rest.
    u = s / dt
    h00, h10, h01, h11 = (2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2,
                          u**3 - u**2)
    q2, qd = trace["q2"], trace["q2_dot"]
    q2_to = h00 * q2[n] + h10 * dt * qd[n] + h01 * q2[j] + h11 * dt * qd[j]
    idx = [max(0, n - 1), n, j]

    def quad(name: str) -> float:
        y = trace[name][idx]
        x = t[idx] - t[n]
        if len(set(idx)) < 3:
            return float(np.interp(s, x[1:], y[1:]))
        return float(np.polyval(np.polyfit(x, y, 2), s))

    return Takeoff(float(t_to), float(q2_to), quad("q2_dot"), quad("y_com"),
                   quad("y_com_dot"), (n, j))


def _zero_crossing(x: np.ndarray, f: np.ndarray, span: float) -> float:
    """Where the ground force of the last stance samples (x <= 0) reaches zero in (0, span]:
    a quadratic through the last three (linear through two), clamped to the interval."""
    if len(x) >= 3:
        a, b, c = np.polyfit(x, f, 2)
        roots = [r.real for r in np.roots([a, b, c]) if abs(r.imag) < 1e-12]
        inside = [r for r in roots if 0.0 <= r <= span]
        if inside:
            return float(min(inside))
    if len(x) >= 2 and f[-2] != f[-1]:
        r = f[-1] * (x[-1] - x[-2]) / (f[-2] - f[-1])
        return float(min(max(r, 0.0), span))
    return 0.0


@dataclass(frozen=True)
class EnergyBalance:
    """Energy bookkeeping of a trace from its start to one sample (J): the change of the
    engine's own energy() against the drive's work and the rail friction's."""

    energy_change: float
    drive_work: float
    friction_work: float

    @property
    def residual(self) -> float:
        """What the integration created (> 0) or lost (< 0): dE - W_drive - W_friction."""
        return self.energy_change - self.drive_work - self.friction_work

    @property
    def relative_residual(self) -> float:
        return self.residual / self.drive_work if self.drive_work else 0.0


def energy_balance(trace: Trace, kt: float, eta: float, viscous: float, coulomb: float,
                   v_eps: float, upto: int) -> EnergyBalance:
    """Drive work: per period the held tau_m times the motor's turn, times eta when driving
    (1/eta back-driven): exact for a held torque.  Friction: the plant's formula on the hip
    speed (central differences of the hip height), trapezoidal."""
    theta = trace["theta_m"][:upto + 1]
    tau = kt * trace["iq"][1:upto + 1]  # the torque held over the period ending at sample i
    turn = np.diff(theta)
    drive = float(np.sum(tau * turn * np.where(tau * turn >= 0.0, eta, 1.0 / eta)))
    v = trace.hip_speed[:upto + 1]
    power = -(viscous * v + coulomb * v / (np.abs(v) + v_eps)) * v
    t = trace["t"][:upto + 1]
    friction = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))
    return EnergyBalance(float(trace["energy"][upto] - trace["energy"][0]), drive, friction)
