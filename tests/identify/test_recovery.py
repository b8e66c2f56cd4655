"""Recovery: logs simulated from rigs with known parameters (other bores, strokes, masses, valves; noise on) fit back."""

import numpy as np
import pytest

from identify.interval_coverage import fit_draw, interval_rows, summary
from identify.rigs import relative_errors
from pneuservo.identify.fields import DEFAULT_FIELDS
from pneuservo.identify.intervals import MEASURED_COVERAGE
from pneuservo.params import describe

#: the seeded draws fitted here (short programmes); the interval test counts over all of them
DRAWS = [(21, 0), (22, 1), (23, 2), (24, 0)]
_fits: dict = {}


def fitted(seed: int, index: int):
    """``(truth, identification, report)`` of a draw, fitted once per test process."""
    if (seed, index) not in _fits:
        _fits[seed, index] = fit_draw(seed, index)[:3]
    return _fits[seed, index]


@pytest.mark.slow
@pytest.mark.parametrize("seed,index", DRAWS[:3])
def test_seeded_draws_are_fitted_back(seed, index):
    truth, ident, report = fitted(seed, index)
    errors = relative_errors(truth, ident.values)
    rows = {row["field"]: row for row in report["fields"]}
    determined = [f for f, row in rows.items() if row["status"] == "determined"]
    # nearly every default field is identifiable from the short programmes (a small Coulomb
    # friction against a large load may not be: then the report must say so) ...
    assert set(rows) == set(DEFAULT_FIELDS)
    assert len(determined) >= len(DEFAULT_FIELDS) - 1, report["undetermined"]
    assert set(report["undetermined"]) == set(rows) - set(determined)
    # ... each identifiable one comes back within 10 % of the truth ...
    bad = {f: f"{100 * errors[f]:+.1f} %" for f in determined if abs(errors[f]) > 0.10}
    assert not bad, bad
    # ... and one that is not is at least within twice its stated interval
    for f in report["undetermined"]:
        assert abs(errors[f]) <= 2 * rows[f]["relative_half_width"], (f, errors[f], rows[f])
    # held-back signals within 2 % NRMSE
    for log in report["logs"]:
        for sig, v in log["nrmse"].items():
            if not np.isnan(v["held"]):
                assert v["held"] < 0.02, (log["name"], sig, v)
    # the starting rig was far off: the fit did the work
    assert ident.start_cost > 100 * ident.cost
    start_errors = relative_errors(truth, {f.name: f.start for f in ident.fields})
    assert max(abs(e) for e in start_errors.values()) > 0.3
    # the 95 % intervals are approximate; on a model that matches, most hold the true value
    true = {row[0]: row[1] for row in describe(truth)}
    inside = [f for f, row in rows.items() if row["low"] <= true[f] <= row["high"]]
    assert len(inside) >= 0.6 * len(rows), {f: (rows[f]["low"], true[f], rows[f]["high"]) for f in rows}


@pytest.mark.slow
def test_the_95_percent_intervals_hold_the_truth_about_95_percent_of_the_time():
    rows = [r for seed, index in DRAWS for r in interval_rows(*fitted(seed, index)[::2])]
    s = summary(rows)
    outside = [(r["field"], r["value"], r["true"], r["low"], r["high"]) for r in rows if not r["inside"]]
    assert s["intervals"] >= 40
    # too narrow: over 21 such draws (docs/identify.md) the sandwich before the jackknife held the
    # truth in 80 %, the jackknife in 93 %
    assert s["inside"] >= 0.88 * s["intervals"], (s, outside)
    # calibrated: for normal errors and a quantile q ≈ 2.04 the median |error| is 0.674 / 2.04 = 0.33
    # of the half-width (its spread over 52 intervals: ± 0.05); the sandwich gave 0.57 on these draws,
    # intervals twice too wide would give 0.17
    assert 0.2 < s["median_error_over_half_width"] < 0.5, s
    # these fits bring the fields back within fractions of a percent: a median half-width of 1 %
    # of the value would be absurd
    assert s["median_relative_half_width"] < 0.01, s
    # the coverage the report states (identify/intervals.py) is what these draws show, within their spread
    stated = MEASURED_COVERAGE[0] / MEASURED_COVERAGE[1]
    assert abs(s["inside"] / s["intervals"] - stated) < 0.08, (s, MEASURED_COVERAGE)
    report = fitted(*DRAWS[0])[2]
    assert report["intervals"]["measured_coverage"] == {"inside": MEASURED_COVERAGE[0], "of": MEASURED_COVERAGE[1]}
