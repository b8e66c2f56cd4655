"""Chambers: mass balance, adiabatic invariant, energy balance against a naive reference."""

import dataclasses
import math

import numpy as np
import pytest

from pneuservo.plant import GasParams, Rig, RigState, default_rig


def _closed_rig(n=1.4):
    rp = default_rig()
    closed_base = dataclasses.replace(rp.valve_base, leakage_fraction=0.0)
    closed_rod = dataclasses.replace(rp.valve_rod, leakage_fraction=0.0)
    return Rig(dataclasses.replace(rp, valve_base=closed_base, valve_rod=closed_rod, gas=GasParams(polytropic_exponent=n)))


@pytest.mark.parametrize("n", [1.4, 1.0])
def test_closed_valves_conserve_mass_and_p_v_n(n):
    rig = _closed_rig(n)
    x = rig.initial_state(p1=300e3, p2=300e3)
    m0 = x[[RigState.M1, RigState.M2]].copy()
    v1, v2 = rig.volumes(x[RigState.X])
    inv0 = np.array([x[RigState.P1] * v1**n, x[RigState.P2] * v2**n])
    xs = []
    for k in range(200):  # drive the piston back and forth with an external force
        f_ext = 40.0 * math.sin(2 * math.pi * 10.0 * k * 1e-3)
        rig.step(x, rig.inputs(5.0, 5.0, f_ext=f_ext))
        xs.append(x[RigState.X])
        assert x[RigState.M1] == m0[0] and x[RigState.M2] == m0[1]  # exactly: no flow at all
        v1, v2 = rig.volumes(x[RigState.X])
        inv = np.array([x[RigState.P1] * v1**n, x[RigState.P2] * v2**n])
        np.testing.assert_allclose(inv, inv0, rtol=1e-9)
    assert np.ptp(xs) > 1e-3  # the piston really moved (> 1 mm)


def test_compression_heats_gas():
    rig = _closed_rig()
    x = rig.initial_state(p1=300e3, p2=300e3)
    t0 = rig.temperatures(x)
    for _ in range(20):
        rig.step(x, rig.inputs(5.0, 5.0, f_ext=60.0))  # pushes the rod out: chamber 2 compressed
    t1 = rig.temperatures(x)
    assert x[RigState.X] > 0.0254
    assert t1[1] > t0[1] and t1[0] < t0[0]


def _naive_pressure_rate(p, m, vol, dvol, q_in_supply, q_out_exhaust, t_s, n, r):
    # Deliberately plain reference of the energy balance: inflow at T_s, outflow at T.
    temp = p * vol / (m * r)
    return n * r / vol * (t_s * q_in_supply - temp * q_out_exhaust) - n * p * dvol / vol


def test_pressure_rate_matches_naive_energy_balance():
    rig = Rig(default_rig())
    x = rig.initial_state(p1=250e3, p2=400e3, velocity=0.1)
    x[RigState.Z1] = 2.0   # valve 1 filling chamber 1
    x[RigState.Z2] = -2.0  # valve 2 emptying chamber 2
    # make chamber temperatures differ from the supply temperature
    x[RigState.M1] *= 0.95
    x[RigState.M2] *= 1.05
    inp = rig.inputs(7.0, 3.0)
    d = rig.deriv(x, inp)
    rp = rig.params
    v1, v2 = rig.volumes(x[RigState.X])
    t1, t2 = rig.temperatures(x)
    vb, vr = rp.valve_base, rp.valve_rod
    cs1, ce1 = vb.conductances(2.0)
    cs2, ce2 = vr.conductances(-2.0)
    q_s1 = vb.mass_flow(cs1, 620e3, x[RigState.P1], t_b=t1)
    q_e1 = vb.mass_flow(ce1, x[RigState.P1], 101325.0, t_a=t1)
    q_s2 = vr.mass_flow(cs2, 620e3, x[RigState.P2], t_b=t2)
    q_e2 = vr.mass_flow(ce2, x[RigState.P2], 101325.0, t_a=t2)
    assert d[RigState.M1] == pytest.approx(q_s1 - q_e1, rel=1e-12)
    assert d[RigState.M2] == pytest.approx(q_s2 - q_e2, rel=1e-12)
    a1, a2 = rp.cylinder.area_base, rp.cylinder.area_rod
    ref1 = _naive_pressure_rate(x[RigState.P1], x[RigState.M1], v1, a1 * 0.1, q_s1, q_e1, 293.15, 1.4, rp.gas.gas_constant)
    ref2 = _naive_pressure_rate(x[RigState.P2], x[RigState.M2], v2, -a2 * 0.1, q_s2, q_e2, 293.15, 1.4, rp.gas.gas_constant)
    assert d[RigState.P1] == pytest.approx(ref1, rel=1e-10)
    assert d[RigState.P2] == pytest.approx(ref2, rel=1e-10)


def test_reduces_to_paper_eq2_at_supply_temperature():
    # Eq. 2: ṗ = γ R T_s ṁ / V − γ p V̇ / V when the chamber is at the supply temperature
    rig = Rig(default_rig())
    x = rig.initial_state(p1=300e3, p2=300e3, velocity=0.05)
    x[RigState.Z1] = 3.0
    inp = rig.inputs(8.0, 5.0)
    d = rig.deriv(x, inp)
    v1, _ = rig.volumes(x[RigState.X])
    a1 = rig.params.cylinder.area_base
    eq2 = 1.4 * 287.05 * 293.15 * d[RigState.M1] / v1 - 1.4 * x[RigState.P1] * a1 * 0.05 / v1
    assert d[RigState.P1] == pytest.approx(eq2, rel=1e-9)
