"""Knee motor: torque envelope and the electrical view the simulated drive uses (§5).

The envelope is the drive's current limit seen through three limits, each a function of |omega|:

    current limit:   iq <= iq_peak                                 (constant torque)
    power limit:     iq <= p_peak / (kt |omega|)                   (constant power)
    voltage limit:   iq <= (V_bus - ke |omega|) / R                (back-EMF headroom)

with ke = V_bus / omega_no_load (no current left at no-load speed) and, by default, the effective
R chosen so that the voltage limit meets the power limit at omega_high_loss.  So the envelope is
constant torque to omega_break = p_peak/tau_peak, constant power to omega_high_loss and a linear
decline to zero at omega_no_load.  A tabulated datasheet envelope replaces the three limits when
given (MotorParams.envelope_speeds / envelope_torques).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .errors import ModelParameterError
from .mechanism import Value, is_scalar
from .params import MotorParams


class MotorModel:
    """Envelope tau_max(omega_m), current limits and the drive's electrical helpers."""

    def __init__(self, params: MotorParams) -> None:
        self.params = params
        self.kt = params.kt
        self.iq_peak = float(params.iq_peak)
        self.tau_peak = float(params.tau_peak)
        self.p_peak = float(params.p_peak)
        self.omega_break = params.omega_break
        self.omega_high_loss = float(params.omega_high_loss)
        self.omega_no_load = float(params.omega_no_load)
        self.rotor_inertia = float(params.rotor_inertia)
        self.bus_voltage = float(params.bus_voltage)
        self.back_emf_constant = self.bus_voltage / self.omega_no_load  # V s/rad (effective)
        if params.phase_resistance is None:
            i_knee = self.p_peak / (self.kt * self.omega_high_loss)
            headroom = self.bus_voltage - self.back_emf_constant * self.omega_high_loss
            self.phase_resistance = headroom / i_knee
        else:
            self.phase_resistance = float(params.phase_resistance)
        self._table: tuple[np.ndarray, np.ndarray] | None = None
        if params.envelope_speeds is not None and params.envelope_torques is not None:
            self._table = (np.asarray(params.envelope_speeds, dtype=float),
                           np.asarray(params.envelope_torques, dtype=float))
        self.validate_envelope()

    # -- current view -----------------------------------------------------------------------
    def max_current(self, omega_m: ArrayLike) -> Value:
        """Largest |Iq| (A) the drive can push at motor speed omega_m (symmetric in omega)."""
        if self._table is not None:
            return self.max_torque(omega_m) / self.kt
        if is_scalar(omega_m):
            w = abs(float(omega_m))
            if w >= self.omega_no_load:
                return 0.0
            i = self.iq_peak
            if w > 0.0:
                i_power = self.p_peak / (self.kt * w)
                if i_power < i:
                    i = i_power
            i_volt = (self.bus_voltage - self.back_emf_constant * w) / self.phase_resistance
            return i_volt if i_volt < i else i
        w = np.abs(np.asarray(omega_m, dtype=float))
        with np.errstate(divide="ignore"):
            i_power = np.where(w > 0.0, self.p_peak / (self.kt * np.where(w > 0.0, w, 1.0)),
                               np.inf)
        i_volt = (self.bus_voltage - self.back_emf_constant * w) / self.phase_resistance
        i = np.minimum(np.minimum(i_power, i_volt), self.iq_peak)
        return np.where(w >= self.omega_no_load, 0.0, np.maximum(i, 0.0))

    def max_torque(self, omega_m: ArrayLike) -> Value:
        """Envelope tau_max(omega_m), N m; symmetric in omega, 0 at and beyond no-load."""
        if self._table is not None:
            speeds, torques = self._table
            if is_scalar(omega_m):
                return float(np.interp(abs(float(omega_m)), speeds, torques, right=0.0))
            return np.interp(np.abs(np.asarray(omega_m, dtype=float)), speeds, torques,
                             right=0.0)
        return self.kt * self.max_current(omega_m)

    def achievable_current(self, iq_command: float, omega_m: float) -> float:
        """Iq the current loop reaches: the command clipped to +-max_current(omega_m)."""
        limit = self.max_current(omega_m)
        if iq_command > limit:
            return float(limit)
        if iq_command < -limit:
            return float(-limit)
        return float(iq_command)

    def torque_from_current(self, iq: ArrayLike) -> Value:
        return self.kt * (float(iq) if is_scalar(iq) else np.asarray(iq, dtype=float))

    def current_from_torque(self, tau: ArrayLike) -> Value:
        return (float(tau) if is_scalar(tau) else np.asarray(tau, dtype=float)) / self.kt

    # -- electrical helpers for the simulated drive -----------------------------------------
    def back_emf(self, omega_m: ArrayLike) -> Value:
        """Effective back-EMF voltage ke * omega_m, V."""
        return self.back_emf_constant * (float(omega_m) if is_scalar(omega_m)
                                         else np.asarray(omega_m, dtype=float))

    def voltage_required(self, iq: float, omega_m: float) -> float:
        """Effective terminal voltage for current iq at speed omega_m: R iq + ke omega_m."""
        return self.phase_resistance * iq + self.back_emf_constant * omega_m

    def voltage_limited_current(self, omega_m: float) -> float:
        """|Iq| reachable within the bus voltage at |omega_m| (ignores the current limit)."""
        w = abs(float(omega_m))
        return max(0.0, (self.bus_voltage - self.back_emf_constant * w) / self.phase_resistance)

    def electrical_speed(self, omega_m: float) -> float:
        """Electrical angular speed pole_pairs * omega_m, rad/s."""
        return self.params.pole_pairs * omega_m

    def mechanical_power_limit(self, omega_m: ArrayLike) -> Value:
        """tau_max(omega) * |omega|, W."""
        w = abs(float(omega_m)) if is_scalar(omega_m) else np.abs(np.asarray(omega_m, float))
        return self.max_torque(w) * w

    # -- validation ---------------------------------------------------------------------------
    def validate_envelope(self, n: int = 2001) -> None:
        """Raise ModelParameterError if the envelope is not positive below no-load and monotone
        non-increasing in |omega|."""
        top = self.omega_no_load if self._table is None else float(self._table[0][-1])
        w = np.linspace(0.0, top * 1.2, n)
        tau = np.asarray(self.max_torque(w), dtype=float)
        if not np.all(np.isfinite(tau)) or np.any(tau < 0.0):
            raise ModelParameterError("motor envelope", "negative or non-finite torque",
                                      "finite torques >= 0")
        if tau[0] <= 0.0:
            raise ModelParameterError("motor envelope", float(tau[0]),
                                      "a positive stall torque")
        rises = np.nonzero(np.diff(tau) > 1e-9 * max(1.0, float(tau[0])))[0]
        if rises.size:
            i = int(rises[0])
            raise ModelParameterError(
                "motor envelope", f"rises at omega = {w[i + 1]:.6g} rad/s",
                "monotone non-increasing torque in |omega|")
        if self._table is None and self.phase_resistance <= 0.0:
            raise ModelParameterError("phase_resistance", self.phase_resistance, "> 0")

    def __repr__(self) -> str:
        return f"MotorModel({self.params!r})"


def rpm_to_rad_s(rpm: ArrayLike) -> Value:
    return rpm * (2.0 * math.pi / 60.0)  # type: ignore[operator]


def rad_s_to_rpm(omega: ArrayLike) -> Value:
    return omega * (60.0 / (2.0 * math.pi))  # type: ignore[operator]
