"""Knee transmissions: the EVRR-K ball screw on a crank and the fixed-ratio FRR-K (§3).

k(q2) = d theta_m / d q2 (motor rad per joint rad).  Every method takes a scalar (returns a
float, computed with ``math`` so the 1 kHz plant stays cheap) or a numpy array (vectorized).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .errors import ModelParameterError
from .params import BallScrewParams, FixedRatioParams, _real

TWO_PI = 2.0 * math.pi

Value = float | np.ndarray


def is_scalar(x: object) -> bool:
    """True for Python/numpy real scalars and 0-d arrays (they take the math fast path)."""
    if isinstance(x, int | float):
        return True
    return isinstance(x, np.ndarray | np.generic) and np.ndim(x) == 0


class PeakRatio(tuple):
    """(k_max, q2_at_peak); callable so both ``.peak_ratio`` and ``.peak_ratio()`` work."""

    __slots__ = ()

    def __call__(self) -> PeakRatio:
        return self


@dataclass(frozen=True)
class Homing:
    """Motor angle reading ``motor_angle_ref`` (rad) taken at the known joint angle ``q2_ref``."""

    motor_angle_ref: float = 0.0
    q2_ref: float = 0.0

    def __post_init__(self) -> None:
        _real("motor_angle_ref", self.motor_angle_ref)
        q = _real("q2_ref", self.q2_ref)
        if not -math.pi <= q <= 0.0:
            raise ModelParameterError("q2_ref", self.q2_ref, "in [-3.14159, 0]")


@runtime_checkable
class Transmission(Protocol):
    """What the model needs from a knee transmission."""

    def ratio(self, q2: ArrayLike) -> Value:
        """k(q2) = d theta_m / d q2 (> 0 in the working range)."""
        ...

    def ratio_derivative(self, q2: ArrayLike) -> Value:
        """dk/dq2."""
        ...

    def motor_angle(self, q2: ArrayLike) -> Value:
        """Motor angle theta_m at joint angle q2, homing applied."""
        ...

    def joint_angle(self, theta_m: ArrayLike) -> Value:
        """Inverse map: motor angle -> q2."""
        ...


class BallScrewCrank:
    """Ball-screw linear actuator on a crank: L^2 = (S0+r)^2 + r^2 - 2 r (S0+r) cos(theta),
    theta = q2 + pi - delta_theta, and the motor turns 2 pi per lead Q of stroke."""

    def __init__(self, params: BallScrewParams, homing: Homing | None = None) -> None:
        self.params = params
        self.homing = homing if homing is not None else Homing()
        r, s0, lead = params.r, params.S0, params.Q
        self._A = (s0 + r) ** 2 + r**2  # L^2 = A - B cos(theta)
        self._B = 2.0 * r * (s0 + r)
        self._c = TWO_PI / lead  # motor rad per metre of stroke
        self._delta = params.delta_theta
        self._stroke_ref = float(self.stroke(self.homing.q2_ref))

    # -- geometry -------------------------------------------------------------------------
    def crank_angle(self, q2: ArrayLike) -> Value:
        if is_scalar(q2):
            return float(q2) + math.pi - self._delta
        return np.asarray(q2, dtype=float) + math.pi - self._delta

    def stroke(self, q2: ArrayLike) -> Value:
        """Actuator length L(q2), m."""
        if is_scalar(q2):
            th = float(q2) + math.pi - self._delta
            return math.sqrt(self._A - self._B * math.cos(th))
        th = np.asarray(q2, dtype=float) + math.pi - self._delta
        return np.sqrt(self._A - self._B * np.cos(th))

    def stroke_derivative(self, q2: ArrayLike) -> Value:
        """dL/dq2 = dL/dtheta = B sin(theta) / (2 L), m/rad."""
        if is_scalar(q2):
            th = float(q2) + math.pi - self._delta
            return 0.5 * self._B * math.sin(th) / math.sqrt(self._A - self._B * math.cos(th))
        th = np.asarray(q2, dtype=float) + math.pi - self._delta
        return 0.5 * self._B * np.sin(th) / np.sqrt(self._A - self._B * np.cos(th))

    def q2_from_stroke(self, L: ArrayLike) -> Value:
        """Law of cosines: cos(theta) = (A - L^2) / B, theta in [0, pi].

        A stroke outside the geometric range [S0, S0 + 2 r] is clipped to the nearest end.
        """
        if is_scalar(L):
            c = (self._A - float(L) ** 2) / self._B
            c = -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)
            return math.acos(c) - math.pi + self._delta
        c = np.clip((self._A - np.asarray(L, dtype=float) ** 2) / self._B, -1.0, 1.0)
        return np.arccos(c) - math.pi + self._delta

    @property
    def peak_ratio(self) -> PeakRatio:
        """(k_max, q2 at the peak): k_max = 2 pi r / Q where cos(theta*) = r / (S0 + r).

        A property; ``peak_ratio()`` returns the same tuple, for callers that expect a method.
        """
        r, s0 = self.params.r, self.params.S0
        theta_star = math.acos(r / (s0 + r))
        return PeakRatio((self._c * r, theta_star - math.pi + self._delta))

    # -- Transmission protocol --------------------------------------------------------------
    def ratio(self, q2: ArrayLike) -> Value:
        """k = (2 pi / Q) dL/dtheta."""
        if is_scalar(q2):
            th = float(q2) + math.pi - self._delta
            return self._c * 0.5 * self._B * math.sin(th) / math.sqrt(
                self._A - self._B * math.cos(th))
        th = np.asarray(q2, dtype=float) + math.pi - self._delta
        return self._c * 0.5 * self._B * np.sin(th) / np.sqrt(self._A - self._B * np.cos(th))

    def ratio_derivative(self, q2: ArrayLike) -> Value:
        """dk/dq2 = c (B/2) [cos(theta)/L - B sin(theta)^2 / (2 L^3)]."""
        if is_scalar(q2):
            th = float(q2) + math.pi - self._delta
            s, co = math.sin(th), math.cos(th)
            L = math.sqrt(self._A - self._B * co)
            return self._c * 0.5 * self._B * (co / L - 0.5 * self._B * s * s / (L * L * L))
        th = np.asarray(q2, dtype=float) + math.pi - self._delta
        s, co = np.sin(th), np.cos(th)
        L = np.sqrt(self._A - self._B * co)
        return self._c * 0.5 * self._B * (co / L - 0.5 * self._B * s * s / L**3)

    @property
    def stroke_law(self) -> tuple[float, float, float, float]:
        """(A, B, c, delta_theta): L^2 = A - B cos(q2 + pi - delta_theta), k = c dL/dq2 with
        c = 2 pi / Q.  The plant inlines k and k' from these in its 1 kHz right-hand side."""
        return self._A, self._B, self._c, self._delta

    def ratio_and_derivative(self, q2: float) -> tuple[float, float]:
        """Scalar (k, dk/dq2) in one pass (used by the plant's inner loop)."""
        th = q2 + math.pi - self._delta
        s, co = math.sin(th), math.cos(th)
        L = math.sqrt(self._A - self._B * co)
        hb = 0.5 * self._B
        return self._c * hb * s / L, self._c * hb * (co / L - hb * s * s / (L * L * L))

    def motor_angle(self, q2: ArrayLike) -> Value:
        """theta_m = (2 pi / Q) (L(q2) - L(q2_ref)) + motor_angle_ref."""
        L = self.stroke(q2)
        return self._c * (L - self._stroke_ref) + self.homing.motor_angle_ref

    def joint_angle(self, theta_m: ArrayLike) -> Value:
        """Motor angle -> stroke -> theta -> q2 (clipped to the mechanism's range)."""
        if is_scalar(theta_m):
            L = (float(theta_m) - self.homing.motor_angle_ref) / self._c + self._stroke_ref
        else:
            L = (np.asarray(theta_m, dtype=float) - self.homing.motor_angle_ref) / self._c \
                + self._stroke_ref
        return self.q2_from_stroke(L)

    def joint_speed(self, q2: ArrayLike, omega_m: ArrayLike, k_min: float = 1e-3) -> Value:
        """omega_J = omega_m / k(q2), guarded: |k| is floored at k_min so a straight leg
        (k -> 0) gives a large finite number instead of inf/NaN."""
        return guarded_joint_speed(self.ratio(q2), omega_m, k_min)

    def __repr__(self) -> str:
        return f"BallScrewCrank({self.params!r}, {self.homing!r})"


class FixedRatio:
    """FRR-K: the degenerate mechanism with k(q2) = constant."""

    def __init__(self, params: FixedRatioParams, homing: Homing | None = None) -> None:
        self.params = params
        self.homing = homing if homing is not None else Homing()
        self.k = float(params.k)

    def ratio(self, q2: ArrayLike) -> Value:
        if is_scalar(q2):
            return self.k
        return np.full(np.shape(q2), self.k)

    def ratio_derivative(self, q2: ArrayLike) -> Value:
        if is_scalar(q2):
            return 0.0
        return np.zeros(np.shape(q2))

    def ratio_and_derivative(self, q2: float) -> tuple[float, float]:
        return self.k, 0.0

    def motor_angle(self, q2: ArrayLike) -> Value:
        q = float(q2) if is_scalar(q2) else np.asarray(q2, dtype=float)
        return self.k * (q - self.homing.q2_ref) + self.homing.motor_angle_ref

    def joint_angle(self, theta_m: ArrayLike) -> Value:
        th = float(theta_m) if is_scalar(theta_m) else np.asarray(theta_m, dtype=float)
        return (th - self.homing.motor_angle_ref) / self.k + self.homing.q2_ref

    def joint_speed(self, q2: ArrayLike, omega_m: ArrayLike, k_min: float = 1e-3) -> Value:
        return guarded_joint_speed(self.ratio(q2), omega_m, k_min)

    def __repr__(self) -> str:
        return f"FixedRatio({self.params!r}, {self.homing!r})"


def ratio_function(transmission: Transmission) -> Callable[[float], tuple[float, float]]:
    """q2 -> (k, dk/dq2) as floats: the transmission's fused scalar form when it has one (a
    plant calls it every substep), else its two vectorised methods."""
    fast = getattr(transmission, "ratio_and_derivative", None)
    if fast is not None:
        return fast
    return lambda q: (float(transmission.ratio(q)), float(transmission.ratio_derivative(q)))


def guarded_joint_speed(k: ArrayLike, omega_m: ArrayLike, k_min: float = 1e-3) -> Value:
    """omega_m / k with |k| floored at k_min (sign kept), never inf/NaN for finite input."""
    if is_scalar(k) and is_scalar(omega_m):
        kf = float(k)
        den = kf if abs(kf) >= k_min else (k_min if kf >= 0.0 else -k_min)
        return float(omega_m) / den
    k_arr = np.asarray(k, dtype=float)
    den = np.where(np.abs(k_arr) >= k_min, k_arr, np.where(k_arr >= 0.0, k_min, -k_min))
    return np.asarray(omega_m, dtype=float) / den


def make_transmission(params: BallScrewParams | FixedRatioParams,
                      homing: Homing | None = None) -> Transmission:
    """The transmission for a parameter set (ball screw or fixed ratio)."""
    if isinstance(params, BallScrewParams):
        return BallScrewCrank(params, homing)
    if isinstance(params, FixedRatioParams):
        return FixedRatio(params, homing)
    raise ModelParameterError("transmission params", type(params).__name__,
                              "BallScrewParams or FixedRatioParams")
