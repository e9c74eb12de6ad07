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
  time series; plain-float RK4 loop (integrate_scalar).
- simulate_jump_scalar_reference: the same loop fed by closed-form primitives written with
  ``math`` only (no numpy): the benchmark baseline.
- simulate_jump_batch (model/takeoff_batch.py): many designs in lock-step with numpy (what the
  optimizer uses); designs leave the working arrays as they finish and queued designs take
  their places; float64 by default (agrees with the others to ~1e-14 m), float32 on request
  (screening, ~1e-5 m).
This module holds the equations' closed-form primitives (scalar and array forms, shared with the
batch) and the scalar integrator.
All use the same fixed-step RK4; halving dt from 5e-4 s changes H by under 0.25 mm.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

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
MARGIN_EVENTS = (TAKEOFF_ANGLE, TAKEOFF_MOTOR_SPEED, TAKEOFF_RATIO_ZERO)  # margins' order
EVENT_ITERATIONS = 12  # regula falsi steps locating take-off within the last RK4 step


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


def as_motor(motor: MotorModel | MotorParams) -> MotorModel:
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


def integrate_scalar(geometry: Geometry, height_c: Callable[[float], float],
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
                h_e, status = locate_event(margin_after, g_a, g_b, margin(c_b, w_b, k_b)[1],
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


def locate_event(margin_after: Callable[[float], tuple[float, int]], g_a: float,
                   g_b: float, event_b: int, dt: float) -> tuple[float, int]:
    """Sub-step length h in (0, dt] where the margin crosses zero (Illinois regula falsi) and
    the event that crossed (the smallest margin at the closest point past the crossing)."""
    lo, hi, g_lo, g_hi, event = 0.0, dt, g_a, g_b, event_b
    f_lo, f_hi, side = g_a, g_b, 0
    for _ in range(EVENT_ITERATIONS):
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
    leg_m, motor_m = _as_leg(leg), as_motor(motor)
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
        return integrate_scalar(geometry, height_c, torque, zero_torque_speed(motor_m.params),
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
    geometry = reference_geometry(design, coeffs)
    try:
        return integrate_scalar(geometry, coeffs.height_c, envelope.torque,
                                 envelope.omega_zero, coeffs.mass, coeffs.height_c(1.0), q2_0,
                                 dt, t_max, q2_takeoff, g, False)
    except (ZeroDivisionError, OverflowError) as err:
        return JumpResult(False, 0.0, 0.0, 0.0, q2_0, 0.0,
                          status_reason(FAIL_NUMERICS) + f" ({err})", status=FAIL_NUMERICS)


def reference_geometry(design: BallScrewParams | FixedRatioParams,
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
