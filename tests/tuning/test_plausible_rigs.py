"""The rig sets of robust tuning: a fit's plausible rigs, and rigs drawn around a rig without a fit."""

import json
import math

import numpy as np
import pytest

from pneuservo.params import ParameterError
from pneuservo.plant.rig_params import default_rig
from pneuservo.sim.rig_sampling import RobustnessRanges, check_plausible, plausible_rigs, rigs_around
from pneuservo.tuning.tune import load_plausible, report_beside, tuning_rigs


def _rig():
    """The paper's rig with unequal overlaps on each valve (a fit's kind of result)."""
    import dataclasses

    r = default_rig()
    return dataclasses.replace(r, valve_base=dataclasses.replace(r.valve_base, overlap_negative=0.62,
                                                                 overlap_positive=0.31))


#: (field, log coordinate?, standard deviation of the coordinate, lo, hi)
FIELDS = (
    ("valve_base.sonic_conductance", True, 0.2, 0.0, 1e-5),
    ("valve_base.overlap_negative", False, 0.03, 0.0, 4.5),
    ("valve_base.overlap_positive", False, 0.03, 0.0, 4.5),
    ("mechanics.coulomb_friction", False, 0.8, 0.0, 1000.0),
    ("cylinder.dead_volume_base", True, 0.3, 0.0, 1e-3),
)


def _table(rig, correlation=0.0, sd_scale=1.0):
    fields, sds = [], []
    for name, log, sd, lo, hi in FIELDS:
        sec, key = name.split(".")
        fields.append({"name": name, "value": getattr(getattr(rig, sec), key), "log": log, "lo": lo, "hi": hi,
                       "determined": True})
        sds.append(sd * sd_scale)
    n = len(fields)
    corr = np.eye(n)
    corr[1, 2] = corr[2, 1] = correlation  # the two overlaps of one valve
    cov = np.outer(sds, sds) * corr
    return {"fields": fields, "covariance": cov.tolist(), "inflation": 3.0, "note": "made by hand"}


def test_the_fitted_rig_comes_first_then_draws_inside_the_ranges():
    rig = _rig()
    rigs = plausible_rigs(rig, _table(rig, sd_scale=20.0), 40, seed=2)  # wide: many draws hit a bound
    assert len(rigs) == 40 and rigs[0] is rig
    friction = np.array([r.mechanics.coulomb_friction for r in rigs[1:]])
    overlaps = np.array([r.valve_base.overlap_positive for r in rigs[1:]])
    assert friction.min() == 0.0 and (friction >= 0).all()  # clipped at the range's end, not refused
    assert (overlaps >= 0).all() and (overlaps <= 4.5).all()
    # static friction follows Coulomb where the rig had them equal (no Stribeck peak appears)
    assert all(r.mechanics.static_friction == r.mechanics.coulomb_friction for r in rigs)
    # fields outside the table keep the fitted rig's values
    assert all(r.valve_rod == rig.valve_rod and r.supply == rig.supply for r in rigs)


def test_a_null_bound_is_no_bound():
    """Strict JSON writes an infinite bound as null: no bound on that side."""
    rig = _rig()
    t = _table(rig, sd_scale=5.0)
    t["fields"][3].update(lo=None, hi=None)  # Coulomb friction: only the field's own range [0, …) remains
    rigs = plausible_rigs(rig, t, 60, seed=3)
    friction = [r.mechanics.coulomb_friction for r in rigs]
    assert min(friction) == 0.0 and max(friction) > 5.0


def test_same_seed_same_rigs_and_the_first_do_not_depend_on_n():
    rig = _rig()
    t = _table(rig)
    a, b = plausible_rigs(rig, t, 6, seed=5), plausible_rigs(rig, t, 6, seed=5)
    assert a == b
    assert plausible_rigs(rig, t, 3, seed=5) == a[:3]
    assert plausible_rigs(rig, t, 6, seed=6)[1:] != a[1:]
    assert plausible_rigs(rig, t, 1) == (rig,)


def test_the_covariance_is_honoured():
    """The sample std of a log field's ln(value) and the correlation of two overlaps are the table's."""
    rig = _rig()
    rigs = plausible_rigs(rig, _table(rig, correlation=0.8), 1500, seed=1)[1:]
    ln_c = np.log([r.valve_base.sonic_conductance for r in rigs])
    assert np.std(ln_c) == pytest.approx(0.2, rel=0.08)
    assert np.mean(ln_c) == pytest.approx(math.log(rig.valve_base.sonic_conductance), abs=0.03)
    neg = np.array([r.valve_base.overlap_negative for r in rigs])
    pos = np.array([r.valve_base.overlap_positive for r in rigs])
    assert np.corrcoef(neg, pos)[0, 1] == pytest.approx(0.8, abs=0.06)
    # the fitted asymmetry of the valve (0.62 vs 0.31 V) is kept: each overlap about its own value
    assert np.mean(neg) == pytest.approx(0.62, abs=0.01) and np.mean(pos) == pytest.approx(0.31, abs=0.01)


def test_an_invalid_draw_is_drawn_again_and_a_hopeless_table_is_refused(monkeypatch):
    import pneuservo.sim.rig_sampling as rs

    rig = _rig()
    t = _table(rig)
    # a rod field wide enough that many draws make the rod as wide as the bore: those are drawn again
    rod = {"name": "cylinder.rod_diameter", "value": rig.cylinder.rod_diameter, "log": True, "lo": 0.0, "hi": 1.0,
           "determined": True}
    n = len(t["fields"])
    cov = np.zeros((n + 1, n + 1))
    cov[:n, :n] = t["covariance"]
    cov[n, n] = 1.2 ** 2
    wide = {**t, "fields": [*t["fields"], rod], "covariance": cov.tolist()}
    rigs = plausible_rigs(rig, wide, 30, seed=0)
    assert all(r.cylinder.rod_diameter < r.cylinder.bore for r in rigs)
    assert len({r.cylinder.rod_diameter for r in rigs}) == 30
    # a table whose every draw makes an invalid rig: refused after a bounded number of draws
    calls = []

    def invalid(*args):
        calls.append(1)
        raise ParameterError("CylinderParams.rod_diameter = 0.05 m: must be below the bore")

    monkeypatch.setattr(rs, "_with_values", invalid)
    with pytest.raises(ParameterError, match="draws in a row made an invalid rig .*rod_diameter"):
        plausible_rigs(rig, t, 3, seed=0)
    assert len(calls) == rs.MAX_REDRAWS


@pytest.mark.parametrize("change, words", [
    (lambda t: t.pop("covariance"), "plausible.covariance"),
    (lambda t: t["fields"][0].update(name="valve_base.nope"), "'valve_base.nope' is not a numeric rig field"),
    (lambda t: t["fields"][0].update(name="nope"), "'nope' is not a rig field"),
    (lambda t: t["fields"][1].update(value=0.9), "belongs to another fit"),
    (lambda t: t["fields"][1].update(log="yes"), ".log = 'yes'"),
    (lambda t: t["fields"][2].update(lo=1.0), "must lie in lo..hi"),
    (lambda t: t["fields"][2].update(hi="big"), ".hi = 'big': expected a finite number, or null"),
    (lambda t: t["covariance"][0].__setitem__(1, 1.0), "symmetric"),
    (lambda t: t["covariance"][0].__setitem__(0, -1.0), "positive semi-definite"),
    (lambda t: t["covariance"].pop(), "5 x 5"),
    (lambda t: t["fields"].append(dict(t["fields"][0])), "listed twice"),
])
def test_a_bad_table_is_one_line_naming_what_is_wrong(change, words):
    rig = _rig()
    t = _table(rig)
    change(t)
    with pytest.raises(ParameterError, match=None) as exc:
        check_plausible(t, rig)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_variances_near_the_float_maximum_neither_overflow_nor_crash():
    """A tampered report: every variance 1e308. The checks and the draws work on it without an overflow (numpy
    would warn, and eigvalsh of an infinite matrix raises LinAlgError); what the draws give is a valid rig or a
    ParameterError."""
    import warnings

    rig = _rig()
    t = _table(rig)
    n = len(t["covariance"])
    t["covariance"] = [[1e308 if i == j else 0.0 for j in range(n)] for i in range(n)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fields, cov = check_plausible(t, rig)
        assert len(fields) == n and np.isfinite(cov).all()
        try:
            rigs = plausible_rigs(rig, t, 3, seed=0)
        except ParameterError as exc:
            assert "\n" not in str(exc)
        else:
            assert rigs[0] is rig and len(rigs) == 3


def test_rigs_around_keep_the_rig_first_and_each_overlap_about_its_own_value():
    rig = _rig()
    rigs = rigs_around(rig, 300, seed=4)
    assert rigs[0] is rig and len(rigs) == 300 and rigs_around(rig, 1) == (rig,)
    assert rigs_around(rig, 5, seed=4) == rigs[:5]
    neg = np.array([r.valve_base.overlap_negative for r in rigs[1:]])
    pos = np.array([r.valve_base.overlap_positive for r in rigs[1:]])
    # the study's spread about the value (its overlap range less the paper's rig's mean overlap:
    # −0.130 … +0.320 V) about 0.62 and 0.31 V respectively
    spread = RobustnessRanges().overlap
    paper = default_rig()
    mean = 0.25 * (paper.valve_base.overlap_negative + paper.valve_base.overlap_positive
                   + paper.valve_rod.overlap_negative + paper.valve_rod.overlap_positive)
    low, high = spread[0] - mean, spread[1] - mean
    centre = 0.5 * (low + high)
    assert np.mean(neg) == pytest.approx(0.62 + centre, abs=0.02)
    assert np.mean(pos) == pytest.approx(0.31 + centre, abs=0.02)
    assert neg.min() >= 0.62 + low - 1e-12 and pos.max() <= 0.31 + high + 1e-12
    assert neg.min() < 0.62 + low + 0.02 and pos.max() > 0.31 + high - 0.02  # the draws reach both ends


def test_tuning_rigs_picks_the_fit_when_given():
    rig = _rig()
    t = _table(rig)
    assert tuning_rigs(rig, 0, plausible=t) == (rig,) == tuning_rigs(rig, 1)
    assert tuning_rigs(rig, 3, seed=1, plausible=t) == plausible_rigs(rig, t, 3, 1)
    assert tuning_rigs(rig, 3, seed=1) == rigs_around(rig, 3, 1)
    bad = _table(rig)
    bad["fields"][1]["value"] = 0.1
    with pytest.raises(ParameterError, match="another fit"):
        tuning_rigs(rig, 0, plausible=bad)  # a stale report is refused even when no rig is drawn


def test_the_report_beside_a_rig_and_its_plausible_table(tmp_path):
    rig_path = tmp_path / "fit" / "rig.toml"
    assert report_beside(rig_path) == tmp_path / "fit" / "rig.report.json"
    p = tmp_path / "r.report.json"
    p.write_text(json.dumps({"fit": {}, "plausible": {"fields": []}}))
    assert load_plausible(p) == {"fields": []}
    p.write_text(json.dumps({"fit": {}}))
    assert load_plausible(p) is None
    p.write_text("{not json")
    with pytest.raises(ParameterError, match="not a JSON report"):
        load_plausible(p)
    with pytest.raises(ParameterError, match="no such file"):
        load_plausible(tmp_path / "missing.json")


def test_draws_come_in_mirrored_pairs_about_the_fit():
    """Rigs 1 and 2, 3 and 4 lie at centre ± the same step in the fit's coordinates (ln for a log field), so a
    predicted range reaches both ways from the fitted rig's figure."""
    rig = _rig()
    rigs = plausible_rigs(rig, _table(rig), 5, seed=4)
    ln_c = [math.log(r.valve_base.sonic_conductance) for r in rigs]
    neg = [r.valve_base.overlap_negative for r in rigs]
    for a, b in ((1, 2), (3, 4)):
        assert ln_c[a] - ln_c[0] == pytest.approx(ln_c[0] - ln_c[b], rel=1e-9, abs=1e-12)
        assert neg[a] - neg[0] == pytest.approx(neg[0] - neg[b], rel=1e-9, abs=1e-12)
        assert ln_c[a] != ln_c[0]
    assert ln_c[1] != ln_c[3]  # the pairs' steps are independent
