"""Motor-side measurements -> knee quantities for the controller (scalar, cheap, never NaN).

q2 comes from the transmission's inverse map (motor angle -> stroke -> crank angle -> q2; the
map clips to the mechanism's range, so any finite motor angle gives a finite q2 in [-pi, 0]).
k(q2) -> 0 as the leg straightens (and at full flexion), so every division by k uses
k_eff = max(k(q2), k_min): omega_J = omega_m / k_eff and Iq = tau_J / (k_eff K_T). Below k_min
(|q2| < ~0.02 rad with the platform's screw and k_min = 0.5) this under-reads the joint speed and
under-commands the torque, which is the safe direction for damping and for the hard stop.
"""

from __future__ import annotations

from ..model.leg import Leg
from ..model.mechanism import Transmission


class KneeKinematics:
    def __init__(self, transmission: Transmission, leg: Leg, kt: float, g: float,
                 k_min: float) -> None:
        if kt <= 0.0:
            raise ValueError(f"kt must be > 0 N m/A, got {kt}")
        if k_min <= 0.0:
            raise ValueError(f"k_min must be > 0, got {k_min}")
        self._joint_angle = transmission.joint_angle
        self._ratio = transmission.ratio
        self._jacobian = leg.com_jacobian
        self._inv_kt = 1.0 / kt
        self._mg = leg.total_mass * g
        self.k_min = k_min

    def measure(self, motor_angle: float, motor_speed: float) -> tuple[float, float, float]:
        """(q2 [rad], k_eff, omega_J [rad/s]) from the motor angle and speed."""
        q2 = float(self._joint_angle(motor_angle))
        k = float(self._ratio(q2))
        k_eff = k if k > self.k_min else self.k_min
        return q2, k_eff, motor_speed / k_eff

    def load_torque(self, q2: float) -> float:
        """Static joint torque that holds the load in stance: tau_J = M g J(q2) = M g / lambda."""
        try:
            return self._mg * float(self._jacobian(q2))
        except ZeroDivisionError:  # q2 = -pi: hip on the ankle, the leg model is singular
            return 0.0

    def current_for_torque(self, tau_j: float, k_eff: float) -> float:
        """Iq = tau_J / (k K_T) (ideal transmission; the PD absorbs the screw's losses)."""
        return tau_j * self._inv_kt / k_eff
