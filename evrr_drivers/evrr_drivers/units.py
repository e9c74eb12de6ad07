"""Elmo unit conversion, in one place.

Target torque (0x6071) and current actual (0x6078) are INTEGER16 per-mille of the motor rated
current (0x6075, UNSIGNED32 in mA); position actual (0x6064) is INTEGER32 encoder counts
(2**encoder_bits per motor revolution, wrapping); velocity actual (0x606C) is INTEGER32
counts/s. SI (A, rad, rad/s) everywhere else.

The drive-layer error types live here (the lowest module of the package) and are re-exported by
evrr_drivers.drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

INT16_MIN, INT16_MAX = -(2**15), 2**15 - 1
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
UINT32_MAX = 2**32 - 1
TWO_PI = 2.0 * math.pi

RATED_CURRENT_RANGE_A = (0.001, 1000.0)
ENCODER_BITS_RANGE = (8, 30)


class DriveError(RuntimeError):
    """The drive or the bus failed at run time (no answer, rejected transition, ...)."""


class DriveConfigError(ValueError):
    """A drive configuration value is invalid; the message names the field and allowed range.
    A CLI exits with code 2 on it."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid drive config {field} = {value!r}: allowed {allowed}")


def wrap_int32(value: int) -> int:
    """Two's-complement wrap into INTEGER32 (what a position counter does)."""
    return ((int(value) - INT32_MIN) & UINT32_MAX) + INT32_MIN


def counts_delta(new: int, old: int) -> int:
    """Wrap-aware difference of two INTEGER32 position readings."""
    return wrap_int32(int(new) - int(old))


def _clamp(value: int, lo: int, hi: int) -> int:
    return lo if value < lo else hi if value > hi else value


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r} is not finite; cannot convert to drive units")
    return v


@dataclass(frozen=True)
class ElmoUnits:
    """Conversion between SI and Elmo object units.

    rated_current_a: motor rated current (0x6075 holds it in mA), in [0.001, 1000] A.
    encoder_bits: counts per motor revolution = 2**encoder_bits, in [8, 30].
    """

    rated_current_a: float
    encoder_bits: int = 18

    def __post_init__(self) -> None:
        rc = self.rated_current_a
        lo, hi = RATED_CURRENT_RANGE_A
        if isinstance(rc, bool) or not isinstance(rc, int | float) or not math.isfinite(rc) \
                or not lo <= rc <= hi:
            raise DriveConfigError("rated_current_a", rc, f"a number in [{lo:g}, {hi:g}] A")
        bits = self.encoder_bits
        blo, bhi = ENCODER_BITS_RANGE
        if isinstance(bits, bool) or not isinstance(bits, int) or not blo <= bits <= bhi:
            raise DriveConfigError("encoder_bits", bits, f"an integer in [{blo}, {bhi}]")
        # Cached scale factors (the conversions run every 1 ms).
        cpr = 2**bits
        object.__setattr__(self, "_permille_per_amp", 1000.0 / float(rc))
        object.__setattr__(self, "_amp_per_permille", float(rc) / 1000.0)
        object.__setattr__(self, "_counts_per_rad", cpr / TWO_PI)
        object.__setattr__(self, "_rad_per_count", TWO_PI / cpr)

    # -- derived --------------------------------------------------------------------------
    @property
    def rated_current_ma(self) -> int:
        """0x6075 value (UNSIGNED32, mA)."""
        return round(self.rated_current_a * 1000.0)

    @property
    def counts_per_rev(self) -> int:
        return 2**self.encoder_bits

    @property
    def max_current_a(self) -> float:
        """Largest current an INTEGER16 per-mille value can express."""
        return INT16_MAX * self._amp_per_permille  # type: ignore[attr-defined]

    @classmethod
    def from_rated_current_ma(cls, rated_ma: int, encoder_bits: int = 18) -> ElmoUnits:
        if isinstance(rated_ma, bool) or not isinstance(rated_ma, int) \
                or not 1 <= rated_ma <= UINT32_MAX:
            raise DriveConfigError("rated_current_ma (0x6075)", rated_ma,
                                   f"an integer in [1, {UINT32_MAX}] mA")
        return cls(rated_ma / 1000.0, encoder_bits)

    def check_representable(self, field: str, current_a: float) -> None:
        """Raise DriveConfigError if current_a does not fit INTEGER16 per-mille of rated current
        (a config whose units do not add up, e.g. a 92 A peak with a 1 A rated current)."""
        if not math.isfinite(current_a) or abs(current_a) > self.max_current_a:
            raise DriveConfigError(
                field, current_a,
                f"|value| <= {self.max_current_a:.6g} A (32767 per-mille of rated current "
                f"{self.rated_current_a:g} A)")

    # -- current ----------------------------------------------------------------------------
    def amps_to_permille(self, iq: float) -> int:
        """A -> per-mille of rated current, rounded, clamped to INTEGER16. Non-finite -> ValueError."""
        p = round(_finite("iq", iq) * self._permille_per_amp)  # type: ignore[attr-defined]
        return _clamp(p, INT16_MIN, INT16_MAX)

    def permille_to_amps(self, p: int) -> float:
        return int(p) * self._amp_per_permille  # type: ignore[attr-defined]

    # -- position ---------------------------------------------------------------------------
    def rad_to_counts(self, theta: float) -> int:
        """Motor angle (rad) -> INTEGER32 counts, wrapping like the drive's position counter."""
        return wrap_int32(round(_finite("theta", theta) * self._counts_per_rad))  # type: ignore[attr-defined]

    def counts_to_rad(self, c: int) -> float:
        return int(c) * self._rad_per_count  # type: ignore[attr-defined]

    # -- velocity ---------------------------------------------------------------------------
    def rad_s_to_counts_s(self, w: float) -> int:
        """rad/s -> counts/s, rounded, clamped (not wrapped) to INTEGER32."""
        v = round(_finite("omega", w) * self._counts_per_rad)  # type: ignore[attr-defined]
        return _clamp(v, INT32_MIN, INT32_MAX)

    def counts_s_to_rad_s(self, v: int) -> float:
        return int(v) * self._rad_per_count  # type: ignore[attr-defined]


class PositionUnwrapper:
    """Multi-turn position from wrapping INTEGER32 readings (counts since the first reading
    plus that reading), for runs longer than the counter's range."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._total = 0

    def update(self, raw: int) -> int:
        raw = int(raw)
        last = self._last
        if last is None:
            self._total = raw
        else:  # counts_delta inlined (every axis, every period)
            self._total += ((raw - last - INT32_MIN) & UINT32_MAX) + INT32_MIN
        self._last = raw
        return self._total


__all__ = [
    "DriveConfigError",
    "DriveError",
    "ElmoUnits",
    "PositionUnwrapper",
    "counts_delta",
    "wrap_int32",
]
