"""The paper's simplified explosive-jump model, simulateJump (evrr_model.md §4 and §8).

Equations (stance, the foot on the ground, the whole mass M moving with the CoM):

    M y_dd = F - M g,   F = tau_J * lambda(q2) = tau_J / J(q2),   tau_J = k(q2) * tau_m,
    tau_m = tau_max(omega_m),   omega_m = k(q2) * q2_dot          (explosive control)

with y_dd = J q2_dd + J' q2_dot^2.  The state integrated is (c, v): c = cos(q2/2), a monotone
coordinate of the knee on [-pi, 0] (c = 1 straight), and v = y_CoM_dot = J q2_dot:

    dc/dt = -1/2 sin(q2/2) q2_dot = -sin(q2/2) / (2 J) * v,   dv/dt = F / M - g.

This is the same ODE (d/dt (J q2_dot) = J q2_dd + J' q2_dot^2 identically), written so that it
stays smooth up to the straight leg: q2_dot = v/J blows up as J -> 0, whereas sin(q2/2)/J stays
finite, and v carries the take-off energy.  It also needs no trigonometric function per step
(cos q2 = 2c^2 - 1, sin q2 = 2 c sin(q2/2), sin(q2/2) = -sqrt(1 - c^2)).  The ground only pushes
(F >= 0).

Take-off is the first of:
- the knee reaches the take-off angle ``q2_takeoff`` (default -0.05 rad: the end of the
  extension, equal to the platform's extension hard stop PlantParams.q2_max), or
- the ground force reaches zero: F = k tau_m / J >= 0 can only fall to zero when the motor reaches
  its zero-torque speed (no-load; the end of a tabulated envelope) or when the ratio k reaches
  zero (the crank's dead centre); past that point the ground would have to pull.
The event is located inside the last RK4 step by regula falsi (Illinois) on the sub-step length,
on the smallest of the margins (c_to - c, 1 - |omega_m|/omega_zero, k).  Then

    W_takeoff = 1/2 M v^2 + M g y_CoM(q2),   H = W_takeoff / (M g) - y_CoM,s.

A design that cannot jump returns can_jump False, w_takeoff = height = 0 and a reason: the initial
angle is not below the take-off angle, k(q2_0) <= 0, the static load cannot be lifted
(F(q2_0, at rest) <= M g), the CoM velocity falls back to zero (stall), no take-off within t_max,
H <= 0, or a non-finite state.  No result is ever NaN.

Three implementations of these equations, cross-checked by tests/test_takeoff.py:
- simulate_jump: one design through the model's own Transmission/Leg/MotorModel objects, optional
  time series; plain-float RK4 loop (_integrate_scalar).
- simulate_jump_scalar_reference: the same loop fed by closed-form primitives written with
  ``math`` only (no numpy): the benchmark baseline.
- simulate_jump_batch: many designs in lock-step with numpy (what the optimizer uses); designs
  leave the working arrays as they finish and queued designs take their places; float64 by
  default (agrees with the others to ~1e-14 m), float32 on request (screening, ~1e-5 m).
All use the same fixed-step RK4; halving dt from 5e-4 s changes H by under 0.25 mm.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import ModelParameterError
from .leg import Leg
from .mechanism import Transmission
from .motor import MotorModel
from .params import (
    BallScrewParams,
    FixedRatioParams,
    LegParams,
    MotorParams,
    _positive,
    check_knee_angle,
)

STANDARD_GRAVITY = 9.81
FLOAT64 = np.dtype(np.float64)
DEFAULT_TAKEOFF_ANGLE = -0.05  # rad; = PlantParams.q2_max, the extension hard stop

# Outcome codes (JumpResult.status and the batch's "status" array).
TAKEOFF_ANGLE = 0
TAKEOFF_MOTOR_SPEED = 1
TAKEOFF_RATIO_ZERO = 2
FAIL_START = 3
FAIL_RATIO = 4
FAIL_STATIC_LOAD = 5
FAIL_STALLED = 6
FAIL_TIMEOUT = 7
FAIL_NO_FLIGHT = 8
FAIL_NUMERICS = 9

STATUS_REASONS: dict[int, str] = {
    TAKEOFF_ANGLE: "took off: the knee reached the take-off angle",
    TAKEOFF_MOTOR_SPEED: "took off: ground force reached zero (motor at its zero-torque speed)",
    TAKEOFF_RATIO_ZERO: "took off: ground force reached zero (reduction ratio reached zero)",
    FAIL_START: "cannot jump: the initial angle is not below the take-off angle",
    FAIL_RATIO: "cannot jump: reduction ratio k(q2_0) <= 0 at the initial angle",
    FAIL_STATIC_LOAD: "cannot jump: cannot lift the static load (k tau_max(0) / J <= M g at q2_0)",
    FAIL_STALLED: "cannot jump: stalled (the CoM velocity fell back to zero before take-off)",
    FAIL_TIMEOUT: "cannot jump: no take-off within t_max",
    FAIL_NO_FLIGHT: "cannot jump: take-off energy below the standing CoM height (H <= 0)",
    FAIL_NUMERICS: "cannot jump: non-finite state (numerical failure)",
}
_MARGIN_EVENTS = (TAKEOFF_ANGLE, TAKEOFF_MOTOR_SPEED, TAKEOFF_RATIO_ZERO)  # margins' order
COMPACT_FRACTION = 0.05  # share of finished designs that triggers dropping them (batch)
SCALAR_TAIL = 32  # designs still in stance, none queued: the batch hands them to the scalar loop
_EVENT_ITERATIONS = 12  # regula falsi steps locating take-off within the last RK4 step


def status_reason(status: int) -> str:
    """The human-readable reason for an outcome code."""
    return STATUS_REASONS.get(int(status), f"unknown status {status}")


@dataclass
class JumpResult:
    """Outcome of one simulated explosive jump (SI units)."""

    can_jump: bool
    w_takeoff: float  # J, 0 if the design cannot jump
    height: float  # m, H = W/(M g) - y_CoM,s; 0 if the design cannot jump
    t_takeoff: float  # s (time of the failure if it cannot jump)
    q2_takeoff: float  # rad (angle at the failure if it cannot jump)
    com_velocity_takeoff: float  # m/s
    reason: str
    series: dict[str, np.ndarray] | None = None
    status: int = TAKEOFF_ANGLE


# ---------------------------------------------------------------------------------- settings
def check_settings(dt: float, t_max: float, q2_takeoff: float, g: float) -> None:
    """Validate the integration settings (ModelParameterError names the field)."""
    _positive("dt", dt)
    _positive("t_max", t_max)
    if dt > t_max:
        raise ModelParameterError("dt", dt, f"<= t_max = {t_max:.6g} s")
    q = check_knee_angle("q2_takeoff", q2_takeoff)
    if q >= 0.0:
        raise ModelParameterError("q2_takeoff", q2_takeoff, "in [-pi, 0) (J = 0 at q2 = 0)")
    _positive("g", g)


def zero_torque_speed(motor: MotorParams) -> float:
    """The motor speed (rad/s) at and beyond which the envelope gives no torque."""
    if motor.envelope_speeds is None or motor.envelope_torques is None:
        return float(motor.omega_no_load)
    for w, tau in zip(motor.envelope_speeds, motor.envelope_torques, strict=True):
        if tau <= 0.0:
            return float(w)
    return float(motor.envelope_speeds[-1])


def _as_leg(leg: Leg | LegParams) -> Leg:
    return leg if isinstance(leg, Leg) else Leg(leg)


def _as_motor(motor: MotorModel | MotorParams) -> MotorModel:
    return motor if isinstance(motor, MotorModel) else MotorModel(motor)


def _half_sin(c: float) -> float:
    """sin(q2/2) from c = cos(q2/2), q2 in [-2 pi, 0]."""
    return -math.sqrt(1.0 - c * c) if c < 1.0 else 0.0


# ---------------------------------------------------------------------- closed-form primitives
class LegCoefficients:
    """y_CoM and J in closed form in c = cos(q2/2), s = sin(q2/2) (reference and batch).

    Hip above the ankle at h:  h^2 = (l1 - l2)^2 + 4 l1 l2 c^2  (= l1^2 + l2^2 + 2 l1 l2 cos q2).
    The links' heights follow from the law of cosines, l1 cos(phi1) = (l1^2 + l1 l2 cos q2)/h:
        M y_CoM = P/h + m3 h,   P = b1 (l1^2 + l1 l2 cos q2) + b2 (l2^2 + l1 l2 cos q2),
        b1 = m1 a1/l1 + m2,  b2 = m2 a2/l2,
        J = dy_CoM/dq2 = 2 s c X / (M h),   X = P l1 l2 / h^2 - (b1 + b2 + m3) l1 l2  (< 0),
    so the coordinate rate dc/dt per unit CoM speed is  -s / (2 J) = -M h / (4 c X).
    Tested against leg.Leg, which derives the same from the link angles.
    """

    def __init__(self, params: LegParams) -> None:
        l1, l2 = float(params.l1), float(params.l2)
        a1, a2 = params.com_offsets
        b1 = params.m1 * a1 / l1 + params.m2
        b2 = params.m2 * a2 / l2
        self.l12 = l1 * l2
        self.dl_sq = (l1 - l2) ** 2
        self.four_l12 = 4.0 * self.l12
        # P = p_fold + p_c2 c^2, p_fold = P(q2 = -pi) written to vanish exactly if l1 = l2
        self.p_fold = (l1 - l2) * (b1 * l1 - b2 * l2)
        self.p_c2 = 2.0 * (b1 + b2) * self.l12
        self.m3 = float(params.m3)
        self.mass = float(params.total_mass)
        self.x0 = -(b1 + b2 + self.m3) * self.l12
        # l1 = l2: h = 2 l c and P l1 l2 / h^2 = p_c2/4, so y_CoM = C c / M is linear in c and
        # dc/dt = kappa v with the constant kappa = M / C.
        self.symmetric = l1 == l2
        self.kappa = -0.25 * self.mass * math.sqrt(self.four_l12) / (self.x0 + 0.25 * self.p_c2)

    # -- scalar (math) ------------------------------------------------------------------------
    def height_c(self, c: float) -> float:
        h = math.sqrt(self.dl_sq + self.four_l12 * c * c)
        return ((self.p_fold + self.p_c2 * c * c) / h + self.m3 * h) / self.mass

    def stance_c(self, c: float) -> tuple[float, float]:
        """(1/J, dc/dt per unit CoM speed) at c."""
        cc = c * c
        if self.symmetric:
            rate = self.kappa
        else:
            hh = self.dl_sq + self.four_l12 * cc
            cx = c * (self.x0 + (self.p_fold + self.p_c2 * cc) * self.l12 / hh)
            rate = -0.25 * self.mass * math.sqrt(hh) / cx
        s = _half_sin(c)
        return (2.0 * rate / -s if s < 0.0 else math.inf), rate

    def height(self, q2: float) -> float:
        return self.height_c(math.cos(0.5 * q2))

    def jacobian(self, q2: float) -> float:
        c = math.cos(0.5 * q2)
        cc = c * c
        hh = self.dl_sq + self.four_l12 * cc
        return 2.0 * math.sin(0.5 * q2) * c / (self.mass * math.sqrt(hh)) * (
            self.x0 + (self.p_fold + self.p_c2 * cc) * self.l12 / hh)

    # -- arrays (numpy) -----------------------------------------------------------------------
    def height_array(self, c: np.ndarray) -> np.ndarray:
        cc = c * c
        h = np.sqrt(self.dl_sq + self.four_l12 * cc)
        return ((self.p_fold + self.p_c2 * cc) / h + self.m3 * h) / self.mass

    def stance_array(self, c: np.ndarray, cc: np.ndarray, sn: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(1/J, dc/dt per unit CoM speed); cc = c^2, sn = -sin(q2/2) = sqrt(1 - c^2)."""
        if self.symmetric:
            return (2.0 * self.kappa) / sn, self.kappa
        hh = self.dl_sq + self.four_l12 * cc
        cx = c * (self.x0 + (self.p_fold + self.p_c2 * cc) * (self.l12 / hh))
        rate = np.sqrt(hh) * (-0.25 * self.mass) / cx
        return 2.0 * rate / sn, rate


class MotorEnvelope:
    """tau_max(omega) of motor.MotorModel written out: kt * min(iq_peak, p_peak/(kt |w|),
    (V - ke |w|)/R), 0 from no-load on; or the datasheet table, linear, 0 beyond its end."""

    def __init__(self, params: MotorParams) -> None:
        # Plain Python (the reference uses it): R and ke resolved as motor.MotorModel does.
        self.tau_peak = float(params.tau_peak)
        self.p_peak = float(params.p_peak)
        kt = params.kt
        ke = params.bus_voltage / params.omega_no_load
        if params.phase_resistance is None:
            i_knee = params.p_peak / (kt * params.omega_high_loss)
            resistance = (params.bus_voltage - ke * params.omega_high_loss) / i_knee
        else:
            resistance = float(params.phase_resistance)
        # Voltage limit kt (V - ke |w|) / R = slope_tau (omega_no_load - |w|), ke = V/omega_no_load,
        # written so that it is exactly 0 at no-load.
        self.slope_tau = kt * ke / resistance
        self.omega_no_load = float(params.omega_no_load)
        self.omega_zero = zero_torque_speed(params)
        self.table: tuple[list[float], list[float]] | None = None
        if params.envelope_speeds is not None and params.envelope_torques is not None:
            self.table = ([float(w) for w in params.envelope_speeds],
                          [float(t) for t in params.envelope_torques])

    def torque(self, omega: float) -> float:
        w = -omega if omega < 0.0 else omega
        if self.table is not None:
            speeds, torques = self.table
            if w > speeds[-1]:
                return 0.0
            i = bisect.bisect_right(speeds, w)
            if i >= len(speeds):
                return torques[-1]
            w0, w1 = speeds[i - 1], speeds[i]
            return torques[i - 1] + (torques[i] - torques[i - 1]) * (w - w0) / (w1 - w0)
        if w >= self.omega_zero:
            return 0.0
        tau = self.tau_peak
        if w * tau > self.p_peak:
            tau = self.p_peak / w
        tau_v = self.slope_tau * (self.omega_no_load - w)
        return tau_v if tau_v < tau else tau

    def torque_array(self, omega: np.ndarray) -> np.ndarray:
        """Vectorized torque(); call under np.errstate(divide="ignore") (p_peak/0 = inf).

        In-place operations on fresh temporaries: the batch calls this millions of times."""
        w = np.abs(omega)
        if self.table is not None:
            return np.interp(w, self.table[0], self.table[1], right=0.0)
        tau = np.divide(self.p_peak, w)  # power limit
        np.subtract(self.omega_no_load, w, out=w)
        w *= self.slope_tau  # voltage limit, <= 0 from no-load on
        np.minimum(tau, w, out=tau)
        np.minimum(tau, self.tau_peak, out=tau)
        return np.maximum(tau, 0.0, out=tau)


class BallScrewRatio:
    """k of the ball-screw crank in c = cos(q2/2), s = sin(q2/2) (no trigonometry per call):
    theta = q2 + pi - delta_theta, sin(theta) = cos q2 sin d - sin q2 cos d,
    cos(theta) = -(cos q2 cos d + sin q2 sin d), cos q2 = 2 c^2 - 1, sin q2 = 2 s c,
    k = 2 pi r (S0 + r) sin(theta) / (Q sqrt((S0+r)^2 + r^2 - 2 r (S0+r) cos(theta)))."""

    def __init__(self, params: BallScrewParams) -> None:
        r, s0, lead, dth = params.r, params.S0, params.Q, params.delta_theta
        big_r = s0 + r
        self.a = big_r * big_r + r * r
        self.b = 2.0 * r * big_r
        self.gain = 2.0 * math.pi * r * big_r / lead
        self.cd, self.sd = math.cos(dth), math.sin(dth)

    def ratio_c(self, c: float) -> float:
        s = _half_sin(c)
        cq = 2.0 * c * c - 1.0
        sq = 2.0 * s * c
        sin_th = cq * self.sd - sq * self.cd
        return self.gain * sin_th / math.sqrt(self.a + self.b * (cq * self.cd + sq * self.sd))


# ------------------------------------------------------------------------ scalar integrator
Geometry = Callable[[float], tuple[float, float, float]]  # c -> (k, 1/J, dc/dt per unit v)


def _integrate_scalar(geometry: Geometry, height_c: Callable[[float], float],
                      torque: Callable[[float], float], omega_zero: float, mass: float,
                      y_straight: float, q2_0: float, dt: float, t_max: float, q2_to: float,
                      g: float, record: bool,
                      resume: tuple[float, float, int] | None = None) -> JumpResult:
    """RK4 in (c, v) with the take-off events; plain floats (no numpy unless recording).

    resume = (c, v, steps_done) continues a stance already integrated for steps_done steps
    (the batch hands its last few designs over); the start checks are then skipped."""
    inv_m = 1.0 / mass
    inv_w0 = 1.0 / omega_zero
    c_to = math.cos(0.5 * q2_to)
    angle_scale = 2.0 / math.sin(-0.5 * q2_to)

    def rates(c: float, v: float) -> tuple[float, float, float, float, float, float, float]:
        k, inv_j, c_rate = geometry(c if c < c_to else c_to)  # the stance ends at c_to
        kj = k * inv_j
        w = kj * v
        tau = torque(w)
        force = tau * kj
        if force < 0.0:
            force = 0.0  # the ground only pushes
        return c_rate * v, force * inv_m - g, k, w, tau, force, inv_j

    def rk4(c: float, v: float, d1c: float, d1v: float, h: float) -> tuple[float, float]:
        a2c, a2v, *_ = rates(c + 0.5 * h * d1c, v + 0.5 * h * d1v)
        a3c, a3v, *_ = rates(c + 0.5 * h * a2c, v + 0.5 * h * a2v)
        a4c, a4v, *_ = rates(c + h * a3c, v + h * a3v)
        return (c + h / 6.0 * (d1c + 2.0 * (a2c + a3c) + a4c),
                v + h / 6.0 * (d1v + 2.0 * (a2v + a3v) + a4v))

    def margin(c: float, w: float, k: float) -> tuple[float, int]:
        """The smallest take-off margin (> 0 during stance) and its event; the angle margin
        is scaled to radians of q2 near take-off (dq2 = -2 dc / sin(-q2/2))."""
        m_angle, m_motor = (c_to - c) * angle_scale, 1.0 - abs(w) * inv_w0
        if m_angle <= m_motor and m_angle <= k:
            return m_angle, TAKEOFF_ANGLE
        return (m_motor, TAKEOFF_MOTOR_SPEED) if m_motor <= k else (k, TAKEOFF_RATIO_ZERO)

    def failed(status: int, t: float, q2: float, v: float, detail: str = "") -> JumpResult:
        return JumpResult(False, 0.0, 0.0, t, q2, v, status_reason(status) + detail,
                          series=_series(rows, mass, g, height_c) if record else None,
                          status=status)

    rows: list[tuple[float, ...]] = []
    if q2_0 >= q2_to:
        return failed(FAIL_START, 0.0, q2_0, 0.0, f" (q2_0 = {q2_0:.6g} >= {q2_to:.6g} rad)")
    c, v, done_steps = (math.cos(0.5 * q2_0), 0.0, 0) if resume is None else resume
    t = done_steps * dt
    d1c, d1v, k, w, tau, force, inv_j = rates(c, v)
    if resume is None and not k > 0.0:
        return failed(FAIL_RATIO, 0.0, q2_0, 0.0, f" (k = {k:.6g})")
    if resume is None and not force > mass * g:
        return failed(FAIL_STATIC_LOAD, 0.0, q2_0, 0.0,
                      f" (F = {force:.6g} N <= M g = {mass * g:.6g} N)")
    g_a = margin(c, w, k)[0]
    n_steps = math.ceil(t_max / dt - 1e-9)
    for step in range(done_steps + 1, n_steps + 1):
        if record:
            rows.append((t, c, v, k, w, tau, force, inv_j))
        c_b, v_b = rk4(c, v, d1c, d1v, dt)
        b_c, b_v, k_b, w_b, tau_b, force_b, inv_j_b = rates(c_b, v_b)
        if not (math.isfinite(c_b) and math.isfinite(v_b) and math.isfinite(force_b)):
            return failed(FAIL_NUMERICS, t, q2_0, 0.0)
        g_b = margin(c_b, w_b, k_b)[0]
        if g_b <= 0.0 or force_b <= 0.0:
            # Take-off within this step; a tabulated envelope may reach zero torque below
            # omega_zero (force_b <= 0 with all margins > 0): then the step end is the event.
            def margin_after(h: float, c=c, v=v, d1c=d1c, d1v=d1v) -> tuple[float, int]:
                c_h, v_h = rk4(c, v, d1c, d1v, h)
                _, _, k_h, w_h, *_ = rates(c_h, v_h)
                return margin(c_h, w_h, k_h)

            if g_b <= 0.0:
                h_e, status = _locate_scalar(margin_after, g_a, g_b, margin(c_b, w_b, k_b)[1],
                                             dt)
            else:
                h_e, status = dt, TAKEOFF_MOTOR_SPEED
            c_e, v_e = rk4(c, v, d1c, d1v, h_e)
            _, _, k_e, w_e, tau_e, f_e, inv_j_e = rates(c_e, v_e)
            if status == TAKEOFF_ANGLE:
                c_e = c_to
            q2_e = q2_to if status == TAKEOFF_ANGLE else _q2_of_c(c_e)
            t_e = t + h_e
            if record:
                rows.append((t_e, c_e, v_e, k_e, w_e, tau_e, f_e, inv_j_e))
            w_to = 0.5 * mass * v_e * v_e + mass * g * height_c(c_e)
            h_jump = w_to / (mass * g) - y_straight
            if not (math.isfinite(w_to) and math.isfinite(q2_e)):
                return failed(FAIL_NUMERICS, t, q2_0, 0.0)
            if not h_jump > 0.0:
                return failed(FAIL_NO_FLIGHT, t_e, q2_e, v_e, f" (H = {h_jump:.6g} m)")
            return JumpResult(True, w_to, h_jump, t_e, q2_e, v_e, status_reason(status),
                              series=_series(rows, mass, g, height_c) if record else None,
                              status=status)
        if v_b <= 0.0:
            q2_b = _q2_of_c(c_b)
            return failed(FAIL_STALLED, t + dt, q2_b, v_b, f" at q2 = {q2_b:.6g} rad")
        c, v, t, g_a = c_b, v_b, step * dt, g_b
        d1c, d1v, k, w, tau, force, inv_j = b_c, b_v, k_b, w_b, tau_b, force_b, inv_j_b
    return failed(FAIL_TIMEOUT, t, _q2_of_c(c), v,
                  f" (t_max = {t_max:.6g} s, q2 = {_q2_of_c(c):.6g} rad)")


def _locate_scalar(margin_after: Callable[[float], tuple[float, int]], g_a: float,
                   g_b: float, event_b: int, dt: float) -> tuple[float, int]:
    """Sub-step length h in (0, dt] where the margin crosses zero (Illinois regula falsi) and
    the event that crossed (the smallest margin at the closest point past the crossing)."""
    lo, hi, g_lo, g_hi, event = 0.0, dt, g_a, g_b, event_b
    f_lo, f_hi, side = g_a, g_b, 0
    for _ in range(_EVENT_ITERATIONS):
        h = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        g_h, event_h = margin_after(h)
        if g_h > 0.0:
            lo, g_lo, f_lo = h, g_h, g_h
            f_hi = 0.5 * f_hi if side < 0 else f_hi
            side = -1
        else:
            hi, g_hi, f_hi, event = h, g_h, g_h, event_h
            f_lo = 0.5 * f_lo if side > 0 else f_lo
            side = 1
        if hi - lo <= 1e-12 * dt:
            break
    return lo + (hi - lo) * (g_lo / (g_lo - g_hi) if g_lo > g_hi else 1.0), event


def _q2_of_c(c: float) -> float:
    return -2.0 * math.acos(c if c < 1.0 else 1.0)


def _series(rows: list[tuple[float, ...]], mass: float, g: float,
            height_c: Callable[[float], float]) -> dict[str, np.ndarray]:
    data = np.asarray(rows, dtype=float).reshape(-1, 8)
    t, c, v, k, w, tau, force, inv_j = data.T
    y = np.array([height_c(float(x)) for x in c])
    return {
        "t": t, "q2": -2.0 * np.arccos(np.minimum(c, 1.0)), "q2_dot": v * inv_j, "y_com": y,
        "y_com_dot": v, "ratio": k, "com_ratio": k * inv_j, "omega_m": w, "tau_m": tau,
        "tau_joint": tau * k, "ground_force": force, "motor_power": tau * w,
        "energy": 0.5 * mass * v * v + mass * g * y,
    }


# ------------------------------------------------------------------------------ public: scalar
def simulate_jump(transmission: Transmission, leg: Leg | LegParams,
                  motor: MotorModel | MotorParams, q2_0: float, dt: float = 1e-4,
                  t_max: float = 1.0, record_series: bool = False,
                  q2_takeoff: float = DEFAULT_TAKEOFF_ANGLE,
                  g: float = STANDARD_GRAVITY) -> JumpResult:
    """simulateJump for one design, through the model's own objects.

    ``series`` (if requested) holds arrays over the accepted steps plus the take-off point:
    t, q2, q2_dot, y_com, y_com_dot, ratio (k), com_ratio (k lambda), omega_m, tau_m, tau_joint,
    ground_force, motor_power (tau_m omega_m) and energy (1/2 M v^2 + M g y).
    """
    check_settings(dt, t_max, q2_takeoff, g)
    q2_0 = check_knee_angle("q2_0", q2_0)
    leg_m, motor_m = _as_leg(leg), _as_motor(motor)
    acos = math.acos

    def geometry(c: float) -> tuple[float, float, float]:
        q = -2.0 * acos(c if c < 1.0 else 1.0)
        inv_j = 1.0 / float(leg_m.com_jacobian(q))
        return float(transmission.ratio(q)), inv_j, -0.5 * _half_sin(c) * inv_j

    def height_c(c: float) -> float:
        return float(leg_m.com_height(-2.0 * acos(c if c < 1.0 else 1.0)))

    def torque(w: float) -> float:
        return float(motor_m.max_torque(w))

    try:
        return _integrate_scalar(geometry, height_c, torque, zero_torque_speed(motor_m.params),
                                 float(leg_m.total_mass), leg_m.com_height_straight, q2_0, dt,
                                 t_max, q2_takeoff, g, record_series)
    except (ZeroDivisionError, OverflowError) as err:  # e.g. J = 0 with the leg fully folded
        return JumpResult(False, 0.0, 0.0, 0.0, q2_0, 0.0,
                          status_reason(FAIL_NUMERICS) + f" ({err})", status=FAIL_NUMERICS)


def simulate_jump_scalar_reference(design: BallScrewParams | FixedRatioParams,
                                   leg: LegParams, motor: MotorParams, q2_0: float,
                                   dt: float = 1e-4, t_max: float = 1.0,
                                   q2_takeoff: float = DEFAULT_TAKEOFF_ANGLE,
                                   g: float = STANDARD_GRAVITY) -> JumpResult:
    """The same equations with plain Python floats and ``math`` only (benchmark baseline).

    The motor envelope is taken as valid (MotorParams checks its fields; simulate_jump and
    simulate_jump_batch also check monotonicity through MotorModel)."""
    check_settings(dt, t_max, q2_takeoff, g)
    q2_0 = check_knee_angle("q2_0", q2_0)
    coeffs = LegCoefficients(leg)
    envelope = MotorEnvelope(motor)
    geometry = _reference_geometry(design, coeffs)
    try:
        return _integrate_scalar(geometry, coeffs.height_c, envelope.torque,
                                 envelope.omega_zero, coeffs.mass, coeffs.height_c(1.0), q2_0,
                                 dt, t_max, q2_takeoff, g, False)
    except (ZeroDivisionError, OverflowError) as err:
        return JumpResult(False, 0.0, 0.0, 0.0, q2_0, 0.0,
                          status_reason(FAIL_NUMERICS) + f" ({err})", status=FAIL_NUMERICS)


def _reference_geometry(design: BallScrewParams | FixedRatioParams,
                        coeffs: LegCoefficients) -> Geometry:
    """c -> (k, 1/J, dc/dt per unit v): LegCoefficients.stance_c and BallScrewRatio.ratio_c
    inlined into one closure over local constants (a fair plain-Python baseline)."""
    dl_sq, four_l12, l12 = coeffs.dl_sq, coeffs.four_l12, coeffs.l12
    p_fold, p_c2, x0 = coeffs.p_fold, coeffs.p_c2, coeffs.x0
    rate_gain = -0.25 * coeffs.mass
    symmetric, kappa = coeffs.symmetric, coeffs.kappa
    sqrt, inf = math.sqrt, math.inf
    if isinstance(design, FixedRatioParams):
        k_fixed = float(design.k)

        def fixed(c: float) -> tuple[float, float, float]:
            cc = c * c
            if symmetric:
                rate = kappa
            else:
                hh = dl_sq + four_l12 * cc
                rate = rate_gain * sqrt(hh) / (c * (x0 + (p_fold + p_c2 * cc) * l12 / hh))
            sn = sqrt(1.0 - cc) if cc < 1.0 else 0.0
            return k_fixed, (2.0 * rate / sn if sn > 0.0 else inf), rate

        return fixed
    if not isinstance(design, BallScrewParams):
        raise ModelParameterError("design", type(design).__name__,
                                  "BallScrewParams or FixedRatioParams")
    bs = BallScrewRatio(design)
    gain, a, b, cd, sd = bs.gain, bs.a, bs.b, bs.cd, bs.sd

    def ball_screw(c: float) -> tuple[float, float, float]:
        cc = c * c
        if symmetric:
            rate = kappa
        else:
            hh = dl_sq + four_l12 * cc
            rate = rate_gain * sqrt(hh) / (c * (x0 + (p_fold + p_c2 * cc) * l12 / hh))
        sn = sqrt(1.0 - cc) if cc < 1.0 else 0.0
        cq = 2.0 * cc - 1.0
        sq = -2.0 * sn * c
        k = gain * (cq * sd - sq * cd) / sqrt(a + b * (cq * cd + sq * sd))
        return k, (2.0 * rate / sn if sn > 0.0 else inf), rate

    return ball_screw


# ------------------------------------------------------------------------------- public: batch
BALL_SCREW = "ball_screw"
FIXED_RATIO = "fixed_ratio"


@dataclass(frozen=True)
class DesignBatch:
    """Many designs of one kind as parallel arrays (SI): ball screws (r, S0, Q, delta_theta) or
    fixed ratios (k).  Build with ``ball_screw``, ``fixed_ratio`` or ``from_params``."""

    kind: str
    r: np.ndarray
    S0: np.ndarray
    Q: np.ndarray
    delta_theta: np.ndarray
    k: np.ndarray

    @classmethod
    def ball_screw(cls, r: ArrayLike, S0: ArrayLike, Q: ArrayLike,
                   delta_theta: ArrayLike = 0.0) -> DesignBatch:
        arrays = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=float))
                                       for x in (r, S0, Q, delta_theta)))
        r_, s0_, q_, d_ = (np.ascontiguousarray(a.ravel()) for a in arrays)
        for name, arr in (("r", r_), ("S0", s0_), ("Q", q_)):
            _check_array(name, arr, "> 0", lambda a: a > 0.0)
        _check_array("delta_theta", d_, "in [-pi/2, pi/2]", lambda a: np.abs(a) <= math.pi / 2)
        return cls(BALL_SCREW, r_, s0_, q_, d_, np.zeros_like(r_))

    @classmethod
    def fixed_ratio(cls, k: ArrayLike) -> DesignBatch:
        k_ = np.ascontiguousarray(np.atleast_1d(np.asarray(k, dtype=float)).ravel())
        _check_array("k", k_, "> 0", lambda a: a > 0.0)
        zeros = np.zeros_like(k_)
        return cls(FIXED_RATIO, zeros, zeros, zeros, zeros, k_)

    @classmethod
    def from_params(cls, designs: Sequence[BallScrewParams | FixedRatioParams]) -> DesignBatch:
        """One kind only; use simulate_jump_batch with a list to mix kinds."""
        if designs and all(isinstance(d, BallScrewParams) for d in designs):
            return cls.ball_screw([d.r for d in designs], [d.S0 for d in designs],
                                  [d.Q for d in designs], [d.delta_theta for d in designs])
        if designs and all(isinstance(d, FixedRatioParams) for d in designs):
            return cls.fixed_ratio([d.k for d in designs])
        raise ModelParameterError("designs", f"{len(designs)} designs",
                                  "a non-empty list of one kind (all ball screw or all fixed)")

    def __len__(self) -> int:
        return int(self.r.size)

    def params(self, i: int) -> BallScrewParams | FixedRatioParams:
        if self.kind == FIXED_RATIO:
            return FixedRatioParams(k=float(self.k[i]))
        return BallScrewParams(r=float(self.r[i]), S0=float(self.S0[i]), Q=float(self.Q[i]),
                               delta_theta=float(self.delta_theta[i]))

    def ratio(self, q2: ArrayLike) -> np.ndarray:
        """k of every design at q2 in [-2 pi, 0] (one angle per design, or one for all)."""
        half = 0.5 * np.asarray(q2, dtype=float)
        c = np.cos(half)
        return _RatioKernel(self).ratio(c, c * c, -np.sin(half))


def _check_array(name: str, arr: np.ndarray, allowed: str,
                 ok: Callable[[np.ndarray], np.ndarray]) -> None:
    good = np.isfinite(arr) & ok(arr)
    if not np.all(good):
        i = int(np.argmin(good))
        raise ModelParameterError(f"{name}[{i}]", float(arr[i]), allowed)


class _RatioKernel:
    """Per-design constants of BallScrewRatio (or the fixed k) for array evaluation."""

    def __init__(self, designs: DesignBatch | None, index: np.ndarray | None = None,
                 dtype: np.dtype = FLOAT64) -> None:
        if designs is None:  # filled by subset()
            return
        sel = slice(None) if index is None else index
        self.fixed = designs.kind == FIXED_RATIO
        if self.fixed:
            self.k = designs.k[sel].astype(dtype)
            return
        r, s0, dth = designs.r[sel], designs.S0[sel], designs.delta_theta[sel]
        big_r = s0 + r
        gain = 2.0 * math.pi * r * big_r / designs.Q[sel]
        cd, sd = np.cos(dth), np.sin(dth)
        # sin(theta) = 2 sd c^2 - sd + 2 cd sn c;  cos(theta) = -(2 cd c^2 - cd - 2 sd sn c)
        b = 2.0 * r * big_r
        # separate contiguous arrays (a row of a 2-D array indexed by columns is strided)
        self.consts = tuple(x.astype(dtype) for x in (
            gain * 2.0 * sd, gain * sd, gain * 2.0 * cd, big_r * big_r + r * r - b * cd,
            2.0 * b * cd, 2.0 * b * sd))

    def ratio(self, c: np.ndarray, cc: np.ndarray, sn: np.ndarray) -> np.ndarray:
        """k at c = cos(q2/2), cc = c^2, sn = -sin(q2/2)."""
        if self.fixed:
            return np.broadcast_to(self.k, np.broadcast_shapes(self.k.shape, c.shape)).copy()
        g2sd, gsd, g2cd, a_bcd, b2cd, b2sd = self.consts
        snc = sn * c
        num = g2sd * cc
        num -= gsd
        den = g2cd * snc
        num += den  # gain sin(theta)
        np.multiply(b2cd, cc, out=den)
        den += a_bcd
        snc *= b2sd
        den -= snc  # L^2
        np.sqrt(den, out=den)
        num /= den
        return num

    def subset(self, keep: np.ndarray) -> _RatioKernel:
        other = _RatioKernel(None)
        other.fixed = self.fixed
        if self.fixed:
            other.k = self.k[keep]
        else:
            other.consts = tuple(x[keep] for x in self.consts)
        return other


def simulate_jump_batch(designs: DesignBatch | Sequence[BallScrewParams | FixedRatioParams],
                        leg: Leg | LegParams, motor: MotorModel | MotorParams,
                        q2_0: ArrayLike, dt: float = 1e-4, t_max: float = 1.0,
                        q2_takeoff: float = DEFAULT_TAKEOFF_ANGLE,
                        g: float = STANDARD_GRAVITY, chunk_size: int = 16384,
                        progress: Callable[[int], Any] | None = None,
                        scalar_tail: int = SCALAR_TAIL,
                        dtype: type | np.dtype = np.float64) -> dict[str, np.ndarray]:
    """simulateJump for many designs at once (numpy, lock-step RK4, finished designs dropped).

    q2_0: one initial angle for all designs or one per design.  Returns arrays (one entry per
    design): w_takeoff, height, t_takeoff, q2_takeoff, com_velocity_takeoff (float), can_jump
    (bool), status (int, see STATUS_REASONS).  ``progress(n)`` is called whenever another n
    designs have started (for a progress bar).  At most ``chunk_size`` designs are integrated
    at a time (about the fastest width measured on this 2-core machine); finished designs
    leave the working arrays and queued ones take their places (the ODE is autonomous, so
    each design keeps its own clock).  Once no design is queued and no more than
    ``scalar_tail`` are still in stance, the scalar loop finishes them: numpy's per-call
    overhead (~70 us per step) would then cost more than plain Python (~4 us per design-step).
    scalar_tail=0: numpy to the end.

    dtype=np.float32 integrates in single precision: about 3x faster (the arrays are half the
    memory traffic), heights within ~1e-5 m of float64 (tests/test_takeoff.py); for screening
    many designs, with the final designs re-simulated in float64 (design.optimize does so).
    """
    check_settings(dt, t_max, q2_takeoff, g)
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ModelParameterError("chunk_size", chunk_size, "an integer >= 1")
    if isinstance(scalar_tail, bool) or not isinstance(scalar_tail, int) or scalar_tail < 0:
        raise ModelParameterError("scalar_tail", scalar_tail, "an integer >= 0")
    try:
        dtype = np.dtype(dtype)
    except TypeError:
        raise ModelParameterError("dtype", dtype, "float32 or float64") from None
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ModelParameterError("dtype", str(dtype), "float32 or float64")
    leg_p = leg.params if isinstance(leg, Leg) else leg
    motor_p = _as_motor(motor).params  # MotorModel validates the envelope (monotone)
    if not isinstance(designs, DesignBatch):
        return _batch_mixed(list(designs), leg_p, motor_p, q2_0, dt, t_max, q2_takeoff, g,
                            chunk_size, progress, scalar_tail, dtype)
    n = len(designs)
    q0 = np.broadcast_to(np.asarray(q2_0, dtype=float), (n,)).copy()
    outside = np.nonzero(~((q0 >= -math.pi) & (q0 <= 0.0)))[0]
    if outside.size:
        i = int(outside[0])
        raise ModelParameterError(f"q2_0[{i}]", float(q0[i]), "in [-3.14159, 0]")
    out = _empty_results(n)
    dyn = _BatchDynamics(LegCoefficients(leg_p), MotorEnvelope(motor_p), q2_takeoff, g, dtype)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        _run_stream(designs, q0, dyn, dt, t_max, out, chunk_size, scalar_tail, progress)
    return out


def _empty_results(n: int) -> dict[str, np.ndarray]:
    return {
        "w_takeoff": np.zeros(n), "height": np.zeros(n), "t_takeoff": np.zeros(n),
        "q2_takeoff": np.zeros(n), "com_velocity_takeoff": np.zeros(n),
        "can_jump": np.zeros(n, dtype=bool), "status": np.full(n, FAIL_NUMERICS, dtype=np.int64),
    }


def _batch_mixed(designs: list[BallScrewParams | FixedRatioParams], leg: LegParams,
                 motor: MotorParams, q2_0: ArrayLike, dt: float, t_max: float,
                 q2_takeoff: float, g: float, chunk_size: int,
                 progress: Callable[[int], Any] | None,
                 scalar_tail: int, dtype: np.dtype) -> dict[str, np.ndarray]:
    for i, d in enumerate(designs):
        if not isinstance(d, BallScrewParams | FixedRatioParams):
            raise ModelParameterError(f"designs[{i}]", type(d).__name__,
                                      "BallScrewParams or FixedRatioParams")
    n = len(designs)
    q0 = np.broadcast_to(np.asarray(q2_0, dtype=float), (n,))
    out = _empty_results(n)
    for cls in (BallScrewParams, FixedRatioParams):
        idx = np.array([i for i, d in enumerate(designs) if isinstance(d, cls)], dtype=np.int64)
        if idx.size:
            part = simulate_jump_batch(DesignBatch.from_params([designs[i] for i in idx]), leg,
                                       motor, q0[idx], dt, t_max, q2_takeoff, g, chunk_size,
                                       progress, scalar_tail, dtype)
            for key, arr in part.items():
                out[key][idx] = arr
    return out


class _BatchDynamics:
    """The stance ODE for many designs (numpy): _integrate_scalar's rates/rk4/margin."""

    def __init__(self, coeffs: LegCoefficients, envelope: MotorEnvelope, q2_to: float,
                 g: float, dtype: np.dtype = FLOAT64) -> None:
        self.coeffs, self.envelope, self.q2_to, self.g = coeffs, envelope, q2_to, g
        self.dtype = dtype
        self.c_to = math.cos(0.5 * q2_to)
        self.angle_scale = 2.0 / math.sin(-0.5 * q2_to)
        self.inv_m = 1.0 / coeffs.mass
        self.inv_w0 = 1.0 / envelope.omega_zero

    def rates(self, kern: _RatioKernel, c: np.ndarray, v: np.ndarray):
        """(dc/dt, dv/dt, k, omega_m, F); in-place operations on fresh temporaries."""
        cq = np.minimum(c, self.c_to)
        cc = cq * cq
        sn = np.subtract(1.0, cc)
        np.sqrt(sn, out=sn)
        inv_j, c_rate = self.coeffs.stance_array(cq, cc, sn)
        k = kern.ratio(cq, cc, sn)
        kj = np.multiply(k, inv_j, out=inv_j)
        w = kj * v
        force = self.envelope.torque_array(w).astype(w.dtype, copy=False)
        force *= kj
        np.maximum(force, 0.0, out=force)
        dv = force * self.inv_m
        dv -= self.g
        return c_rate * v, dv, k, w, force

    def rk4(self, kern: _RatioKernel, c: np.ndarray, v: np.ndarray, d1c: np.ndarray,
            d1v: np.ndarray, h: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 * h
        a2c, a2v, *_ = self.rates(kern, _axpy(half, d1c, c), _axpy(half, d1v, v))
        a3c, a3v, *_ = self.rates(kern, _axpy(half, a2c, c), _axpy(half, a2v, v))
        a4c, a4v, *_ = self.rates(kern, _axpy(h, a3c, c), _axpy(h, a3v, v))
        sixth = h / 6.0
        return _rk4_sum(c, sixth, d1c, a2c, a3c, a4c), _rk4_sum(v, sixth, d1v, a2v, a3v, a4v)

    def margins(self, c: np.ndarray, w: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(3, n): the take-off margins in _MARGIN_EVENTS order."""
        return np.stack(((self.c_to - c) * self.angle_scale, 1.0 - np.abs(w) * self.inv_w0, k))

    def locate(self, kern: _RatioKernel, c: np.ndarray, v: np.ndarray, d1c: np.ndarray,
               d1v: np.ndarray, g_a: np.ndarray, m_b: np.ndarray, dt: float
               ) -> tuple[np.ndarray, np.ndarray]:
        """Sub-step length to the margin's zero and the event, as _locate_scalar, vectorized.

        m_b: (3, n) margins at the step's end."""
        lo, hi = np.zeros_like(c), np.full_like(c, dt)
        g_b = m_b.min(axis=0)
        event = m_b.argmin(axis=0)
        g_lo, g_hi = g_a.copy(), g_b.copy()
        f_lo, f_hi = g_a.copy(), g_b
        side = np.zeros(c.shape, dtype=np.int8)
        for _ in range(_EVENT_ITERATIONS):
            h = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
            c_h, v_h = self.rk4(kern, c, v, d1c, d1v, h)
            _, _, k_h, w_h, _ = self.rates(kern, c_h, v_h)
            m_h = self.margins(c_h, w_h, k_h)
            g_h = m_h.min(axis=0)
            up = g_h > 0.0
            f_hi = np.where(up & (side < 0), 0.5 * f_hi, f_hi)
            f_lo = np.where(~up & (side > 0), 0.5 * f_lo, f_lo)
            lo, g_lo, f_lo = np.where(up, h, lo), np.where(up, g_h, g_lo), np.where(up, g_h, f_lo)
            hi, g_hi, f_hi = np.where(up, hi, h), np.where(up, g_hi, g_h), np.where(up, f_hi, g_h)
            event = np.where(up, event, m_h.argmin(axis=0))
            side = np.where(up, -1, 1).astype(np.int8)
            if np.all(hi - lo <= 1e-12 * dt):
                break
        frac = np.where(g_lo > g_hi, g_lo / np.where(g_lo > g_hi, g_lo - g_hi, 1.0), 1.0)
        return lo + (hi - lo) * frac, np.asarray(_MARGIN_EVENTS)[event]


def _axpy(a: float | np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """a x + y in a new array (one temporary)."""
    out = np.multiply(x, a)
    out += y
    return out


def _rk4_sum(y: np.ndarray, sixth: float | np.ndarray, k1: np.ndarray, k2: np.ndarray,
             k3: np.ndarray, k4: np.ndarray) -> np.ndarray:
    """y + h/6 (k1 + 2 k2 + 2 k3 + k4), one temporary."""
    out = np.add(k2, k3)
    out *= 2.0
    out += k1
    out += k4
    out *= sixth
    out += y
    return out


class _Stance:
    """The working arrays of the designs in stance (one entry per design)."""

    FIELDS = ("c", "v", "d1c", "d1v", "k", "w", "index", "start", "q2_0")

    def __init__(self, kern: _RatioKernel, **arrays: np.ndarray) -> None:
        self.kern = kern
        for name in self.FIELDS:
            setattr(self, name, arrays[name])
        self.alive = np.ones(self.index.size, dtype=bool)

    def take(self, rows: np.ndarray) -> _Stance:
        return _Stance(self.kern.subset(rows),
                       **{name: getattr(self, name)[rows] for name in self.FIELDS})

    def extend(self, other: _Stance) -> _Stance:
        kern = _RatioKernel(None)
        kern.fixed = self.kern.fixed
        if kern.fixed:
            kern.k = np.concatenate((self.kern.k, other.kern.k))
        else:
            kern.consts = tuple(np.concatenate(pair)
                                for pair in zip(self.kern.consts, other.kern.consts,
                                                strict=True))
        return _Stance(kern, **{name: np.concatenate((getattr(self, name), getattr(other, name)))
                                for name in self.FIELDS})


def _run_stream(designs: DesignBatch, q2_0: np.ndarray, dyn: _BatchDynamics, dt: float,
                t_max: float, out: dict[str, np.ndarray], width: int, scalar_tail: int,
                progress: Callable[[int], Any] | None) -> None:
    """Integrate all designs in lock-step, at most ``width`` at a time, and write ``out``.

    The ODE is autonomous, so designs need not start together: whenever the finished ones
    are dropped from the working arrays, designs that have not started yet take their places
    (each keeps its own start step), and the arrays stay full until the queue is empty.
    Finished designs are parked with their step's start and end states; their take-off
    events are located in one vectorized pass at the end."""
    n = len(designs)
    n_steps = math.ceil(t_max / dt - 1e-9)
    queue = 0  # designs [queue, n) have not started
    parked: list[tuple[np.ndarray, ...]] = []
    reported = 0

    def admit(count: int, step: int) -> _Stance | None:
        """Start checks for the next `count` queued designs; the live ones, starting now."""
        nonlocal queue
        index = np.arange(queue, min(n, queue + count))
        queue = index[-1] + 1 if index.size else queue
        q0 = q2_0[index]
        kern = _RatioKernel(designs, index, dyn.dtype)
        c = np.cos(0.5 * q0).astype(dyn.dtype)
        d1c, d1v, k, w, force = dyn.rates(kern, c, np.zeros_like(c))
        start_bad = q0 >= dyn.q2_to
        ratio_bad = ~start_bad & ~(k > 0.0)
        static_bad = ~start_bad & ~ratio_bad & ~(force > dyn.coeffs.mass * dyn.g)
        for mask, code in ((start_bad, FAIL_START), (ratio_bad, FAIL_RATIO),
                           (static_bad, FAIL_STATIC_LOAD)):
            out["status"][index[mask]] = code
            out["q2_takeoff"][index[mask]] = q0[mask]
        live = np.flatnonzero(~(start_bad | ratio_bad | static_bad))
        if live.size == 0:
            return None
        return _Stance(kern.subset(live), c=c[live], v=np.zeros(live.size, dyn.dtype),
                       d1c=d1c[live],
                       d1v=d1v[live], k=k[live], w=w[live], index=index[live],
                       start=np.full(live.size, step), q2_0=q0[live])

    st = None
    while st is None and queue < n:
        st = admit(width, 0)
    if st is None:
        if progress is not None:
            progress(n)
        return
    n_alive, n_dead = st.index.size, 0
    next_timeout = _next_timeout(st, n_steps)
    step = 0
    while True:
        if queue >= n and n_alive <= scalar_tail:
            rows = np.flatnonzero(st.alive)
            _finish_scalar(designs, st.index[rows], st.q2_0[rows], st.c[rows], st.v[rows],
                           step - st.start[rows], dyn, dt, t_max, out)
            break
        step += 1
        c_b, v_b = dyn.rk4(st.kern, st.c, st.v, st.d1c, st.d1v, dt)
        b_c, b_v, k_b, w_b, force_b = dyn.rates(st.kern, c_b, v_b)
        # F = 0 covers both the motor at its zero-torque speed and k <= 0 (F is clipped at 0).
        event = (c_b >= dyn.c_to) | (force_b <= 0.0)
        done = event | ~(v_b > 0.0)  # take-off, stall or NaN
        done &= st.alive
        if done.any():
            rows = np.flatnonzero(done)
            t_a = (step - 1 - st.start[rows]) * dt
            parked.append((*(x[rows] for x in (st.index, event, st.c, st.v, st.d1c, st.d1v,
                                                st.k, st.w, c_b, v_b, k_b, w_b)), t_a))
            st.alive[rows] = False
            n_alive -= rows.size
            n_dead += rows.size
        st.c, st.v, st.d1c, st.d1v, st.k, st.w = c_b, v_b, b_c, b_v, k_b, w_b
        if step >= next_timeout:  # the earliest-started design still in stance hits t_max
            rows = np.flatnonzero(st.alive & (st.start <= step - n_steps))
            _record_timeouts(out, st.index[rows], st.c[rows], st.v[rows], st.q2_0[rows],
                             n_steps * dt)
            st.alive[rows] = False
            n_alive -= rows.size
            n_dead += rows.size
            next_timeout = _next_timeout(st, n_steps)
        if n_alive == 0 and queue >= n:
            break
        if n_dead > COMPACT_FRACTION * st.index.size or n_alive == 0:
            st = st.take(np.flatnonzero(st.alive))
            n_dead = 0
            while queue < n and st.index.size < width:
                fresh = admit(width - st.index.size, step)
                if fresh is not None:
                    st = st.extend(fresh)
            n_alive = st.index.size
            next_timeout = _next_timeout(st, n_steps)
            if progress is not None:
                progress(queue - reported)
                reported = queue
            if n_alive == 0:
                break
    if progress is not None and n > reported:
        progress(n - reported)
    if parked:
        columns = [np.concatenate(col) for col in zip(*parked, strict=True)]
        _finish_parked(dyn, designs, q2_0, dt, out, *columns)


def _next_timeout(st: _Stance, n_steps: int) -> int:
    """The step at which the earliest-started design still in stance reaches t_max."""
    starts = st.start[st.alive]
    return int(starts.min()) + n_steps if starts.size else 2**62


def _record_timeouts(out: dict[str, np.ndarray], index: np.ndarray, c: np.ndarray,
                     v: np.ndarray, q2_0: np.ndarray, t: float) -> None:
    q2_now = -2.0 * np.arccos(np.minimum(c, 1.0))
    finite = np.isfinite(q2_now) & np.isfinite(v)
    out["status"][index] = np.where(finite, FAIL_TIMEOUT, FAIL_NUMERICS)
    out["t_takeoff"][index] = t
    out["q2_takeoff"][index] = np.where(finite, q2_now, q2_0)
    out["com_velocity_takeoff"][index] = np.where(finite, v, 0.0)


def _finish_scalar(designs: DesignBatch, index: np.ndarray, q2_0: np.ndarray, c: np.ndarray,
                   v: np.ndarray, steps_done: np.ndarray, dyn: _BatchDynamics, dt: float,
                   t_max: float, out: dict[str, np.ndarray]) -> None:
    """Finish the last few designs in stance with the scalar loop (same equations and step):
    below ~SCALAR_TAIL designs numpy's per-call overhead costs more than plain Python."""
    coeffs, envelope = dyn.coeffs, dyn.envelope
    y_straight = coeffs.height_c(1.0)
    for j, i in enumerate(index):
        res = _integrate_scalar(_reference_geometry(designs.params(int(i)), coeffs),
                                coeffs.height_c, envelope.torque, envelope.omega_zero,
                                coeffs.mass, y_straight, float(q2_0[j]), dt, t_max, dyn.q2_to,
                                dyn.g, False,
                                resume=(float(c[j]), float(v[j]), int(steps_done[j])))
        out["status"][i] = res.status
        out["t_takeoff"][i] = res.t_takeoff
        out["q2_takeoff"][i] = res.q2_takeoff
        out["com_velocity_takeoff"][i] = res.com_velocity_takeoff
        out["w_takeoff"][i] = res.w_takeoff
        out["height"][i] = res.height
        out["can_jump"][i] = res.can_jump


def _finish_parked(dyn: _BatchDynamics, designs: DesignBatch, q2_0: np.ndarray, dt: float,
                   out: dict[str, np.ndarray], index: np.ndarray, event: np.ndarray,
                   c: np.ndarray, v: np.ndarray, d1c: np.ndarray, d1v: np.ndarray,
                   k: np.ndarray, w: np.ndarray, c_b: np.ndarray, v_b: np.ndarray,
                   k_b: np.ndarray, w_b: np.ndarray, t: np.ndarray) -> None:
    """Classify and record designs that finished within a step (rules of _integrate_scalar):
    state a = (c, v) at time t, state b = (c_b, v_b) at t + dt."""
    mass, g = dyn.coeffs.mass, dyn.g
    y_straight = dyn.coeffs.height_c(1.0)

    def record(sel: np.ndarray, status: np.ndarray | int, t_end: np.ndarray,
               q2: np.ndarray, v_end: np.ndarray) -> None:
        gi = index[sel]
        out["status"][gi] = status
        out["t_takeoff"][gi] = t_end
        out["q2_takeoff"][gi] = q2
        out["com_velocity_takeoff"][gi] = v_end

    finite = np.isfinite(c_b) & np.isfinite(v_b) & np.isfinite(k_b) & np.isfinite(w_b)
    bad = ~finite
    took_off = finite & event
    stalled = finite & ~event  # v_b <= 0
    if bad.any():
        record(bad, FAIL_NUMERICS, t[bad], q2_0[index[bad]], np.zeros(int(bad.sum())))
    if stalled.any():
        record(stalled, FAIL_STALLED, t[stalled] + dt,
               -2.0 * np.arccos(np.minimum(c_b[stalled], 1.0)), v_b[stalled])
    if not took_off.any():
        return
    sub = _RatioKernel(designs, index[took_off], c.dtype)
    ca, va, da_c, da_v = c[took_off], v[took_off], d1c[took_off], d1v[took_off]
    g_a = dyn.margins(ca, w[took_off], k[took_off]).min(axis=0)
    m_b = dyn.margins(c_b[took_off], w_b[took_off], k_b[took_off])
    crossed = m_b.min(axis=0) <= 0.0  # else: a table envelope hit zero torque below omega_zero
    h_e = np.full(ca.shape, dt, dtype=ca.dtype)
    status = np.full(ca.shape, TAKEOFF_MOTOR_SPEED, dtype=np.int64)
    if crossed.any():
        h_e[crossed], status[crossed] = dyn.locate(
            sub.subset(crossed), ca[crossed], va[crossed], da_c[crossed], da_v[crossed],
            g_a[crossed], m_b[:, crossed], dt)
    c_e, v_e = dyn.rk4(sub, ca, va, da_c, da_v, h_e)
    at_angle = status == TAKEOFF_ANGLE
    c_e = np.where(at_angle, dyn.c_to, c_e)
    q2_e = np.where(at_angle, dyn.q2_to, -2.0 * np.arccos(np.minimum(c_e, 1.0)))
    w_to = 0.5 * mass * v_e * v_e + mass * g * dyn.coeffs.height_array(c_e)
    h_jump = w_to / (mass * g) - y_straight
    ok = np.isfinite(w_to) & np.isfinite(q2_e)
    flies = ok & (h_jump > 0.0)
    status = np.where(ok, np.where(flies, status, FAIL_NO_FLIGHT), FAIL_NUMERICS)
    t_a = t[took_off]
    record(took_off, status, np.where(ok, t_a + h_e, t_a),
           np.where(ok, q2_e, q2_0[index[took_off]]), np.where(ok, v_e, 0.0))
    gi = index[took_off]
    out["w_takeoff"][gi] = np.where(flies, w_to, 0.0)
    out["height"][gi] = np.where(flies, h_jump, 0.0)
    out["can_jump"][gi] = flies
