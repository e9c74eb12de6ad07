"""simulate_jump_batch: the simplified explosive-jump model (model/takeoff.py, which states the
equations, the take-off events and the outcome codes) for many designs at once with numpy.

Lock-step fixed-step RK4 over a working set of at most ``chunk_size`` designs; finished designs
leave it and queued ones take their places (the ODE is autonomous: each design keeps its own
clock); the last few designs are handed to the scalar integrator. Same results as
simulate_jump / simulate_jump_scalar_reference (tests/test_takeoff.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import ModelParameterError
from .leg import Leg
from .motor import MotorModel
from .params import BallScrewParams, FixedRatioParams, LegParams, MotorParams
from .takeoff import (
    DEFAULT_TAKEOFF_ANGLE,
    EVENT_ITERATIONS,
    FAIL_NO_FLIGHT,
    FAIL_NUMERICS,
    FAIL_RATIO,
    FAIL_STALLED,
    FAIL_START,
    FAIL_STATIC_LOAD,
    FAIL_TIMEOUT,
    FLOAT64,
    MARGIN_EVENTS,
    STANDARD_GRAVITY,
    TAKEOFF_ANGLE,
    TAKEOFF_MOTOR_SPEED,
    LegCoefficients,
    MotorEnvelope,
    as_motor,
    check_settings,
    integrate_scalar,
    reference_geometry,
)

SCALAR_TAIL = 32  # designs still in stance, none queued: the batch hands them to the scalar loop
COMPACT_FRACTION = 0.05  # share of finished designs that triggers dropping them (batch)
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
    motor_p = as_motor(motor).params  # MotorModel validates the envelope (monotone)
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
    """The stance ODE for many designs (numpy): integrate_scalar's rates/rk4/margin."""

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
        """(3, n): the take-off margins in MARGIN_EVENTS order."""
        return np.stack(((self.c_to - c) * self.angle_scale, 1.0 - np.abs(w) * self.inv_w0, k))

    def locate(self, kern: _RatioKernel, c: np.ndarray, v: np.ndarray, d1c: np.ndarray,
               d1v: np.ndarray, g_a: np.ndarray, m_b: np.ndarray, dt: float
               ) -> tuple[np.ndarray, np.ndarray]:
        """Sub-step length to the margin's zero and the event, as locate_event, vectorized.

        m_b: (3, n) margins at the step's end."""
        lo, hi = np.zeros_like(c), np.full_like(c, dt)
        g_b = m_b.min(axis=0)
        event = m_b.argmin(axis=0)
        g_lo, g_hi = g_a.copy(), g_b.copy()
        f_lo, f_hi = g_a.copy(), g_b
        side = np.zeros(c.shape, dtype=np.int8)
        for _ in range(EVENT_ITERATIONS):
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
        return lo + (hi - lo) * frac, np.asarray(MARGIN_EVENTS)[event]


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
        res = integrate_scalar(reference_geometry(designs.params(int(i)), coeffs),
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
    """Classify and record designs that finished within a step (rules of integrate_scalar):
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
