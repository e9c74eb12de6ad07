"""Leg kinematics (evrr_model.md §4) for general l1, l2 against independent constructions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from evrr_control.model import Leg, LegParams, fullscale_leg, platform_leg
from hypothesis import given, settings
from hypothesis import strategies as st

length = st.floats(0.15, 0.6)
mass = st.floats(0.2, 30.0)
fraction = st.floats(0.05, 0.95)
knee = st.floats(-2.9, -0.05)


@st.composite
def legs(draw):
    l1, l2 = draw(length), draw(length)
    return LegParams(l1=l1, l2=l2, m1=draw(mass), m2=draw(mass), m3=draw(mass),
                     a1=draw(fraction) * l1, a2=draw(fraction) * l2)


def geometry(p: LegParams, q2: float):
    """Points by construction: ankle at 0, hip above it, knee from the law of cosines."""
    a1, a2 = p.com_offsets
    h = math.sqrt(p.l1**2 + p.l2**2 - 2 * p.l1 * p.l2 * math.cos(math.pi + q2))
    phi1 = math.acos((p.l1**2 + h**2 - p.l2**2) / (2 * p.l1 * h))  # shank from the vertical
    knee_pt = np.array([p.l1 * math.sin(phi1), p.l1 * math.cos(phi1)])
    hip = np.array([0.0, h])
    shank_com = knee_pt * a1 / p.l1
    thigh_com = knee_pt + (hip - knee_pt) * a2 / p.l2
    thigh_angle = math.atan2(knee_pt[0] - hip[0], hip[1] - knee_pt[1])
    return shank_com, thigh_com, hip, phi1, thigh_angle


def com_by_construction(p: LegParams, q2: float) -> float:
    s, t, hip, _, _ = geometry(p, q2)
    return (p.m1 * s[1] + p.m2 * t[1] + p.m3 * hip[1]) / p.total_mass


@settings(max_examples=60, deadline=None)
@given(legs(), knee)
def test_com_height_matches_geometric_construction(p, q2):
    leg = Leg(p)
    assert leg.com_height(q2) == pytest.approx(com_by_construction(p, q2), rel=1e-9)
    assert leg.hip_height(q2) == pytest.approx(geometry(p, q2)[2][1], rel=1e-12)
    phi1, phi2 = leg.link_angles(q2)
    assert phi1 + phi2 == pytest.approx(-q2, abs=1e-12)
    assert phi1 == pytest.approx(geometry(p, q2)[3], abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(legs(), knee)
def test_jacobian_is_finite_difference_of_com_height(p, q2):
    leg = Leg(p)
    eps = 1e-6
    fd = (com_by_construction(p, q2 + eps) - com_by_construction(p, q2 - eps)) / (2 * eps)
    assert leg.com_jacobian(q2) == pytest.approx(fd, rel=1e-6, abs=1e-8)


@settings(max_examples=60, deadline=None)
@given(legs(), knee)
def test_jacobian_derivative_is_finite_difference_of_jacobian(p, q2):
    leg = Leg(p)
    eps = 1e-6
    fd = (leg.com_jacobian(q2 + eps) - leg.com_jacobian(q2 - eps)) / (2 * eps)
    assert leg.com_jacobian_derivative(q2) == pytest.approx(fd, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("p", [platform_leg(), fullscale_leg()])
def test_symmetric_leg_closed_form(p):
    leg = Leg(p)
    q = np.linspace(-3.0, 0.0, 301)
    M = p.total_mass
    C = p.l1 / 2 * p.m1 + (p.l1 + p.l2 / 2) * p.m2 + (p.l1 + p.l2) * p.m3
    assert np.allclose(leg.com_height(q), C * np.cos(q / 2) / M, rtol=1e-12)
    assert np.allclose(leg.com_jacobian(q), -(C / (2 * M)) * np.sin(q / 2), atol=1e-13)
    assert np.allclose(leg.com_jacobian_derivative(q), -(C / (4 * M)) * np.cos(q / 2),
                       atol=1e-12)
    assert leg.com_height_straight == pytest.approx(C / M)
    assert np.all(leg.com_jacobian(q[:-1]) > 0)  # extension raises the CoM


def test_transmission_ratio_is_inverse_jacobian_and_safe_when_straight():
    leg = Leg(platform_leg())
    q = np.array([-2.5, -1.0, -0.2])
    assert np.allclose(leg.transmission_ratio(q) * leg.com_jacobian(q), 1.0)
    assert leg.transmission_ratio(0.0) == math.inf
    arr = leg.transmission_ratio(np.array([0.0, -1.0]))
    assert arr[0] == np.inf and np.isfinite(arr[1])


@settings(max_examples=40, deadline=None)
@given(legs(), knee, st.floats(0.0, 0.2), st.floats(0.0, 0.2))
def test_plant_terms_match_kinetic_energy_by_construction(p, q2, i1, i2):
    """m_link = 2 KE / q2_dot^2 from finite-difference point velocities and link rotation."""
    p = LegParams(p.l1, p.l2, p.m1, p.m2, p.m3, p.a1, p.a2, i1=i1, i2=i2)
    leg = Leg(p)
    eps = 1e-6
    gp, gm = geometry(p, q2 + eps), geometry(p, q2 - eps)
    ke = 0.0
    for m, k in ((p.m1, 0), (p.m2, 1), (p.m3, 2)):
        v = (gp[k] - gm[k]) / (2 * eps)
        ke += 0.5 * m * float(v @ v)
    ke += 0.5 * i1 * ((gp[3] - gm[3]) / (2 * eps)) ** 2
    ke += 0.5 * i2 * ((gp[4] - gm[4]) / (2 * eps)) ** 2
    ycom, J, Jp, h, hp, m_link, dm_link = leg.plant_terms(q2)
    assert m_link == pytest.approx(2 * ke, rel=1e-5)
    assert (ycom, J, Jp, h) == pytest.approx(
        (leg.com_height(q2), leg.com_jacobian(q2), leg.com_jacobian_derivative(q2),
         leg.hip_height(q2)), rel=1e-10, abs=1e-12)
    assert hp == pytest.approx((leg.hip_height(q2 + eps) - leg.hip_height(q2 - eps)) / (2 * eps),
                               rel=1e-6, abs=1e-9)
    fd = (leg.plant_terms(q2 + eps)[5] - leg.plant_terms(q2 - eps)[5]) / (2 * eps)
    assert dm_link == pytest.approx(fd, rel=1e-5, abs=1e-7)
    m_gen, dm_gen = leg.generalized_inertia(q2)
    assert (m_gen, dm_gen) == pytest.approx((m_link, dm_link), rel=1e-10, abs=1e-12)


def test_vectorized_equals_scalar():
    leg = Leg(LegParams(0.3, 0.5, 2.0, 3.0, 10.0, a1=0.1))
    q = np.linspace(-3.0, -0.01, 13)
    for fn in (leg.com_height, leg.com_jacobian, leg.com_jacobian_derivative, leg.hip_height):
        assert np.allclose(fn(q), [fn(float(x)) for x in q], rtol=1e-13, atol=1e-14)
    assert isinstance(leg.com_height(-1.0), float)


def test_uniform_link_defaults():
    p = LegParams(0.4, 0.5, 2.0, 3.0, 10.0)
    assert p.com_offsets == (0.2, 0.25)
    assert p.link_inertias == pytest.approx((2.0 * 0.16 / 12, 3.0 * 0.25 / 12))
    assert p.total_mass == 15.0
