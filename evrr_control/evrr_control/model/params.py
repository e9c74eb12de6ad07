"""Validated parameter sets of the EVRR-K model (SI units throughout).

Every dataclass is frozen and checks itself in ``__post_init__``; a bad value raises
:class:`ModelParameterError` naming the field and the allowed range.  ``from_mapping`` builds an
instance from one section of a params file and names ``section.key`` in its errors.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from .errors import ModelParameterError

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm

T = TypeVar("T")


# ---------------------------------------------------------------------------- validation helpers
def _real(field: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelParameterError(field, value, "a real number")
    value = float(value)
    if not math.isfinite(value):
        raise ModelParameterError(field, value, "a finite real number")
    return value


def _positive(field: str, value: object) -> float:
    v = _real(field, value)
    if v <= 0.0:
        raise ModelParameterError(field, value, "> 0")
    return v


def _non_negative(field: str, value: object) -> float:
    v = _real(field, value)
    if v < 0.0:
        raise ModelParameterError(field, value, ">= 0")
    return v


def _in_range(field: str, value: object, lo: float, hi: float, *, lo_open: bool = False,
              hi_open: bool = False) -> float:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    allowed = f"a real number in {left}{lo:.6g}, {hi:.6g}{right}"
    try:
        v = _real(field, value)
    except ModelParameterError:
        raise ModelParameterError(field, value, allowed) from None
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        raise ModelParameterError(field, value, allowed)
    return v


def check_knee_angle(field: str, q2: object) -> float:
    """Validate a knee angle: q2 in [-pi, 0] (0 = straight)."""
    return _in_range(field, q2, -math.pi, 0.0)


# ---------------------------------------------------------------------------- mechanism
@dataclass(frozen=True)
class BallScrewParams:
    """Ball screw on a crank (evrr_model.md §3): crank r, frame offset S0, lead Q, offset."""

    r: float
    S0: float
    Q: float
    delta_theta: float = 0.0

    def __post_init__(self) -> None:
        _positive("r", self.r)
        _positive("S0", self.S0)
        _positive("Q", self.Q)
        _in_range("delta_theta", self.delta_theta, -math.pi / 2, math.pi / 2)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], section: str) -> BallScrewParams:
        return from_mapping(cls, mapping, section)


@dataclass(frozen=True)
class FixedRatioParams:
    """A fixed-ratio knee (FRR-K): k = d theta_m / d q2 constant."""

    k: float

    def __post_init__(self) -> None:
        _positive("k", self.k)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], section: str) -> FixedRatioParams:
        return from_mapping(cls, mapping, section)


# ---------------------------------------------------------------------------- leg
@dataclass(frozen=True)
class LegParams:
    """1-DOF platform leg: shank l1 (ankle-knee), thigh l2 (knee-hip), masses m1, m2, m3 (hip).

    a1: shank CoM distance from the ankle, a2: thigh CoM distance from the knee (None -> l/2).
    i1, i2: link rotational inertias about their own CoM (None -> uniform rod m l^2 / 12).
    """

    l1: float
    l2: float
    m1: float
    m2: float
    m3: float
    a1: float | None = None
    a2: float | None = None
    i1: float | None = None
    i2: float | None = None

    def __post_init__(self) -> None:
        l1 = _positive("l1", self.l1)
        l2 = _positive("l2", self.l2)
        _positive("m1", self.m1)
        _positive("m2", self.m2)
        _positive("m3", self.m3)
        if self.a1 is not None:
            _in_range("a1", self.a1, 0.0, l1)
        if self.a2 is not None:
            _in_range("a2", self.a2, 0.0, l2)
        if self.i1 is not None:
            _non_negative("i1", self.i1)
        if self.i2 is not None:
            _non_negative("i2", self.i2)

    @property
    def total_mass(self) -> float:
        return self.m1 + self.m2 + self.m3

    @property
    def com_offsets(self) -> tuple[float, float]:
        """(a1, a2) with the uniform-link defaults resolved."""
        a1 = self.l1 / 2.0 if self.a1 is None else float(self.a1)
        a2 = self.l2 / 2.0 if self.a2 is None else float(self.a2)
        return a1, a2

    @property
    def link_inertias(self) -> tuple[float, float]:
        """(i1, i2) about each link's CoM, uniform-rod defaults m l^2 / 12 resolved."""
        i1 = self.m1 * self.l1**2 / 12.0 if self.i1 is None else float(self.i1)
        i2 = self.m2 * self.l2**2 / 12.0 if self.i2 is None else float(self.i2)
        return i1, i2

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], section: str) -> LegParams:
        return from_mapping(cls, mapping, section)


# ---------------------------------------------------------------------------- motor
@dataclass(frozen=True)
class MotorParams:
    """Knee motor, default TQ-ILM8526 at 72 V (evrr_model.md §5).

    Speeds in rad/s at the motor shaft.  The default envelope is constant torque up to
    omega_break = p_peak / tau_peak, constant power up to omega_high_loss, then a linear decline
    to zero at omega_no_load; the decline is the drive's voltage headroom (bus_voltage against
    back-EMF and an effective phase_resistance).  phase_resistance=None derives the effective
    resistance that makes the voltage limit meet the power limit exactly at omega_high_loss.

    A datasheet envelope may replace the model: envelope_speeds (rad/s, ascending from 0) and
    envelope_torques (N m, non-increasing), linearly interpolated, zero beyond the last speed.
    """

    tau_peak: float = 9.37
    iq_peak: float = 92.0
    kt_override: float | None = None
    p_peak: float = 1500.0
    omega_high_loss: float = 3000.0 * RPM
    omega_no_load: float = 4500.0 * RPM
    rotor_inertia: float = 1.15e-4
    pole_pairs: int = 10
    bus_voltage: float = 72.0
    phase_resistance: float | None = None
    envelope_speeds: tuple[float, ...] | None = None
    envelope_torques: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        tau_peak = _positive("tau_peak", self.tau_peak)
        _positive("iq_peak", self.iq_peak)
        if self.kt_override is not None:
            _positive("kt_override", self.kt_override)
        p_peak = _positive("p_peak", self.p_peak)
        w_high = _positive("omega_high_loss", self.omega_high_loss)
        w_nl = _positive("omega_no_load", self.omega_no_load)
        _non_negative("rotor_inertia", self.rotor_inertia)
        if isinstance(self.pole_pairs, bool) or not isinstance(self.pole_pairs, int) \
                or self.pole_pairs < 1:
            raise ModelParameterError("pole_pairs", self.pole_pairs, "an integer >= 1")
        _positive("bus_voltage", self.bus_voltage)
        if self.phase_resistance is not None:
            _positive("phase_resistance", self.phase_resistance)
        w_break = p_peak / tau_peak
        # Envelope breakpoints must be ordered, otherwise the envelope is not monotone.
        if w_high < w_break:
            raise ModelParameterError(
                "omega_high_loss", self.omega_high_loss,
                f">= omega_break = p_peak/tau_peak = {w_break:.6g} rad/s")
        if w_nl <= w_high:
            raise ModelParameterError(
                "omega_no_load", self.omega_no_load, f"> omega_high_loss = {w_high:.6g} rad/s")
        self._check_table()

    def _check_table(self) -> None:
        speeds, torques = self.envelope_speeds, self.envelope_torques
        if speeds is None and torques is None:
            return
        if speeds is None or torques is None:
            missing = "envelope_speeds" if speeds is None else "envelope_torques"
            raise ModelParameterError(missing, None, "given together with its partner table")
        if len(speeds) != len(torques) or len(speeds) < 2:
            raise ModelParameterError(
                "envelope_torques", torques,
                f"as many entries as envelope_speeds ({len(speeds)}), at least 2")
        s = [_non_negative(f"envelope_speeds[{i}]", v) for i, v in enumerate(speeds)]
        tq = [_non_negative(f"envelope_torques[{i}]", v) for i, v in enumerate(torques)]
        if s[0] != 0.0:
            raise ModelParameterError("envelope_speeds[0]", speeds[0], "0.0 (the table starts "
                                      "at standstill)")
        for i in range(1, len(s)):
            if s[i] <= s[i - 1]:
                raise ModelParameterError(f"envelope_speeds[{i}]", speeds[i],
                                          f"> envelope_speeds[{i - 1}] = {s[i - 1]:.6g}")
            if tq[i] > tq[i - 1]:
                raise ModelParameterError(
                    f"envelope_torques[{i}]", torques[i],
                    f"<= envelope_torques[{i - 1}] = {tq[i - 1]:.6g} (monotone non-increasing)")
        if tq[0] <= 0.0:
            raise ModelParameterError("envelope_torques[0]", torques[0], "> 0")

    @property
    def kt(self) -> float:
        """Torque constant in the drive's convention, N m/A."""
        if self.kt_override is not None:
            return float(self.kt_override)
        return self.tau_peak / self.iq_peak

    @property
    def omega_break(self) -> float:
        return self.p_peak / self.tau_peak

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], section: str) -> MotorParams:
        return from_mapping(cls, mapping, section)


# ---------------------------------------------------------------------------- plant
@dataclass(frozen=True)
class PlantParams:
    """Higher-fidelity platform plant (evrr_model.md §4).

    screw_efficiency: fraction of motor power reaching the joint when the motor drives
        (back-driven: joint torque = k tau_m / efficiency).
    track_viscous (N s/m), track_coulomb (N): friction of the hip's vertical track; the Coulomb
        part is smoothed over +-coulomb_velocity_scale (m/s) so the ODE stays Lipschitz.
    q2_min, q2_max: joint hard stops (rad), stiff unilateral spring-dampers
        (hard_stop_stiffness N m/rad, hard_stop_damping N m s/rad).
    ground_restitution: touchdown impact is an impulse at the foot; 0 = plastic (the foot stays
        down), up to 1 = elastic bounce.
    substeps: RK4 substeps per control period; g: gravity (m/s^2).
    """

    screw_efficiency: float = 0.9
    track_viscous: float = 10.0
    track_coulomb: float = 5.0
    coulomb_velocity_scale: float = 1e-3
    q2_min: float = -2.8
    q2_max: float = -0.05
    hard_stop_stiffness: float = 5000.0
    hard_stop_damping: float = 50.0
    ground_restitution: float = 0.0
    substeps: int = 10
    g: float = 9.81

    def __post_init__(self) -> None:
        _in_range("screw_efficiency", self.screw_efficiency, 0.0, 1.0, lo_open=True)
        _non_negative("track_viscous", self.track_viscous)
        _non_negative("track_coulomb", self.track_coulomb)
        _positive("coulomb_velocity_scale", self.coulomb_velocity_scale)
        q_min = check_knee_angle("q2_min", self.q2_min)
        q_max = check_knee_angle("q2_max", self.q2_max)
        if q_max <= q_min:
            raise ModelParameterError("q2_max", self.q2_max, f"> q2_min = {q_min:.6g} rad")
        _non_negative("hard_stop_stiffness", self.hard_stop_stiffness)
        _non_negative("hard_stop_damping", self.hard_stop_damping)
        _in_range("ground_restitution", self.ground_restitution, 0.0, 1.0)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) \
                or not 1 <= self.substeps <= 10000:
            raise ModelParameterError("substeps", self.substeps, "an integer in [1, 10000]")
        _non_negative("g", self.g)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], section: str) -> PlantParams:
        return from_mapping(cls, mapping, section)


# ---------------------------------------------------------------------------- loading
def from_mapping(cls: type[T], mapping: Mapping[str, Any], section: str) -> T:
    """Build a params dataclass from one params-file section.

    Unknown keys and invalid values raise ModelParameterError naming ``section.key``.
    Lists are converted to tuples (for the envelope tables); ints are accepted for floats.
    """
    if not isinstance(mapping, Mapping):
        raise ModelParameterError(section, mapping, "a mapping of parameter names to values")
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in mapping.items():
        if key not in names:
            raise ModelParameterError(f"{section}.{key}", value, "one of: " + ", ".join(names))
        kwargs[key] = tuple(value) if isinstance(value, list) else value
    try:
        return cls(**kwargs)
    except ModelParameterError as err:
        raise ModelParameterError(f"{section}.{err.field}", err.value, err.allowed) from None
    except TypeError as err:  # a required field is missing
        raise ModelParameterError(section, dict(mapping), f"all required fields ({err})") from None


# ---------------------------------------------------------------------------- presets
def platform_leg() -> LegParams:
    """The 1-DOF platform of the experiment (evrr_model.md §7), 24.93 kg in all."""
    return LegParams(l1=0.42, l2=0.42, m1=3.16, m2=1.77, m3=20.0)


def platform_mechanism() -> BallScrewParams:
    """The platform's EVRR-K: S0 = 259 mm, r = 47 mm, Q = 10 mm."""
    return BallScrewParams(r=0.047, S0=0.259, Q=0.010, delta_theta=0.0)


def fullscale_leg() -> LegParams:
    """The full-scale design study leg (evrr_model.md §8)."""
    return LegParams(l1=0.45, l2=0.45, m1=2.5, m2=5.0, m3=20.0)


def default_motor() -> MotorParams:
    """TQ-ILM8526 at 72 V."""
    return MotorParams()


def default_plant() -> PlantParams:
    return PlantParams()


PLATFORM_1DOF: dict[str, Callable[[], Any]] = {
    "leg": platform_leg,
    "mechanism": platform_mechanism,
    "motor": default_motor,
    "plant": default_plant,
}
