"""Every claim of the paper (README, "What pneuservo reproduce measures") as a test on the simulated rig.

One run of the whole programme (:func:`pneuservo.experiments.reproduce.reproduce`) per
test session; each claim's number and threshold is defined in ``check_claims`` and
reported in ``report.md``. The thresholds were set from measurement, with margin, and
are justified there.
"""

import math

import numpy as np
import pytest

from pneuservo.experiments.reproduce import check_claims, reproduce
from pneuservo.sim.metrics import scenario_metrics

CLAIMS = [
    "deadband_error_falls",
    "deadband_returns",
    "deadband_truth",
    "force_phase_1hz",
    "force_degrades_5hz",
    "model_adaptation_helps",
    "loaded_similar",
    "position_lag_5hz",
    "step_load_recovery",
    "impacts_stable",
]


@pytest.fixture(scope="module")
def programme():
    return reproduce(out=None, baselines=True, keep_results=True)


@pytest.mark.parametrize("claim_id", CLAIMS)
def test_claim_holds_on_the_simulated_rig(programme, claim_id):
    claims = {c.id: c for c in programme.claims}
    assert claim_id in claims, f"claim {claim_id} was not checked"
    c = claims[claim_id]
    assert c.passed, f"{c.text}: measured {c.measured} = {c.value:.4g}, threshold {c.threshold:.4g}"


def test_model_adaptation_does_not_improve_force_tracking_on_the_simulated_rig(programme):
    # not reproduced: the chamber force loops track their (different) desired forces about equally well
    # with and without model adaptation (sum of RMS errors with / without Θ: 1.07 at 1 Hz); the paper's
    # Fig. 10 shows poor force tracking without it. Reported as FAIL in report.md and the README.
    c = {c.id: c for c in programme.claims}["model_adaptation_helps_forces"]
    assert not c.passed and 0.9 < c.value < 1.25, (c.value, c.threshold)


def test_every_run_stays_finite_and_inside_the_stroke(programme):
    from pneuservo.params import from_dict
    from pneuservo.plant import RigParams

    for (name, label), res in programme.results.items():
        assert np.all(np.isfinite(res["x"])), (name, label)
        # the plant's stated end-stop penetration bound δ (docs/plant.md) at the run's top speed
        rig = from_dict(RigParams, res.metadata["rig"])
        delta = rig.end_stop_penetration_bound(impact_speed=float(np.abs(res["v"]).max()))
        assert res["x"].min() >= -delta and res["x"].max() <= rig.cylinder.stroke + delta, (name, label, delta)


def test_claims_are_recomputed_from_the_rows(programme):
    # the report's claims follow from the measured rows, not from stored numbers
    again = {c.id: c.value for c in check_claims(programme)}
    for c in programme.claims:
        assert math.isclose(again[c.id], c.value, rel_tol=1e-12)


def test_metrics_respond_to_a_worse_controller(programme):
    # a metric that cannot tell a bad run from a good one would make every claim vacuous
    res = programme.results[("position_adaptive", "apc")]
    from pneuservo.sim.scenario import builtin_scenario

    sc = builtin_scenario("position_adaptive")
    good = scenario_metrics(res, sc)["rms_error"]
    res.signals["x"] = res["x_d"] + 3 * (res["x"] - res["x_d"])
    assert scenario_metrics(res, sc)["rms_error"] == pytest.approx(3 * good, rel=1e-9)


def test_impact_windows_span_all_impact_blocks(programme):
    # position_impacts has two impact blocks; the 'before' window is the period just before
    # the earliest impact of either, the 'after' window the last period of the run
    from pneuservo.sim import signal_metrics as mt
    from pneuservo.sim.scenario import builtin_scenario

    sc = builtin_scenario("position_impacts")
    res = programme.results[("position_impacts", "apc")]
    row = programme.row("position_impacts")
    first = min(min(d.times) for d in sc.disturbances)
    period = 1.0 / sc.reference.frequency
    before = mt.tracking_error(res.t, res["x"], res["x_d"], first - period, first).rms
    after = mt.tracking_error(res.t, res["x"], res["x_d"], sc.duration - period).rms
    assert row["rms_before_impacts"] == pytest.approx(before, rel=1e-12)
    assert row["rms_after_impacts"] == pytest.approx(after, rel=1e-12)


def test_net_force_mode_is_measured_on_the_net_force():
    import dataclasses

    from pneuservo.sim import signal_metrics as mt
    from pneuservo.sim.references import SineRef
    from pneuservo.sim.run import run_scenario
    from pneuservo.sim.scenario import Calibration, Mode, builtin_scenario

    sc = dataclasses.replace(builtin_scenario("force_sine_1hz"), mode=Mode.FORCE_NET, calibration=Calibration.NONE,
                             reference=SineRef(amplitude=20.0, offset=10.0, frequency=1.0), duration=3.0,
                             metrics_start=1.0)
    res = run_scenario(sc)
    m = scenario_metrics(res, sc)
    assert m["rms_error"] == pytest.approx(mt.tracking_error(res.t, res["F"], res["FN_ref"], 1.0).rms, rel=1e-12)
