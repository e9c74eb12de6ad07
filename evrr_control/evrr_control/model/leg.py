"""Leg kinematics of the 1-DOF platform for general l1, l2 (evrr_model.md §4).

Geometry: the ankle sits at the origin, the hip directly above it on the vertical track at height
h(q2); only the knee is actuated.  The knee interior angle is pi + q2, so

    h^2 = l1^2 + l2^2 + 2 l1 l2 cos(q2).

phi1 (shank) and phi2 (thigh) are the links' angles from the vertical, phi1 + phi2 = -q2, with

    sin(phi1) = -l2 sin(q2)/h, cos(phi1) = (l1 + l2 cos q2)/h,
    sin(phi2) = -l1 sin(q2)/h, cos(phi2) = (l2 + l1 cos q2)/h,

(knee forward of the track, x > 0).  All derivatives below are analytic:
phi1' = -l2 cos(phi2)/h, phi2' = -l1 cos(phi1)/h.  For l1 = l2 the links make -q2/2 with the
vertical and y_CoM = C cos(q2/2)/M.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction
from types import ModuleType
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .mechanism import Value, is_scalar
from .params import LegParams


class PlantCoefficients(NamedTuple):
    """Leg.plant_coefficients(): the leg's plant terms as polynomials in e = 1 + cos(q2)."""

    L12: float  # l1 l2
    H0: float  # h^2 = H0 + H1 e
    H1: float
    P0: float  # P = P0 + Ps e
    Ps: float
    K1: float  # Ps + m3 L12
    K2: float  # K1 + Ps
    m3: float
    N0: float  # N = N0 + N1 e + N2 e^2 + N3 e^3
    N1: float
    N2: float
    N3: float


def _poly_mul(a: list[Fraction], b: list[Fraction]) -> list[Fraction]:
    out = [Fraction(0)] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def _poly_add(a: list[Fraction], b: list[Fraction]) -> list[Fraction]:
    n = max(len(a), len(b))
    return [(a[i] if i < len(a) else 0) + (b[i] if i < len(b) else 0) for i in range(n)]


def _poly_scale(k: Fraction, a: list[Fraction]) -> list[Fraction]:
    return [k * x for x in a]


class Leg:
    """y_CoM(q2), J = dy_CoM/dq2, J' = dJ/dq2, lambda = 1/J, and the terms the plant needs."""

    def __init__(self, params: LegParams) -> None:
        self.params = params
        self.l1, self.l2 = float(params.l1), float(params.l2)
        self.m1, self.m2, self.m3 = float(params.m1), float(params.m2), float(params.m3)
        self.a1, self.a2 = params.com_offsets
        self.i1, self.i2 = params.link_inertias
        self.total_mass = params.total_mass

    # -- core kinematics, written once for math (scalars) and numpy (arrays) ---------------
    def _kin(self, q2, xp: ModuleType):
        l1, l2 = self.l1, self.l2
        cq, sq = xp.cos(q2), xp.sin(q2)
        h = xp.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * cq)
        ih = 1.0 / h
        s1 = -l2 * sq * ih
        c1 = (l1 + l2 * cq) * ih
        s2 = -l1 * sq * ih
        c2 = (l2 + l1 * cq) * ih
        p1 = -l2 * c2 * ih  # dphi1/dq2
        p2 = -l1 * c1 * ih  # dphi2/dq2
        hp = -l1 * l2 * sq * ih
        p1p = l2 * (s2 * p2 * h + c2 * hp) * ih * ih
        p2p = l1 * (s1 * p1 * h + c1 * hp) * ih * ih
        return h, s1, c1, s2, c2, p1, p2, hp, p1p, p2p

    def _xp(self, q2) -> tuple[object, ModuleType]:
        if is_scalar(q2):
            return float(q2), math
        return np.asarray(q2, dtype=float), np

    # -- public API -------------------------------------------------------------------------
    def link_angles(self, q2: ArrayLike) -> tuple[Value, Value]:
        """(phi1, phi2): shank and thigh angles from the vertical, rad."""
        q, xp = self._xp(q2)
        _, s1, c1, s2, c2, *_ = self._kin(q, xp)
        atan2 = math.atan2 if xp is math else np.arctan2
        return atan2(s1, c1), atan2(s2, c2)

    def hip_height(self, q2: ArrayLike) -> Value:
        """Hip height above the ankle, m."""
        q, xp = self._xp(q2)
        l1, l2 = self.l1, self.l2
        return xp.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * xp.cos(q))

    def com_height(self, q2: ArrayLike) -> Value:
        """y_CoM above the ankle, m."""
        q, xp = self._xp(q2)
        h, _, c1, _, c2, *_ = self._kin(q, xp)
        return (self.m1 * self.a1 * c1 + self.m2 * (self.l1 * c1 + self.a2 * c2)
                + self.m3 * h) / self.total_mass

    def com_jacobian(self, q2: ArrayLike) -> Value:
        """J = dy_CoM/dq2, m/rad (> 0 for q2 < 0)."""
        q, xp = self._xp(q2)
        _, s1, _, s2, _, p1, p2, hp, _, _ = self._kin(q, xp)
        y1p = -self.a1 * s1 * p1
        y2p = -self.l1 * s1 * p1 - self.a2 * s2 * p2
        return (self.m1 * y1p + self.m2 * y2p + self.m3 * hp) / self.total_mass

    def com_jacobian_derivative(self, q2: ArrayLike) -> Value:
        """J' = dJ/dq2, m/rad^2."""
        q, xp = self._xp(q2)
        _, s1, c1, s2, c2, p1, p2, _, p1p, p2p = self._kin(q, xp)
        u1 = c1 * p1 * p1 + s1 * p1p  # -(d^2 cos(phi1)/dq2^2)
        u2 = c2 * p2 * p2 + s2 * p2p
        y1pp = -self.a1 * u1
        y2pp = -self.l1 * u1 - self.a2 * u2
        hpp = -self.l1 * u1 - self.l2 * u2
        return (self.m1 * y1pp + self.m2 * y2pp + self.m3 * hpp) / self.total_mass

    def transmission_ratio(self, q2: ArrayLike) -> Value:
        """lambda = 1/J (rad/m); inf where J = 0 (the straight leg), never a division error."""
        J = self.com_jacobian(q2)
        if is_scalar(J):
            return math.inf if J == 0.0 else 1.0 / J
        with np.errstate(divide="ignore"):
            return np.where(J == 0.0, np.inf, 1.0 / np.where(J == 0.0, 1.0, J))

    @property
    def com_height_straight(self) -> float:
        """y_CoM,s: CoM height with the leg straight (q2 = 0)."""
        return float(self.com_height(0.0))

    def generalized_inertia(self, q2: ArrayLike) -> tuple[Value, Value]:
        """Stance inertia of the links about q2 (ankle fixed) and its derivative d/dq2.

        m(q2) = sum m_i |dp_i/dq2|^2 + i1 phi1'^2 + i2 phi2'^2 (vertical and horizontal CoM
        motion and link rotation; the torso moves only vertically).  No rotor term.
        """
        q, xp = self._xp(q2)
        terms = self._inertia_terms(q, xp)
        return terms[5], terms[6]

    # -- plant support ----------------------------------------------------------------------
    def _inertia_terms(self, q, xp: ModuleType):
        l1, a1, a2, l2 = self.l1, self.a1, self.a2, self.l2
        m1, m2, m3, i1, i2 = self.m1, self.m2, self.m3, self.i1, self.i2
        h, s1, c1, s2, c2, p1, p2, hp, p1p, p2p = self._kin(q, xp)
        u1 = c1 * p1 * p1 + s1 * p1p
        u2 = c2 * p2 * p2 + s2 * p2p
        w1 = -s1 * p1 * p1 + c1 * p1p  # d^2 sin(phi1)/dq2^2
        w2 = -s2 * p2 * p2 + c2 * p2p
        y1p = -a1 * s1 * p1
        y1pp = -a1 * u1
        x1p = a1 * c1 * p1
        x1pp = a1 * w1
        y2p = -l1 * s1 * p1 - a2 * s2 * p2
        y2pp = -l1 * u1 - a2 * u2
        x2p = l1 * c1 * p1 - a2 * c2 * p2
        x2pp = l1 * w1 - a2 * w2
        hpp = -l1 * u1 - l2 * u2
        inv_m = 1.0 / self.total_mass
        ycom = (m1 * a1 * c1 + m2 * (l1 * c1 + a2 * c2) + m3 * h) * inv_m
        J = (m1 * y1p + m2 * y2p + m3 * hp) * inv_m
        m_link = (m1 * (x1p * x1p + y1p * y1p) + m2 * (x2p * x2p + y2p * y2p) + m3 * hp * hp
                  + i1 * p1 * p1 + i2 * p2 * p2)
        dm_link = 2.0 * (m1 * (x1p * x1pp + y1p * y1pp) + m2 * (x2p * x2pp + y2p * y2pp)
                         + m3 * hp * hpp + i1 * p1 * p1p + i2 * p2 * p2p)
        Jp = (m1 * y1pp + m2 * y2pp + m3 * hpp) * inv_m
        return ycom, J, Jp, h, hp, m_link, dm_link

    def plant_terms(self, q2: float) -> tuple[float, float, float, float, float, float, float]:
        """Scalar (y_CoM, J, J', h, h', m_link, dm_link/dq2) in one pass, for the plant."""
        return self.make_plant_terms()(float(q2))

    def make_plant_terms(self) -> Callable[[float], tuple[float, ...]]:
        """A fast scalar function q2 -> (y_CoM, J, J', h, h', m_link, dm_link/dq2).

        Compact closed form of the same quantities (constants bound once; ~70 float operations),
        for the 1 kHz plant.  With H = h^2, u = l2 + l1 cos q2, v = l1 + l2 cos q2:
        phi1' = -l2 u / H, phi2' = -l1 v / H, and the stance inertia of the links is
        m_link = A1 phi1'^2 + A2 phi2'^2 - 2 A12 cos(q2) phi1' phi2' + m3 h'^2, with
        A1 = m1 a1^2 + i1 + m2 l1^2 (the shank turns about the ankle, the knee point carries
        the thigh), A2 = m2 a2^2 + i2, A12 = m2 l1 a2.  M y_CoM = (B1 v + B2 u)/h + m3 h with
        B1 = m1 a1 + m2 l1, B2 = m2 a2.
        """
        l1, l2, a1, a2 = self.l1, self.l2, self.a1, self.a2
        m1, m2, m3, i1, i2 = self.m1, self.m2, self.m3, self.i1, self.i2
        inv_m = 1.0 / self.total_mass
        L0 = l1 * l1 + l2 * l2
        L12 = l1 * l2
        A1 = m1 * a1 * a1 + i1 + m2 * l1 * l1
        A2 = m2 * a2 * a2 + i2
        c_uu = A1 * l2 * l2  # N = c_uu u^2 + c_vv v^2 - c_uv cos(q) u v + c_ss sin(q)^2 H
        c_vv = A2 * l1 * l1
        c_uv = 2.0 * m2 * l1 * a2 * L12
        c_ss = m3 * L12 * L12
        B1 = m1 * a1 + m2 * l1
        B2 = m2 * a2
        Bs = B1 * l2 + B2 * l1
        cos, sin, sqrt = math.cos, math.sin, math.sqrt

        def terms(q: float) -> tuple[float, float, float, float, float, float, float]:
            cq = cos(q)
            sq = sin(q)
            H = L0 + 2.0 * L12 * cq
            h = sqrt(H)
            iH = 1.0 / H
            ih = 1.0 / h
            ih3 = ih * iH
            Hp = -2.0 * L12 * sq
            Hpp = -2.0 * L12 * cq
            u = l2 + l1 * cq
            v = l1 + l2 * cq
            up = -l1 * sq
            vp = -l2 * sq
            P = B1 * v + B2 * u
            Pp = -Bs * sq
            Ppp = -Bs * cq
            ycom = (P * ih + m3 * h) * inv_m
            J = (Pp * ih - 0.5 * P * Hp * ih3 + 0.5 * m3 * Hp * ih) * inv_m
            Jp = (Ppp * ih - (Pp * Hp + 0.5 * P * Hpp) * ih3 + 0.75 * P * Hp * Hp * ih3 * iH
                  + 0.5 * m3 * (Hpp * ih - 0.5 * Hp * Hp * ih3)) * inv_m
            hp = 0.5 * Hp * ih
            uv = u * v
            N = c_uu * u * u + c_vv * v * v - c_uv * cq * uv + c_ss * sq * sq * H
            Np = (2.0 * (c_uu * u * up + c_vv * v * vp)
                  - c_uv * (-sq * uv + cq * (up * v + u * vp))
                  + c_ss * sq * (2.0 * cq * H + sq * Hp))
            iH2 = iH * iH
            m_link = N * iH2
            dm_link = (Np - 2.0 * N * Hp * iH) * iH2
            return ycom, J, Jp, h, hp, m_link, dm_link

        return terms

    def plant_coefficients(self) -> PlantCoefficients:
        """The same quantities as make_plant_terms, as constants of polynomials in
        e = 1 + cos(q2), for the plant's fused right-hand side (PlatformPlant).

        With dH/de, d^2/de^2 written out (de/dq2 = -sin q2):  H = h^2 = H0 + H1 e,
        P = P0 + Ps e (P as in make_plant_terms), M y_CoM = f(e) = (P + m3 H)/h,
        f'(e) = (K1 - L12 P/H)/h, f''(e) = -L12 (K2 - 3 L12 P/H)/(h H), so
        M J = -sin(q2) f', M J' = sin(q2)^2 f'' - cos(q2) f', h' = -L12 sin(q2)/h;
        m_link = N(e)/H^2 with the cubic N(e) = N0 + N1 e + N2 e^2 + N3 e^3 and
        dm_link/dq2 = sin(q2) (4 L12 N/H - N'(e))/H^2.

        Why e and not cos(q2): for l1 = l2, H, P and N vanish at full flexion (e -> 0); in e
        their constant terms are exactly zero, so they keep full relative precision there
        (1 + cos q2 is exact for cos q2 <= -0.5), where a cubic in cos(q2) cancels (a relative
        error of 1e-14 in N at q2 = -2.8).  The coefficients are computed exactly (fractions)
        from the leg's floats and rounded once.
        """
        F = Fraction
        l1, l2, a1, a2 = F(self.l1), F(self.l2), F(self.a1), F(self.a2)
        m1, m2, m3, i1, i2 = F(self.m1), F(self.m2), F(self.m3), F(self.i1), F(self.i2)
        L12 = l1 * l2
        d21 = l2 - l1
        A1 = m1 * a1 * a1 + i1 + m2 * l1 * l1
        A2 = m2 * a2 * a2 + i2
        c_uu, c_vv = A1 * l2 * l2, A2 * l1 * l1
        c_uv, c_ss = 2 * m2 * l1 * a2 * L12, m3 * L12 * L12
        B1, B2 = m1 * a1 + m2 * l1, m2 * a2
        # make_plant_terms' u, v, cos, sin^2 and H as polynomials in e (lowest power first)
        u, v, c = [d21, l1], [-d21, l2], [F(-1), F(1)]
        s2, H = [F(0), F(2), F(-1)], [d21 * d21, 2 * L12]
        N = _poly_add(_poly_add(_poly_scale(c_uu, _poly_mul(u, u)),
                                _poly_scale(c_vv, _poly_mul(v, v))),
                      _poly_add(_poly_scale(-c_uv, _poly_mul(c, _poly_mul(u, v))),
                                _poly_scale(c_ss, _poly_mul(s2, H))))
        N += [F(0)] * (4 - len(N))
        P = _poly_add(_poly_scale(B1, v), _poly_scale(B2, u))
        K1 = P[1] + m3 * L12
        return PlantCoefficients(
            L12=float(L12), H0=float(H[0]), H1=float(H[1]), P0=float(P[0]), Ps=float(P[1]),
            K1=float(K1), K2=float(K1 + P[1]), m3=float(m3),
            N0=float(N[0]), N1=float(N[1]), N2=float(N[2]), N3=float(N[3]))

    def __repr__(self) -> str:
        return f"Leg({self.params!r})"
