"""Fitted fields: names, bounds from the allowed ranges, search coordinates, candidates that become rigs."""

import numpy as np
import pytest

from identify.rigs import log_of
from pneuservo.identify import FitSettings, identify
from pneuservo.identify.fields import DEFAULT_FIELDS, apply_values, fittable_names, make_fields
from pneuservo.params import ParameterError
from pneuservo.plant import default_rig
from pneuservo.sim.open_loop import simulate_open_loop


def test_names_are_checked():
    rig = default_rig()
    assert set(DEFAULT_FIELDS) <= set(fittable_names(rig))
    with pytest.raises(ParameterError, match="not a numeric rig field; allowed: cylinder.bore"):
        make_fields(["valve_base.overlap"], rig)
    with pytest.raises(ParameterError, match="named twice"):
        make_fields(["mechanics.moving_mass", "mechanics.moving_mass"], rig)
    with pytest.raises(ParameterError, match="numerical penalty contact"):
        make_fields(["mechanics.end_stop_stiffness"], rig)
    with pytest.raises(ParameterError, match="at least one"):
        make_fields([], rig)


def test_bounds_are_the_allowed_ranges_and_coordinates_invert():
    rig = default_rig()
    fields = {f.name: f for f in make_fields(list(DEFAULT_FIELDS) + ["supply.pressure"], rig)}
    leak = fields["valve_base.leakage_fraction"]
    assert not leak.log and leak.value(leak.bounds[0]) == pytest.approx(0.0, abs=1e-12)
    assert leak.value(leak.bounds[1]) == pytest.approx(0.5)
    ovl = fields["valve_rod.overlap_positive"]
    assert ovl.value(ovl.bounds[1]) == pytest.approx(4.5)
    mass = fields["mechanics.moving_mass"]
    assert mass.log and mass.value(mass.bounds[1]) <= 1000.0 and mass.value(mass.bounds[0]) > 0
    for f in fields.values():
        lo, hi = f.box
        assert f.bounds[0] <= lo < 0 < hi <= f.bounds[1]
        v = f.value(0.3 * hi)
        assert f.phi(v) == pytest.approx(0.3 * hi)


def test_candidates_become_valid_rigs_and_coulomb_carries_static_friction():
    rig = default_rig()
    fields = make_fields(["mechanics.coulomb_friction", "cylinder.bore"], rig)
    out = apply_values(rig, fields, [2.5, 0.03])
    assert out.mechanics.coulomb_friction == out.mechanics.static_friction == 2.5 and out.cylinder.bore == 0.03
    with pytest.raises(ParameterError, match="rod_diameter"):
        apply_values(rig, fields, [1.0, 0.005])  # a bore smaller than the rod


def test_a_blocked_rod_does_not_determine_the_moving_mass():
    import dataclasses

    rig = default_rig()
    blocked = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, blocked=True))
    n = 2000
    u1 = np.full(n, 5.0)
    u1[200:800], u1[1000:1600] = 6.5, 3.5
    u2 = np.full(n, 5.0)
    u2[400:700] = 7.0
    res = simulate_open_loop(blocked, u1, u2, 2.0, seed=4)
    log = log_of(res, "clamped", blocked=True)
    from pneuservo.identify.report import fit_report

    ident = identify([log], rig, ["valve_base.overlap_positive", "mechanics.moving_mass"],
                     FitSettings(starts=0, max_evaluations=8))
    report = fit_report(ident)
    rows = {r["field"]: r for r in report["fields"]}
    assert rows["mechanics.moving_mass"]["status"] == "not determined"
    assert "do not move it" in rows["mechanics.moving_mass"]["reason"]
    assert ident.values["mechanics.moving_mass"] == rig.mechanics.moving_mass  # held at the start
    assert rows["valve_base.overlap_positive"]["status"] == "determined"
    assert "mechanics.moving_mass" in report["undetermined"]


def test_the_report_says_what_the_holdout_actually_held_back():
    # holdout = 0.25 holds back every 4th block of 2 s: a 3 s log keeps none, and the report says so
    from pneuservo.identify.report import fit_report

    rig = default_rig()
    n = 3000
    u1 = np.full(n, 5.0)
    u1[300:1200], u1[1600:2500] = 6.5, 3.5
    log = log_of(simulate_open_loop(rig, u1, 10.0 - u1, 3.0, seed=5), "short", blocked=False)
    report = fit_report(identify([log], rig, ["mechanics.moving_mass"], FitSettings(starts=0, max_evaluations=4)))
    entry = report["logs"][0]
    assert entry["held_back_samples"] == 0 and entry["held_back_fraction"] == 0.0
    assert any("nothing held back" in note and "every 4th block" in note for note in entry["notes"])
