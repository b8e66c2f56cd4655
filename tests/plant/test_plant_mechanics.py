"""Mechanics: Newton's law, gravity, friction energy, end stops, blocked rod."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneuservo.constants import G_STANDARD, P_ATM
from pneuservo.plant import GasParams, MechanicsParams, Orientation, Rig, RigState, default_rig, rig_step
from pneuservo.plant.mechanics import _friction_force


def _frictionless(**mech):
    rp = default_rig()
    m = dataclasses.replace(
        rp.mechanics, coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0, **mech
    )
    return Rig(dataclasses.replace(rp, mechanics=m))


@pytest.mark.parametrize("orientation", list(Orientation))
def test_newton_frictionless_free_rod(orientation):
    rig = _frictionless(orientation=orientation, payload_mass=0.4, load_force=-3.0)
    x = rig.initial_state(p1=350e3, p2=200e3, velocity=0.2)
    inp = rig.inputs(5.0, 5.0, f_ext=7.5)
    d = rig.deriv(x, inp)
    c = rig.params.cylinder
    f_pneu = x[RigState.P1] * c.area_base - x[RigState.P2] * c.area_rod - P_ATM * (c.area_base - c.area_rod)  # Eq. 1
    g = {"horizontal": 0.0, "rod_up": -G_STANDARD, "rod_down": G_STANDARD}[orientation.value]
    expected = (f_pneu + 7.5 - 3.0) / 0.5 + g
    assert d[RigState.V] == pytest.approx(expected, rel=1e-12)
    assert d[RigState.X] == 0.2


def test_spring_load():
    rig = _frictionless(spring_stiffness=1000.0, spring_free_position=0.02)
    x = rig.initial_state(position=0.03)
    d = rig.deriv(x, rig.inputs())
    assert d[RigState.V] == pytest.approx(-1000.0 * 0.01 / 0.1, rel=1e-12)


@settings(max_examples=200)
@given(
    v=st.floats(-10.0, 10.0),
    f_c=st.floats(0.0, 50.0),
    f_s=st.floats(0.0, 50.0),
    v_s=st.floats(1e-4, 1.0),
    b=st.floats(0.0, 100.0),
    v_reg=st.floats(1e-5, 1e-1),
)
def test_friction_never_adds_energy(v, f_c, f_s, v_s, b, v_reg):
    assert _friction_force(v, f_c, f_s, v_s, b, 1.0 / v_reg) * v >= 0.0


@settings(max_examples=15, deadline=None)
@given(v0=st.floats(-0.5, 0.5), p1=st.floats(150e3, 500e3), p2=st.floats(150e3, 500e3))
def test_total_energy_never_increases_with_friction(v0, p1, p2):
    # closed adiabatic chambers are ideal gas springs: E = ½mv² + Σ pV/(γ−1) + p_atm (a1−a2) x
    rp = default_rig()
    vb = dataclasses.replace(rp.valve_base, leakage_fraction=0.0)
    vr = dataclasses.replace(rp.valve_rod, leakage_fraction=0.0)
    mech = dataclasses.replace(rp.mechanics, static_friction=2.0, coulomb_friction=1.0, stribeck_velocity=0.01)
    rig = Rig(dataclasses.replace(rp, valve_base=vb, valve_rod=vr, mechanics=mech))
    c = rp.cylinder
    x = rig.initial_state(p1=p1, p2=p2, velocity=v0)

    def energy(s):
        v1, v2 = rig.volumes(s[RigState.X])
        return 0.5 * 0.1 * s[RigState.V] ** 2 + (s[RigState.P1] * v1 + s[RigState.P2] * v2) / 0.4 + P_ATM * (c.area_base - c.area_rod) * s[RigState.X]

    e_prev = energy(x)
    for _ in range(30):
        rig.step(x, rig.inputs())
        if not (0.0 < x[RigState.X] < c.stroke):
            break  # the end stops are not part of this balance
        e = energy(x)
        assert e <= e_prev + 1e-7 * abs(e_prev)
        e_prev = e


def test_end_stop_penetration_bound():
    # Open-loop slam at full supply into both stops; check every substep.
    rig = Rig(default_rig())
    stroke = rig.params.cylinder.stroke
    for u1, u2 in ((10.0, 0.0), (0.0, 10.0)):
        x = rig.initial_state()
        inp = rig.inputs(u1, u2)
        lo, hi, vmax = x[RigState.X], x[RigState.X], 0.0
        for _ in range(3000):
            rig_step(0.0, x, inp, rig.p, rig.h, 1)
            lo, hi, vmax = min(lo, x[RigState.X]), max(hi, x[RigState.X]), max(vmax, abs(x[RigState.V]))
        delta = rig.params.end_stop_penetration_bound(impact_speed=vmax)
        # stated bound for the default rig: δ ≤ 0.8 mm even for this ≈ 7 m/s slam
        assert delta < 0.8e-3
        assert -delta <= lo and hi <= stroke + delta
        # at rest against the stop: static penetration F/k ≈ 30–36 µm
        assert (hi - stroke if u1 > 5 else -lo) > 1e-4
        end = x[RigState.X] - stroke if u1 > 5 else -x[RigState.X]
        assert 0.0 < end < 40e-6
        assert abs(x[RigState.V]) < 1e-3


def test_end_stop_only_pushes():
    from pneuservo.plant.mechanics import _end_stop_force

    # leaving the stop fast: the damper would pull, the contact must not
    assert _end_stop_force(-1e-6, 5.0, 0.05, 1e7, 1e3) == 0.0
    assert _end_stop_force(0.05 + 1e-6, -5.0, 0.05, 1e7, 1e3) == 0.0
    assert _end_stop_force(-1e-5, 0.0, 0.05, 1e7, 1e3) == pytest.approx(100.0)
    assert _end_stop_force(0.02, 1.0, 0.05, 1e7, 1e3) == 0.0


def test_blocked_rod_is_frozen():
    rp = default_rig()
    rig = Rig(dataclasses.replace(rp, mechanics=dataclasses.replace(rp.mechanics, blocked=True, blocked_position=0.03)))
    x = rig.initial_state()
    assert x[RigState.X] == 0.03
    for _ in range(50):
        rig.step(x, rig.inputs(9.0, 1.0, f_ext=100.0))
    assert x[RigState.X] == 0.03 and x[RigState.V] == 0.0
    assert x[RigState.P1] > 500e3 and x[RigState.P2] < 110e3  # valves still work


def test_isothermal_option():
    rp = default_rig()
    assert GasParams(polytropic_exponent=1.0).polytropic_exponent == 1.0
    assert isinstance(rp.mechanics, MechanicsParams)
    assert math.isclose(rp.mechanics.total_mass, 0.1)
    assert np.isclose(dataclasses.replace(rp.mechanics, payload_mass=16.9 / G_STANDARD).total_mass, 1.8233, atol=1e-4)
