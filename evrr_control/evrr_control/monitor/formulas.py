"""Monitoring formulas of evrr_model.md §6 (ROS-free), for the monitor node and the analysis.

From the drive's Iq and the motor encoder:

    tau_m = K_T Iq,  tau_J = tau_m k(q2),  omega_J = omega_m / k(q2),
    P_J = tau_m omega_m (= tau_J omega_J),  v_CoM = J(q2) q2_dot,

and at take-off (§4, paper Eqs. 13 and 19)

    W = 1/2 M v_to^2 + M g y_CoM(q2_to),  H = W / (M g) - y_CoM,s.

omega_J: a *guarded division* omega_m / max(k, k_min), not a finite difference of the
inverse kinematic map. Inside the mechanism's travel k stays well away from zero (k = 1.28 at
the q2 = -0.05 rad hard stop of the platform), so the division is exact and has no delay,
while differencing q2(theta_m) at 1 kHz adds half a cycle of lag and turns encoder
quantisation into speed noise. The guard only acts when a reading lies outside the travel
(a homing error, a leg pressed straight): omega_J stays finite, never inf/NaN.

P_J is computed as tau_m * omega_m, which needs no division at all; it equals tau_J * omega_J
wherever the guard is inactive. Every function takes floats or numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..model.leg import Leg
from ..model.mechanism import Transmission, guarded_joint_speed
from ..model.motor import rad_s_to_rpm

Value = float | np.ndarray

# Smallest |k| the joint-speed division uses (motor rad per joint rad). Far below the platform's
# smallest in-travel ratio (1.28), so it never changes an in-travel result.
DEFAULT_MIN_RATIO = 0.5


def _as(x: ArrayLike) -> Value:
    return float(x) if np.ndim(x) == 0 else np.asarray(x, dtype=float)


def motor_torque(iq: ArrayLike, kt: float) -> Value:
    """tau_m = K_T * Iq [N m]."""
    return kt * _as(iq)


def joint_torque(tau_m: ArrayLike, k: ArrayLike) -> Value:
    """tau_J = tau_m * k(q2) [N m]."""
    return _as(tau_m) * _as(k)


def joint_speed(omega_m: ArrayLike, k: ArrayLike, min_ratio: float = DEFAULT_MIN_RATIO) -> Value:
    """omega_J = omega_m / k(q2) [rad/s], |k| floored at min_ratio (finite for finite input)."""
    if not min_ratio > 0.0:
        raise ValueError(f"min_ratio must be > 0, got {min_ratio!r}")
    return guarded_joint_speed(k, omega_m, min_ratio)


def joint_power(tau_m: ArrayLike, omega_m: ArrayLike) -> Value:
    """P_J = tau_m * omega_m [W]: the motor's mechanical output, equal to tau_J * omega_J."""
    return _as(tau_m) * _as(omega_m)


def com_velocity(jacobian: ArrayLike, q2_dot: ArrayLike) -> Value:
    """Vertical CoM velocity J(q2) * q2_dot [m/s] (stance: foot on the ground)."""
    return _as(jacobian) * _as(q2_dot)


def takeoff_energy(total_mass: float, g: float, com_height: float, com_speed: float) -> float:
    """W_takeoff = 1/2 M v^2 + M g y_CoM [J] (paper Eq. 13)."""
    return 0.5 * total_mass * com_speed * com_speed + total_mass * g * com_height


def jump_height(energy: float, total_mass: float, g: float, com_height_straight: float) -> float:
    """H = W / (M g) - y_CoM,s [m] (paper Eq. 19): CoM apex above the straight-leg CoM."""
    if not (total_mass > 0.0 and g > 0.0):
        raise ValueError(f"total_mass and g must be > 0, got M={total_mass!r}, g={g!r}")
    return energy / (total_mass * g) - com_height_straight


@dataclass(frozen=True, slots=True)
class KneeSample:
    """The joint quantities of one motor-state sample (SI units)."""

    stamp_ns: int
    q2: float  # rad
    omega_j: float  # rad/s
    tau_j: float  # N m
    power: float  # W
    com_velocity: float  # m/s
    motor_speed: float  # rad/s
    motor_torque: float  # N m
    iq: float  # A
    ratio: float  # k(q2)


class KneeMonitorModel:
    """The §6 formulas bound to one knee (transmission, leg, K_T): scalar and array forms."""

    def __init__(self, transmission: Transmission, leg: Leg, kt: float, g: float,
                 min_ratio: float = DEFAULT_MIN_RATIO) -> None:
        if not kt > 0.0:
            raise ValueError(f"kt must be > 0, got {kt!r}")
        if not g > 0.0:
            raise ValueError(f"g must be > 0, got {g!r}")
        if not min_ratio > 0.0:
            raise ValueError(f"min_ratio must be > 0, got {min_ratio!r}")
        self.transmission = transmission
        self.leg = leg
        self.kt = float(kt)
        self.g = float(g)
        self.min_ratio = float(min_ratio)
        self.total_mass = float(leg.total_mass)
        self.com_height_straight = float(leg.com_height_straight)

    def sample(self, stamp_ns: int, motor_angle: float, motor_speed: float,
               iq: float) -> KneeSample:
        """One motor state -> its joint quantities (the 1 kHz path: scalar math only)."""
        q2 = float(self.transmission.joint_angle(motor_angle))
        k = float(self.transmission.ratio(q2))
        tau_m = self.kt * iq
        omega_j = float(guarded_joint_speed(k, motor_speed, self.min_ratio))
        return KneeSample(
            stamp_ns=stamp_ns,
            q2=q2,
            omega_j=omega_j,
            tau_j=tau_m * k,
            power=tau_m * motor_speed,
            com_velocity=float(self.leg.com_jacobian(q2)) * omega_j,
            motor_speed=float(motor_speed),
            motor_torque=tau_m,
            iq=float(iq),
            ratio=k,
        )

    def series(self, motor_angle: ArrayLike, motor_speed: ArrayLike,
               iq: ArrayLike) -> dict[str, np.ndarray]:
        """Vectorised form for recorded data: arrays keyed like KneeSample's fields."""
        theta = np.asarray(motor_angle, dtype=float)
        omega_m = np.asarray(motor_speed, dtype=float)
        current = np.asarray(iq, dtype=float)
        q2 = np.asarray(self.transmission.joint_angle(theta), dtype=float)
        k = np.asarray(self.transmission.ratio(q2), dtype=float)
        tau_m = motor_torque(current, self.kt)
        omega_j = np.asarray(joint_speed(omega_m, k, self.min_ratio), dtype=float)
        return {
            "q2": q2,
            "omega_j": omega_j,
            "tau_j": np.asarray(joint_torque(tau_m, k), dtype=float),
            "power": np.asarray(joint_power(tau_m, omega_m), dtype=float),
            "com_velocity": np.asarray(com_velocity(self.leg.com_jacobian(q2), omega_j), float),
            "motor_speed": omega_m,
            "motor_torque": np.asarray(tau_m, dtype=float),
            "iq": current,
            "ratio": k,
        }

    def height_at_takeoff(self, q2: float, com_speed: float) -> float:
        """Predicted jump height H from the take-off state (q2, v_CoM) [m]."""
        y = float(self.leg.com_height(q2))
        w = takeoff_energy(self.total_mass, self.g, y, com_speed)
        return jump_height(w, self.total_mass, self.g, self.com_height_straight)


def rpm(omega: float) -> float:
    return float(rad_s_to_rpm(omega))


def is_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
