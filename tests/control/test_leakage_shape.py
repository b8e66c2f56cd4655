"""Pressure-shaped valve leakage b0·ℓ(p) (docs/controller.md §11): a leaky valve's deadband learning."""

import dataclasses

import pytest

from pneuservo.control import deadband as db
from pneuservo.plant import default_rig
from pneuservo.runs import run
from pneuservo.sim.plan import prepare_learning
from pneuservo.sim.scenario import builtin_scenario


def test_leak_shape_limits():
    ps, pa = 620e3, 101325.0
    assert db.leak_shape(pa, ps, pa, 0.35) == pytest.approx(1.0, abs=1e-3)
    assert db.leak_shape(ps, ps, pa, 0.35) == pytest.approx(-ps * 1.0 / ps, abs=1e-3)
    # monotone decreasing in the chamber pressure, one zero (the centre equilibrium)
    vals = [db.leak_shape(p, ps, pa, 0.35) for p in range(110_000, 620_000, 10_000)]
    assert all(a > b for a, b in zip(vals, vals[1:]))


def _leaky(f):
    r = default_rig()
    return dataclasses.replace(r, valve_base=dataclasses.replace(r.valve_base, leakage_fraction=f),
                               valve_rod=dataclasses.replace(r.valve_rod, leakage_fraction=f))


def _learned_on_a_leaky_rig(model):
    sc = builtin_scenario("deadband_learning")
    apc = {"gains": dict(sc.apc.get("gains", {})), "settings": {**sc.apc.get("settings", {}), "leakage_model": model}}
    return run(prepare_learning(_leaky(0.04), dataclasses.replace(sc, apc=apc))).final.calibration


def test_leaky_valve_deadband_stays_off_the_bound():
    # 4 % leakage: with b0·ℓ(p) the learned boundaries stay near the truth
    cal = _learned_on_a_leaky_rig("pressure")
    rig = default_rig()
    for v, valve in ((cal.valve1, rig.valve_base), (cal.valve2, rig.valve_rod)):
        assert v.d_n < 1.5 and v.d_p < 1.5
        assert abs(0.8 * v.d_n - valve.overlap_negative) < 0.1
        assert abs(0.8 * v.d_p - valve.overlap_positive) < 0.1


def test_a_constant_leakage_offset_drives_the_deadband_to_its_bound():
    # the paper-literal constant b0 (docs/controller.md §11): the phase-locked force error near the
    # supply pressure drives the boundaries of both valves to the 2 V projection bound
    cal = _learned_on_a_leaky_rig("constant")
    for v in (cal.valve1, cal.valve2):
        assert max(v.d_n, v.d_p) > 1.9, v
