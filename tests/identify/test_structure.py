"""The report's model structure, verdict, intervals and plausible-rig set on logs of pneuservo's own plant.

Logs of a rig pneuservo simulates exactly (tests/identify/rigs.py) leave nothing for the
extended structure to explain: even when it is tried (the trigger lowered to 0 here), its
held-back error is no lower and the basic structure is kept. The mismatched rig, where the
extended structure is chosen, is tests/identify/test_mismatch.py.
"""

import json
import math

import numpy as np
import pytest

import pneuservo.identify.fit as fit_module
from identify.rigs import drawn_rig, programme_logs
from pneuservo.identify import FitSettings, identify
from pneuservo.identify.fields import DEFAULT_FIELDS, EXTENDED_FIELDS, make_fields
from pneuservo.identify.report import (
    INFLATION_MAX,
    NOT_GOOD_NRMSE,
    field_interval,
    fit_report,
    plausible_inflation,
    report_markdown,
    verdict,
)
from pneuservo.plant import default_rig


def allowed_range(rig, name):
    """(lo, hi) of a dotted rig field from its spec metadata."""
    import dataclasses

    section, key = name.split(".")
    meta = {f.name: f.metadata for f in dataclasses.fields(getattr(rig, section))}[key]
    return meta["lo"], meta["hi"]


@pytest.fixture(scope="module")
def own_plant():
    truth, start, noise_seed = drawn_rig(21, 0)
    logs = programme_logs(truth, start, noise_seed, short=True)
    saved = fit_module.STRUCTURE_TRIGGER
    fit_module.STRUCTURE_TRIGGER = 0.0  # try the extended structure although the basic one matches
    try:
        ident = identify(logs, start, settings=FitSettings(extended_evaluations=10))
    finally:
        fit_module.STRUCTURE_TRIGGER = saved
    return ident, fit_report(ident)


@pytest.mark.slow
def test_own_plant_keeps_the_basic_structure(own_plant):
    ident, report = own_plant
    basic, extended = report["structure"]["tried"]
    assert (basic["name"], extended["name"]) == ("basic", "extended")
    assert extended["fields_added"] == list(EXTENDED_FIELDS)
    assert extended["cost"] <= basic["cost"] * 1.001  # six more fields fit the noise a little better ...
    assert extended["held_back_cost"] > 0.9 * basic["held_back_cost"]  # ... but no better on unfitted data
    assert report["structure"]["chosen"] == "basic" and basic["chosen"] and not extended["chosen"]
    assert "held-back" in report["structure"]["reason"]
    assert [f.name for f in ident.fields] == list(DEFAULT_FIELDS)


@pytest.mark.slow
def test_own_plant_verdict_is_good_and_says_so_first(own_plant):
    _, report = own_plant
    v = report["verdict"]
    assert v == {"tunable": True, "level": "good", "reason": v["reason"]} and "noise" in v["reason"]
    lines = report_markdown(report).splitlines()
    assert lines[2].startswith("**Verdict: good enough to tune on.**")


@pytest.mark.slow
def test_plausible_set_is_strict_json_symmetric_and_positive_semidefinite(own_plant):
    ident, report = own_plant
    plausible = json.loads(json.dumps(report["plausible"], allow_nan=False))  # no NaN or Infinity anywhere
    assert plausible == report["plausible"]
    names = [f["name"] for f in plausible["fields"]]
    assert names == [f.name for f in ident.fields]
    cov = np.array(plausible["covariance"])
    assert cov.shape == (len(names), len(names)) and np.all(np.isfinite(cov))
    assert np.array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() >= -1e-12 * np.abs(cov).max()
    assert 1.0 <= plausible["inflation"] <= INFLATION_MAX
    rig = default_rig()
    for f, entry in zip(ident.fields, plausible["fields"]):
        assert (entry["lo"], entry["hi"]) == allowed_range(rig, f.name)
        assert entry["log"] == f.log and entry["determined"]  # every field is determined on these logs
        assert entry["lo"] <= entry["value"] <= entry["hi"]
    # the fit's own jackknife covariance, mapped to ln(value) / value, times inflation²: a log field's
    # standard deviation is its relative half-width / the intervals' quantile (about 2), times the inflation
    rows = {r["field"]: r for r in report["fields"]}
    j = names.index("valve_base.sonic_conductance")
    rel = rows["valve_base.sonic_conductance"]["relative_half_width"]
    q = report["intervals"]["quantile"]
    assert 1.959963984540054 < q < 2.2
    assert math.sqrt(cov[j, j]) == pytest.approx(plausible["inflation"] * math.asinh(rel) / q, rel=1e-6)


def test_a_field_without_a_variance_gets_its_box_and_no_correlation():
    import dataclasses

    from identify.rigs import log_of
    from pneuservo.sim.open_loop import simulate_open_loop

    rig = default_rig()
    blocked = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, blocked=True))
    u1 = np.full(2000, 5.0)
    u1[200:800], u1[1000:1600] = 6.5, 3.5
    log = log_of(simulate_open_loop(blocked, u1, 10.0 - u1, 2.0, seed=4), "clamped", blocked=True)
    ident = identify([log], rig, ["valve_base.overlap_positive", "mechanics.moving_mass"],
                     FitSettings(starts=0, max_evaluations=6), structure="basic")
    plausible = fit_report(ident)["plausible"]
    json.dumps(plausible, allow_nan=False)
    mass = plausible["fields"][1]
    assert mass["name"] == "mechanics.moving_mass" and not mass["determined"] and plausible["fields"][0]["determined"]
    cov = np.array(plausible["covariance"])
    box = ident.fields[1].box
    assert cov[1, 1] == pytest.approx(((box[1] - box[0]) / 4) ** 2) and cov[0, 1] == cov[1, 0] == 0.0


def test_every_interval_lies_in_its_fields_range():
    rig = default_rig()
    fields = make_fields(list(DEFAULT_FIELDS) + list(EXTENDED_FIELDS) + ["mechanics.load_force"], rig)
    for f in fields:
        lo_allowed, hi_allowed = allowed_range(rig, f.name)
        for phi in (f.bounds[0] * 0.999, 0.0, 0.5 * f.box[1], f.bounds[1] * 0.999):
            for sd in (1e-3, 0.3, 3.0, 30.0):
                low, high, how, truncated = field_interval(f, phi, sd)
                assert lo_allowed <= low <= f.value(phi) <= high <= hi_allowed, (f.name, phi, sd, low, high)
                if not f.log and lo_allowed == 0.0 and f.value(phi) > 0.0:
                    assert how == "log (delta method)" and "low" not in truncated  # never below 0
                if how == "linear" and (low == lo_allowed or high == hi_allowed):
                    assert truncated
    # a linear field that may be negative is cut at its range, and says so
    load = next(f for f in fields if f.name == "mechanics.load_force")
    low, high, how, truncated = field_interval(load, 0.0, 1e6)
    assert how == "linear" and truncated == ["low", "high"] and (low, high) == allowed_range(rig, load.name)
    # an overlap of 0.05 V ± 0.1 V (1 sigma) keeps a positive lower end
    ovl = next(f for f in fields if f.name == "valve_base.overlap_positive")
    low, high, _, _ = field_interval(ovl, ovl.phi(0.05), 0.1 / ovl.scale)
    assert 0.0 < low < 0.05 < high


def test_verdict_levels():
    good = verdict(2.0, {"fit": 3e-4, "held": 4e-4})
    assert good["level"] == "good" and good["tunable"]
    usable = verdict(50.0, {"fit": 0.004, "held": 0.006})
    assert usable["level"] == "usable" and usable["tunable"] and "tune --io" in usable["reason"]
    assert verdict(2.0, {"fit": 3e-4, "held": 9e-4})["level"] == "usable"  # held back 3× the fitted error
    bad = verdict(50.0, {"fit": 0.01, "held": 1.5 * NOT_GOOD_NRMSE})
    assert bad["level"] == "not good enough" and not bad["tunable"] and "held-back" in bad["reason"]
    assert verdict(5000.0, {"fit": 0.005, "held": 0.006})["level"] == "not good enough"
    assert verdict(math.nan, {"fit": 3e-4, "held": math.nan})["level"] == "usable"


def test_inflation_rule():
    assert plausible_inflation(2.0, 1e-6, 1e-6) == 1.0
    assert plausible_inflation(2.0, 1e-6, 4e-6) == pytest.approx(2.0)
    assert plausible_inflation(3.0 * 16, 1e-6, 1e-6) == pytest.approx(2.0)
    assert plausible_inflation(1e9, 1e-6, 1e-3) == INFLATION_MAX
    assert plausible_inflation(math.nan, 1e-6, math.nan) == 1.0
