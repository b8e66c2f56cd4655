"""Valve: ISO 6358 flow law, datasheet flow, overlap and leakage, spool dynamics."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneuservo.constants import P_ATM, RHO_ANR, T_ANR
from pneuservo.layouts import RigState
from pneuservo.plant import ValveParams, conductance_from_rated_flow, flow_function
from pneuservo.plant.valve import RATED_FLOW_MPYE_HF, RATED_P_DOWN, RATED_P_UP

VALVE = ValveParams()


def test_datasheet_700_lpm_within_3_percent():
    # Festo MPYE-5-1/8-HF-010-B: 700 l/min ANR fully open at 6 → 5 bar gauge (paper §3).
    c_supply, _ = VALVE.conductances(5.0)
    q = VALVE.mass_flow(c_supply, RATED_P_UP, RATED_P_DOWN)
    q_lpm = q / RHO_ANR * 60e3
    assert q_lpm == pytest.approx(700.0, rel=0.03)
    _, c_exhaust = VALVE.conductances(-5.0)
    q_lpm_exh = VALVE.mass_flow(c_exhaust, RATED_P_UP, RATED_P_DOWN) / RHO_ANR * 60e3
    assert q_lpm_exh == pytest.approx(700.0, rel=0.03)


def test_default_conductance_is_the_derived_value():
    # C = 700 l/min / (7.013 bar · φ(0.857)) with b = 0.35, m = 0.5: φ = 0.625, C ≈ 2.662e-8.
    assert VALVE.sonic_conductance == pytest.approx(2.662e-8, rel=1e-3)
    assert conductance_from_rated_flow(RATED_FLOW_MPYE_HF, RATED_P_UP, RATED_P_DOWN, 0.35, 0.5) == pytest.approx(
        VALVE.sonic_conductance, rel=1e-12
    )


@given(st.floats(0.0, 0.35))
def test_choked_flow_independent_of_downstream(pr):
    c = VALVE.sonic_conductance
    p_up = 620e3
    q = VALVE.mass_flow(c, p_up, pr * p_up)
    q_choked = c * p_up * RHO_ANR
    assert q == pytest.approx(q_choked, rel=1e-12)


def test_continuous_at_choke_boundary_and_laminar_start():
    b, pr_lam = VALVE.critical_ratio, VALVE.laminar_ratio
    for edge in (b, pr_lam):
        lo = flow_function(edge - 1e-9, b, 0.5, pr_lam)
        hi = flow_function(edge + 1e-9, b, 0.5, pr_lam)
        assert abs(lo - hi) < 1e-6


def test_continuous_through_zero_pressure_difference_and_reverses():
    c = VALVE.sonic_conductance
    p = 400e3
    dps = np.array([-10.0, -1.0, -1e-3, 0.0, 1e-3, 1.0, 10.0])
    q = np.array([VALVE.mass_flow(c, p + dp, p) for dp in dps])
    assert q[3] == 0.0
    assert np.all(np.sign(q) == np.sign(dps))  # reverse flow when downstream is higher
    # finite slope through zero: laminar band is linear in Δp
    slope = q[-1] / dps[-1]
    assert q[-2] / dps[-2] == pytest.approx(slope, rel=1e-3)
    assert q[0] / dps[0] == pytest.approx(slope, rel=1e-3)


@settings(max_examples=60)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_flow_function_monotone(a, b2):
    lo, hi = sorted((a, b2))
    assert flow_function(lo, 0.35, 0.5, 0.99) >= flow_function(hi, 0.35, 0.5, 0.99) - 1e-15


def test_inside_overlap_only_leakage():
    v = ValveParams(overlap_negative=0.5, overlap_positive=0.36, leakage_fraction=0.015)
    c_leak = v.leakage_conductance
    for z in np.linspace(-0.5, 0.36, 9):
        cs, ce = v.conductances(z)
        assert cs == pytest.approx(c_leak) and ce == pytest.approx(c_leak)
    # just outside the overlap the opening grows
    assert v.conductances(0.40)[0] > c_leak
    assert v.conductances(-0.55)[1] > c_leak
    # zero leakage: no flow at all inside the overlap
    v0 = dataclasses.replace(v, leakage_fraction=0.0)
    assert v0.conductances(0.0) == (0.0, 0.0)


@given(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0))
def test_conductance_monotone_in_spool(z_a, z_b):
    lo, hi = sorted((z_a, z_b))
    assert VALVE.conductances(hi)[0] >= VALVE.conductances(lo)[0]
    assert VALVE.conductances(hi)[1] <= VALVE.conductances(lo)[1]


def test_chamber_flow_through_rig_kernel(rig):
    # fully open supply path of valve 1 into a chamber at atmosphere: choked, C p_s ρ
    x = rig.initial_state()
    x[RigState.Z1] = 5.0
    x[RigState.Z2] = 0.0
    inp = rig.inputs(10.0, 5.0)
    w1, w2 = rig.flows(x, inp)
    c = rig.params.valve_base
    expected_in = c.sonic_conductance * 620e3 * RHO_ANR
    expected_leak_out = c.leakage_conductance * P_ATM * RHO_ANR * flow_function(P_ATM / P_ATM, 0.35, 0.5, 0.99)
    assert w1 == pytest.approx(expected_in - expected_leak_out, rel=1e-9)
    # valve 2 centred, chamber at atmosphere: leakage in from supply only (choked)
    cl = rig.params.valve_rod.leakage_conductance
    assert w2 == pytest.approx(cl * 620e3 * RHO_ANR, rel=1e-9)
    assert T_ANR == rig.params.gas.supply_temperature


def test_spool_step_response_100hz_and_stops(rig):
    x = rig.initial_state()
    inp = rig.inputs(10.0, 0.0)
    zs = []
    for _ in range(20):
        rig.step(x, inp)
        zs.append(x[RigState.Z1])
        assert -5.0 <= x[RigState.Z1] <= 5.0 and -5.0 <= x[RigState.Z2] <= 5.0
    zs = np.array(zs)
    # analytic 2nd-order step response (ωn = 2π·100 Hz, ζ = 0.7) until it meets the stop
    wn, zeta = 2 * math.pi * 100.0, 0.7
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.arange(1, 21) * 1e-3
    y = 5.0 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)))
    free = y < 5.0
    free[np.argmax(~free):] = False  # only before the first contact with the stop
    assert free[:2].all()
    np.testing.assert_allclose(zs[free], y[free], rtol=1e-6)
    assert zs[-1] == pytest.approx(5.0, abs=1e-3)  # overshoot clipped by the travel stop
    assert x[RigState.Z2] == pytest.approx(-5.0, abs=1e-3)


@settings(max_examples=200)
@given(st.floats(-1.0, 1.0), st.floats(-5.0, 5.0), st.floats(-5.0, 5.0))
def test_a_shaped_opening_is_monotone_and_keeps_its_ends(shape, z_a, z_b):
    """Any opening shape in [−1, 1]: closed inside the overlap, fully open at the travel's end, monotone between."""
    valve = dataclasses.replace(VALVE, opening_shape=shape)
    lo, hi = sorted((z_a, z_b))
    fs_lo, fe_lo = valve.opening(lo)
    fs_hi, fe_hi = valve.opening(hi)
    assert fs_lo <= fs_hi + 1e-15 and fe_lo >= fe_hi - 1e-15
    assert valve.opening(VALVE.overlap_positive) == (0.0, 0.0) and valve.opening(-VALVE.overlap_negative) == (0.0, 0.0)
    assert valve.opening(5.0)[0] == pytest.approx(1.0, abs=1e-15) and valve.opening(-5.0)[1] == pytest.approx(1.0, abs=1e-15)


def test_the_opening_shape_bends_the_linear_opening_as_documented():
    """s = 1 is the smoothstep 3f² − 2f³ of the linear fraction f (a round port's slow start and end), s = −1 its
    mirror 2f − (3f² − 2f³); the half-open point stays; s = 0 is the linear opening itself."""
    linear = VALVE
    for z in np.linspace(VALVE.overlap_positive, 5.0, 23):
        f = linear.opening(z)[0]
        smooth = 3 * f * f - 2 * f ** 3  # reference written out, not the kernel's factored form
        assert dataclasses.replace(VALVE, opening_shape=1.0).opening(z)[0] == pytest.approx(smooth, abs=1e-15)
        assert dataclasses.replace(VALVE, opening_shape=-1.0).opening(z)[0] == pytest.approx(2 * f - smooth, abs=1e-15)
        assert dataclasses.replace(VALVE, opening_shape=0.0).opening(z)[0] == f
    half = VALVE.overlap_positive + 0.5 * (5.0 - VALVE.overlap_positive)
    assert dataclasses.replace(VALVE, opening_shape=0.7).opening(half)[0] == pytest.approx(0.5, abs=1e-15)
    # a quarter open: the round-port shape passes less (the slow start), the other shape more
    quarter = VALVE.overlap_positive + 0.25 * (5.0 - VALVE.overlap_positive)
    assert dataclasses.replace(VALVE, opening_shape=1.0).opening(quarter)[0] < 0.25 < dataclasses.replace(
        VALVE, opening_shape=-1.0).opening(quarter)[0]
