"""Lines between valves and ports (volume, transport delay) and a drooping supply regulator: parameters and physics."""

import dataclasses
import math

import numpy as np
import pytest

from pneuservo.layouts import RigState
from pneuservo.params import ParameterError, describe, from_dict, to_dict
from pneuservo.plant import Rig, RigParams, default_rig, load_rig, save_rig
from pneuservo.plant.lines import MAX_LINE_DELAY_PERIODS, LineParams, whole_periods
from pneuservo.plant.supply import regulated_supply_pressure, supply_mass_flow
from pneuservo.sim.open_loop import simulate_open_loop

r_ = dataclasses.replace


def _with_lines(rig: RigParams, **kw) -> RigParams:
    return r_(rig, lines=LineParams(**kw))


def _with_supply(rig: RigParams, **kw) -> RigParams:
    return r_(rig, supply=r_(rig.supply, **kw))


def test_line_volume_and_delay_follow_length_diameter_and_speed_of_sound():
    lines = LineParams(length=1.5, inner_diameter=4e-3, speed_of_sound=343.0)
    assert lines.volume == pytest.approx(18.85e-6, rel=1e-3)  # π (4 mm)² / 4 · 1.5 m
    assert lines.transport_delay == pytest.approx(4.373e-3, rel=1e-3)
    rig = _with_lines(default_rig(), length=1.5)
    assert rig.line_delay_periods == 4
    c = rig.cylinder
    assert rig.dead_volumes == (c.dead_volume_base + lines.volume, c.dead_volume_rod + lines.volume)
    v1, v2 = rig.chamber_volumes(0.01)
    assert v1 == pytest.approx(c.dead_volume_base + lines.volume + c.area_base * 0.01, rel=1e-12)
    assert v2 == pytest.approx(c.dead_volume_rod + lines.volume + c.area_rod * (c.stroke - 0.01), rel=1e-12)


def test_delay_is_rounded_to_whole_periods_half_up():
    assert whole_periods(4.4e-3, 1e-3) == 4
    assert whole_periods(4.5e-3, 1e-3) == 5  # half up (Python's round would give 4)
    assert whole_periods(0.49e-3, 1e-3) == 0
    period = 1e-3
    for length in (0.1, 0.2, 0.3, 1.0):
        rig = _with_lines(default_rig(), length=length)
        assert abs(rig.line_delay_periods * period - rig.lines.transport_delay) <= period / 2


def test_no_lines_packs_exactly_the_paper_rig():
    assert default_rig().lines.length == 0.0 and default_rig().supply.droop == 0.0
    explicit = _with_lines(default_rig(), length=0.0, inner_diameter=6e-3, speed_of_sound=300.0)
    assert np.array_equal(explicit.pack(), default_rig().pack())
    assert explicit.line_delay_periods == 0
    assert explicit.chamber_volumes(0.02) == default_rig().cylinder.chamber_volumes(0.02)


@pytest.mark.parametrize("section, data, field", [
    ("lines", {"length": -1.0}, "rig.lines.length"),
    ("lines", {"inner_diameter": -1e-3}, "rig.lines.inner_diameter"),
    ("lines", {"speed_of_sound": 10.0}, "rig.lines.speed_of_sound"),
    ("supply", {"droop": -1.0}, "rig.supply.droop"),
    ("supply", {"regulator_time_constant": -0.1}, "rig.supply.regulator_time_constant"),
])
def test_out_of_range_fields_name_themselves(section, data, field):
    with pytest.raises(ParameterError, match=field.replace(".", r"\.") + ".*allowed range"):
        from_dict(RigParams, {section: data}, path="rig")


def test_a_delay_beyond_the_modelled_periods_is_one_clear_error():
    longest = MAX_LINE_DELAY_PERIODS * 1e-3 * 343.0
    assert _with_lines(default_rig(), length=longest).line_delay_periods == MAX_LINE_DELAY_PERIODS
    with pytest.raises(ParameterError, match=r"lines\.length = .*51 control periods.*at most 50"):
        _with_lines(default_rig(), length=longest + 0.5)


def test_an_unstable_droop_update_is_refused_with_the_remedy():
    ok = _with_supply(default_rig(), droop=1e7)
    assert 0.0 < ok.droop_loop_gain() < 1.0
    with pytest.raises(ParameterError, match=r"supply\.droop = .*unstable.*regulator_time_constant"):
        _with_supply(default_rig(), droop=1e7, regulator_time_constant=0.0)


def test_rig_show_lists_the_new_fields_with_units_and_toml_round_trips(tmp_path):
    rows = {row[0]: row for row in describe(default_rig())}
    for name, unit in (("lines.length", "m"), ("lines.inner_diameter", "m"), ("lines.speed_of_sound", "m/s"),
                       ("supply.droop", "Pa/(kg/s)"), ("supply.regulator_time_constant", "s")):
        assert rows[name][2] == unit and rows[name][4], name
    rig = _with_supply(_with_lines(default_rig(), length=1.2, inner_diameter=3e-3, speed_of_sound=330.0),
                       droop=4e6, regulator_time_constant=0.03)
    path = save_rig(rig, tmp_path / "rig.toml")
    assert load_rig(path) == rig
    assert from_dict(RigParams, to_dict(rig)) == rig


def test_supply_flow_is_both_valves_supply_paths():
    """With no leakage and both spools on the supply side, all of each chamber's inflow comes from the supply."""
    rp = r_(default_rig(), valve_base=r_(default_rig().valve_base, leakage_fraction=0.0),
            valve_rod=r_(default_rig().valve_rod, leakage_fraction=0.0))
    rig = Rig(rp)
    x = rig.initial_state(p1=200e3, p2=450e3)
    x[RigState.Z1], x[RigState.Z2] = 3.0, 1.2
    inp = rig.inputs(8.0, 6.2)
    w1, w2 = rig.flows(x, inp)
    assert w1 > 0.0 and w2 > 0.0
    assert supply_mass_flow(x, rp.supply.pressure, rig.p) == pytest.approx(w1 + w2, rel=1e-14)
    # closed spools, no leakage: nothing is drawn
    x[RigState.Z1] = x[RigState.Z2] = 0.0
    assert supply_mass_flow(x, rp.supply.pressure, rig.p) == 0.0


def test_regulated_supply_is_a_first_order_lag_of_the_droop():
    rp = _with_supply(default_rig(), droop=5e6, regulator_time_constant=0.01)
    rig = Rig(rp)
    x = rig.initial_state(p1=150e3, p2=150e3)
    x[RigState.Z1] = x[RigState.Z2] = 4.0
    lag = np.zeros(1)
    w = supply_mass_flow(x, rp.supply.pressure, rig.p)
    a = rp.droop_decay
    assert a == pytest.approx(math.exp(-1e-3 / 0.01))
    p = regulated_supply_pressure(x, rp.supply.pressure, lag, rp.supply.droop, a, rig.p)
    assert lag[0] == pytest.approx((1.0 - a) * 5e6 * w, rel=1e-14) and p == rp.supply.pressure - lag[0]
    # held flow: the droop approaches droop · w as 1 − a^k
    for _ in range(200):
        regulated_supply_pressure(x, rp.supply.pressure, lag, rp.supply.droop, a, rig.p)
    w_end = supply_mass_flow(x, rp.supply.pressure - lag[0], rig.p)
    assert lag[0] == pytest.approx(5e6 * w_end, rel=1e-6)


def _filling(rp: RigParams, open_samples: int, n: int):
    """Both chambers fill from atmosphere through fully open supply paths, then the valves close."""
    u1 = np.full(n, 5.0)
    u2 = np.full(n, 5.0)
    u1[:open_samples] = 10.0
    u2[:open_samples] = 10.0
    return simulate_open_loop(rp, u1, u2, n * rp.control_period, noise=False)


def test_droop_lowers_the_supply_while_the_chambers_fill_and_recovers_with_the_time_constant():
    leak_free = r_(default_rig(), valve_base=r_(default_rig().valve_base, leakage_fraction=0.0),
                   valve_rod=r_(default_rig().valve_rod, leakage_fraction=0.0))
    tau = 0.01
    rp = _with_supply(leak_free, droop=5e6, regulator_time_constant=tau)
    ideal = _filling(leak_free, 15, 80)
    drooping = _filling(rp, 15, 80)
    p_s = rp.supply.pressure
    assert np.all(ideal["p_supply"] == p_s)
    sag = p_s - drooping["p_supply"]
    assert sag[0] == 0.0 and sag[2] > 0.0  # the spools start closed: nothing is drawn before they open
    assert sag.max() > 5e3  # tens of g/s · 5e6 Pa/(kg/s), lagged
    # the chambers fill more slowly from the lower supply
    assert np.all(drooping["p1"][5:15] < ideal["p1"][5:15])
    # once the spools are closed (no leakage: no flow) the sag decays by exp(−T/τ) per sample
    late = sag[40:79]
    assert late[0] > 1.0
    np.testing.assert_allclose(late[1:] / late[:-1], math.exp(-rp.control_period / tau), rtol=1e-9)


def test_line_volume_slows_the_pressure_rise_exactly_like_a_larger_dead_volume():
    """A short line (no whole period of delay) is a dead volume of its size: the same run bit for bit."""
    base = default_rig()
    lined = _with_lines(base, length=0.15, inner_diameter=6e-3)
    assert lined.line_delay_periods == 0 and lined.lines.volume > base.cylinder.dead_volume_base
    v_l = lined.lines.volume
    bigger = r_(base, cylinder=r_(base.cylinder, dead_volume_base=base.cylinder.dead_volume_base + v_l,
                                  dead_volume_rod=base.cylinder.dead_volume_rod + v_l))
    assert np.array_equal(lined.pack(), bigger.pack())
    u1 = np.r_[np.full(5, 5.0), np.full(60, 9.0)]
    u2 = np.r_[np.full(5, 5.0), np.full(60, 2.0)]
    a = simulate_open_loop(lined, u1, u2, 0.065, seed=3)
    b = simulate_open_loop(bigger, u1, u2, 0.065, seed=3)
    plain = simulate_open_loop(base, u1, u2, 0.065, seed=3)
    for name in ("x", "p1", "p2", "m1", "x_meas", "p1_meas"):
        assert np.array_equal(a[name], b[name]), name
    assert a["p1"][20] < plain["p1"][20]  # the extra volume slows the rise


def test_the_controller_models_the_chambers_with_their_lines():
    # the controller's chamber volumes (Eq. 24's volume terms) must be the air the plant has: the
    # lines' volume is lumped with each chamber's dead volume (docs/plant.md)
    paper = default_rig()
    assert paper.controller_cylinder is paper.cylinder  # no lines: the cylinder itself
    rig = dataclasses.replace(paper, lines=LineParams(length=1.5, inner_diameter=0.004))
    c = rig.controller_cylinder
    assert (c.dead_volume_base, c.dead_volume_rod) == rig.dead_volumes
    assert c.dead_volume_base == pytest.approx(paper.cylinder.dead_volume_base + math.pi / 4 * 0.004**2 * 1.5)
    assert (c.bore, c.rod_diameter, c.stroke) == (paper.cylinder.bore, paper.cylinder.rod_diameter,
                                                   paper.cylinder.stroke)
    from pneuservo.sim.instance import instantiate
    from pneuservo.sim.plan import prepare
    from pneuservo.sim.scenario import builtin_scenario

    sc = builtin_scenario("position_adaptive").replace(duration=0.02, metrics_start=0.01, calibration="none")
    setup = instantiate(prepare(sc, rig=rig, rig_defaults=False))
    assert setup.controller.obj.cylinder == c
