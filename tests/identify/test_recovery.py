"""Recovery: logs simulated from rigs with known parameters (other bores, strokes, masses, valves; noise on) fit back."""

import numpy as np
import pytest

from identify.rigs import drawn_rig, programme_logs, relative_errors
from pneuservo.identify import identify
from pneuservo.identify.fields import DEFAULT_FIELDS
from pneuservo.identify.report import fit_report
from pneuservo.params import describe


@pytest.mark.slow
@pytest.mark.parametrize("seed,index", [(21, 0), (22, 1), (23, 2)])
def test_seeded_draws_are_fitted_back(seed, index):
    truth, start, noise_seed = drawn_rig(seed, index)
    logs = programme_logs(truth, start, noise_seed, short=True)
    ident = identify(logs, start)
    report = fit_report(ident)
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
