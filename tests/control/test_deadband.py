"""Deadband model (Eq. 9-16, 29): continuity, monotonicity, exact inverse, regressor, projection."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneuservo.control import deadband as db

powers = st.sampled_from(db.POWERS)
dvals = st.floats(0.05, 2.0)
b0s = st.floats(-1.0, 1.0)


def _slope(u, dn, dp, b0, n, h=1e-7):
    return (db.forward(u + h, dn, dp, b0, n) - db.forward(u - h, dn, dp, b0, n)) / (2 * h)


@settings(deadline=None, max_examples=150)
@given(dn=dvals, dp=dvals, b0=b0s, n=powers)
def test_c1_continuity_at_both_boundaries(dn, dp, b0, n):
    # value: the one-sided limits meet at ±d, and equal b0 ∓ d/n (steepness y = d/n)
    for d, sgn in ((dn, -1.0), (dp, 1.0)):
        u0 = sgn * d
        left = db.forward(u0 - 1e-12 * d, dn, dp, b0, n)
        right = db.forward(u0 + 1e-12 * d, dn, dp, b0, n)
        assert left == pytest.approx(right, abs=1e-9)
        assert db.forward(u0, dn, dp, b0, n) == pytest.approx(b0 + sgn * d / n, abs=1e-12)
        # slope: one-sided difference quotients both tend to 1
        h = 1e-6 * d
        sl = (db.forward(u0, dn, dp, b0, n) - db.forward(u0 - h, dn, dp, b0, n)) / h
        sr = (db.forward(u0 + h, dn, dp, b0, n) - db.forward(u0, dn, dp, b0, n)) / h
        assert sl == pytest.approx(1.0, abs=1e-4 * n)
        assert sr == pytest.approx(1.0, abs=1e-4 * n)


def test_power5_matches_paper_coefficients():
    # Eq. 11-13: b2 = 1/(5 d^4), linear offset 4/5 d
    d = 0.354
    for u in (0.1, 0.2, 0.35):
        assert db.forward(u, 0.5, d, 0.0, 5) == pytest.approx(u**5 / (5 * d**4), rel=1e-14)
    assert db.forward(1.0, 0.5, d, 0.0, 5) == pytest.approx(1.0 - 0.8 * d, rel=1e-14)
    assert db.forward(-1.0, 0.5, d, 0.0, 5) == pytest.approx(-1.0 + 0.8 * 0.5, rel=1e-14)


@settings(deadline=None, max_examples=150)
@given(dn=dvals, dp=dvals, b0=b0s, n=powers, u1=st.floats(-5, 5), u2=st.floats(-5, 5))
def test_monotone(dn, dp, b0, n, u1, u2):
    lo, hi = min(u1, u2), max(u1, u2)
    assert db.forward(lo, dn, dp, b0, n) <= db.forward(hi, dn, dp, b0, n)
    if hi - lo > 1e-3 and (hi > 0.2 * dp or lo < -0.2 * dn):  # strict where not lost to rounding
        assert db.forward(lo, dn, dp, b0, n) < db.forward(hi, dn, dp, b0, n)


@settings(deadline=None, max_examples=150)
@given(dn=dvals, dp=dvals, b0=b0s, n=powers, frac=st.floats(-3.0, 3.0), region=st.sampled_from("ABCD"))
def test_forward_of_inverse_is_identity_in_every_region(dn, dp, b0, n, frac, region):
    # pick a desired flow inside the requested region of Eq. 16
    f = abs(frac) / 3.0
    g = min(f, 0.999)  # strictly inside the spline regions
    y = {"A": -dn / n - 3 * f, "B": -g * dn / n, "C": g * dp / n, "D": dp / n + 3 * f}[region]
    m = b0 + y
    u = db.inverse(m, dn, dp, b0, n)
    assert db.forward(u, dn, dp, b0, n) == pytest.approx(m, abs=1e-12)
    if f > 1e-6:
        assert "ABCD"[db.region_of_flow(m, dn, dp, b0, n)] == region


@settings(deadline=None, max_examples=150)
@given(dn=dvals, dp=dvals, b0=b0s, n=powers, u=st.floats(-5, 5))
def test_inverse_of_forward_is_identity(dn, dp, b0, n, u):
    m = db.forward(u, dn, dp, b0, n)
    # the spline is flat near 0: invert in flow, compare in command with a conditioning-aware tolerance
    u_back = db.inverse(m, dn, dp, b0, n)
    assert db.forward(u_back, dn, dp, b0, n) == pytest.approx(m, abs=1e-12)
    # back in command, to the flow rounding (1e-15·(1+|b0|)) divided by the local slope (u/d)^(n-1)
    d = dn if u < 0 else dp
    slope = min(1.0, abs(u / d)) ** (n - 1)
    if slope > 1e-6:
        assert u_back == pytest.approx(u, abs=1e-14 * (1 + abs(b0) + abs(u)) / slope + 1e-12)


def test_negative_branch_is_the_real_root():
    u = db.inverse(-0.05, 0.5, 0.5, 0.0, 5)
    assert u < 0 and math.isfinite(u)
    assert db.forward(u, 0.5, 0.5, 0.0, 5) == pytest.approx(-0.05, abs=1e-15)


@settings(deadline=None, max_examples=150)
@given(dn=dvals, dp=dvals, b0=b0s, n=powers, u=st.floats(-4, 4))
def test_sensitivity_regressor_is_the_gradient(dn, dp, b0, n, u):
    """φ = ∂ṁ/∂[b0, d_n, d_p]: the sign convention that makes Eq. 27 a descent law."""
    # the region of the flow without b0 (forward(u, b0 = 0)): with b0 added, a flow of 1e-17 V
    # (u⁹ near centre) rounds away against b0 = 1 and lands in the neighbouring region
    reg = db.region_of_flow(db.forward(u, dn, dp, 0.0, n), dn, dp, 0.0, n)
    phi = db.regressor(u, reg, dn, dp, n, db.REG_SENSITIVITY)
    h = 1e-6
    g_b0 = (db.forward(u, dn, dp, b0 + h, n) - db.forward(u, dn, dp, b0 - h, n)) / (2 * h)
    assert phi[1] == pytest.approx(g_b0, abs=1e-6)
    # boundary moves would change the region; compare only away from ±d
    if min(abs(u + dn), abs(u - dp)) > 1e-3:
        g_dn = (db.forward(u, dn + h, dp, b0, n) - db.forward(u, dn - h, dp, b0, n)) / (2 * h)
        g_dp = (db.forward(u, dn, dp + h, b0, n) - db.forward(u, dn, dp - h, b0, n)) / (2 * h)
        assert phi[2] == pytest.approx(g_dn, abs=1e-5)
        assert phi[3] == pytest.approx(g_dp, abs=1e-5)


@settings(deadline=None, max_examples=150)
@given(dn=dvals, dp=dvals, b0=b0s, n=powers, u=st.floats(-4, 4))
def test_paper_regressor_reproduces_the_flow(dn, dp, b0, n, u):
    """Eq. 14-15: U·B = ṁ with the d in the denominator at its (here exact) estimate."""
    m = db.forward(u, dn, dp, b0, n)
    # the region of the command (forward's own branch); the region of the flow must agree
    # except where the flow is within rounding of a region boundary (e.g. u⁹ vanishing next
    # to b0: ṁ − b0 rounds to 0, the B/C boundary)
    reg = db.REGION_A if u <= -dn else db.REGION_B if u <= 0 else db.REGION_C if u <= dp else db.REGION_D
    y = m - b0
    if min(abs(y), abs(y + dn / n), abs(y - dp / n)) > 1e-9:
        assert db.region_of_flow(m, dn, dp, b0, n) == reg
    U = db.regressor(u, reg, dn, dp, n, db.REG_PAPER)
    B = np.array([1.0, b0, dn, dp])
    assert U @ B == pytest.approx(m, abs=1e-12)


@settings(deadline=None, max_examples=150)
@given(
    b0=b0s, dn=dvals, dp=dvals, n=powers,
    noise=st.lists(st.tuples(st.floats(-5, 5), st.floats(-1e6, 1e6), st.floats(1.0, 1e4)), min_size=1, max_size=50),
)
def test_projection_holds_under_adversarial_noise(b0, dn, dp, n, noise):
    for u, ferr, av in noise:
        m = db.forward(u, dn, dp, b0, n)
        reg = db.region_of_flow(m, dn, dp, b0, n)
        b0, dn, dp = db.update(b0, dn, dp, u, reg, ferr, av, (10.0, 10.0, 10.0), 1e-3, n,
                               b0_max=0.5, d_min=0.05, d_max=2.0)
        assert -0.5 <= b0 <= 0.5
        assert 0.05 <= dn <= 2.0 and 0.05 <= dp <= 2.0


def test_update_sign_reduces_force_excess():
    # f > f_d (too much flow delivered): the model must now predict more flow for the same u
    b0, dn, dp = 0.0, 0.5, 0.5
    for u in (-1.0, -0.3, 0.3, 1.0):
        m = db.forward(u, dn, dp, b0, 5)
        reg = db.region_of_flow(m, dn, dp, b0, 5)
        nb0, ndn, ndp = db.update(b0, dn, dp, u, reg, +5.0, 30.0, (1e-2, 1e-2, 1e-2), 1e-3)
        assert db.forward(u, ndn, ndp, nb0, 5) > m


def test_bad_power_rejected():
    with pytest.raises(ValueError, match="spline power"):
        db.forward(0.1, 0.5, 0.5, 0.0, 4)
