"""Every claim of the paper (README, "What pneuservo reproduce measures") as a test on the simulated rig.

One run of the whole programme (:func:`pneuservo.experiments.reproduce.reproduce`) over the
default number of noise seeds per test session (``conftest.py``); each claim's number,
threshold and the source of the threshold are defined in ``reproduce.py`` and reported in
``report.md``. A claim passes only when it holds on every seed.
"""

import dataclasses
import math

import numpy as np
import pytest

from pneuservo.experiments.reproduce import (
    CALIBRATION,
    DEFAULT_SEEDS,
    MAX_SEEDS,
    check_claims,
    check_seeds,
    reproduce,
    variant_scenario,
)
from pneuservo.params import ParameterError
from pneuservo.sim.metrics import scenario_metrics

#: the claims that hold on every seed
CLAIMS = [
    "deadband_error_falls",
    "deadband_returns",
    "deadband_truth",
    "deadband_paper",
    "force_phase_1hz",
    "force_degrades_5hz",
    "model_adaptation_helps",
    "loaded_similar",
    "step_load_recovery",
    "impacts_stable",
    "apc_vs_pid",
    "apc_vs_pid_deadband",
    "apc_vs_smc",
]
#: the claims the simulated rig does not reproduce (each asserted as its negative result below)
NOT_REPRODUCED = {"model_adaptation_helps_forces", "position_lag_5hz"}


def _claims(programme):
    return {c.id: c for c in programme.claims}


@pytest.mark.parametrize("claim_id", CLAIMS)
def test_claim_holds_on_every_seed(programme, claim_id):
    claims = _claims(programme)
    assert claim_id in claims, f"claim {claim_id} was not checked"
    c = claims[claim_id]
    assert len(c.values) == DEFAULT_SEEDS and all(map(math.isfinite, c.values)), c.values
    assert c.passed and all(c.holds), f"{c.text}: {c.measured} = {c.values}, threshold {c.threshold:.4g}"


def test_the_claim_count(programme):
    # 15 checks; all but the two not reproduced pass
    claims = _claims(programme)
    assert set(claims) == set(CLAIMS) | NOT_REPRODUCED
    assert {c.id for c in programme.claims if not c.passed} == NOT_REPRODUCED
    assert sum(c.passed for c in programme.claims) == len(CLAIMS)


@pytest.mark.parametrize(("baseline", "band"), [
    # the paper's controller against the baselines at 1 Hz (RMS ratio APC / baseline, every seed):
    # ~26 % better than PID (measured 0.733–0.738), ~30 % better than PID with the fixed nominal 0.38 V
    # inverse (the rig's mean overlap; its edges differ by up to 0.09 V: 0.698–0.702), an order of magnitude
    # better than sliding mode (it chatters)
    ("pid", (0.565, 0.926)),
    ("pid_deadband", (0.522, 0.875)),
    ("smc", (0.02, 0.2)),
])
def test_the_paper_controller_beats_each_baseline_by_its_margin(programme, baseline, band):
    c = _claims(programme)[f"apc_vs_{baseline}"]
    lo, hi = band
    assert all(lo < v < hi for v in c.values), (baseline, c.values)
    # the claim is the row ratio of the seeds' own runs
    for s in programme.seed_runs():
        ratio = s.row("position_adaptive")["rms_error"] / s.row("position_adaptive", baseline)["rms_error"]
        assert c.values[s.index] == pytest.approx(ratio, rel=1e-12)


def test_model_adaptation_does_not_improve_force_tracking_on_the_simulated_rig(programme):
    # not reproduced: the chamber force loops track their (different) desired forces about equally well
    # with and without model adaptation (sum of RMS errors with / without Θ: 1.05 at 1 Hz) on every
    # seed; the paper's Fig. 10 shows poor force tracking without it.
    c = _claims(programme)["model_adaptation_helps_forces"]
    assert not c.passed and not any(c.holds)
    assert all(0.9 < v < 1.25 for v in c.values), (c.values, c.threshold)


def test_position_lag_at_5hz_is_within_the_noise(programme):
    # not reproduced: the 5 Hz − 1 Hz phase lag difference changes sign from seed to seed
    # (a fraction of a degree either way), so the claim holds on some seeds only
    c = _claims(programme)["position_lag_5hz"]
    assert not c.passed and 0 < sum(c.holds) < len(c.holds), c.values
    assert c.minimum < 0 < c.maximum and max(map(abs, c.values)) < 2.0, c.values


def test_seeds_differ_and_follow_each_scenario_seed(programme):
    from pneuservo.sim.scenario import builtin_scenario

    runs = programme.seed_runs()
    assert [s.index for s in runs] == list(range(DEFAULT_SEEDS))
    for s in runs:
        for r in s.rows:
            assert r["seed"] == builtin_scenario(r["scenario"]).seed + s.index, (s.index, r["scenario"])
    rms = [s.row("position_adaptive")["rms_error"] for s in runs]
    assert len(set(rms)) == len(rms), "every seed's noise differs"


def test_a_batch_seed_equals_the_same_run_done_alone():
    # seed index 1 of one experiment, through the batch path, against its calibration and run done one by one
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare, prepare_learning
    from pneuservo.sim.scenario import builtin_scenario

    rep = reproduce(only=["force_sine_1hz"], seeds=2)
    cal_sc = builtin_scenario(CALIBRATION)
    cal = run(prepare_learning(scenario=dataclasses.replace(cal_sc, seed=cal_sc.seed + 1))).final.calibration
    sc = variant_scenario("force_sine_1hz", "apc", seed_index=1)
    alone = scenario_metrics(run(prepare(sc, calibration=cal)), sc)
    batch = rep.extra_seeds[0].row("force_sine_1hz")
    assert batch["seed"] == sc.seed == builtin_scenario("force_sine_1hz").seed + 1
    for key in ("rms_error", "phase_lag_deg", "rms_error_rod"):
        assert batch[key] == pytest.approx(alone[key], rel=1e-12), key
    assert batch["rms_error"] != rep.row("force_sine_1hz")["rms_error"]  # seed index 0 is another run


@pytest.mark.parametrize("bad", [0, MAX_SEEDS + 1, -3, 2.5, True, "10"])
def test_seed_counts_outside_the_range_are_refused(bad):
    with pytest.raises(ParameterError, match="--seeds"):
        check_seeds(bad)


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
    x = res["x"]
    res.signals["x"] = res["x_d"] + 3 * (x - res["x_d"])
    try:
        assert scenario_metrics(res, sc)["rms_error"] == pytest.approx(3 * good, rel=1e-9)
    finally:
        res.signals["x"] = x  # the run is shared with the other tests of the session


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

    from pneuservo.runs import run
    from pneuservo.sim import signal_metrics as mt
    from pneuservo.sim.plan import prepare
    from pneuservo.sim.references import SineRef
    from pneuservo.sim.scenario import Calibration, Mode, builtin_scenario

    sc = dataclasses.replace(builtin_scenario("force_sine_1hz"), mode=Mode.FORCE_NET, calibration=Calibration.NONE,
                             reference=SineRef(amplitude=20.0, offset=10.0, frequency=1.0), duration=3.0,
                             metrics_start=1.0)
    res = run(prepare(sc))
    m = scenario_metrics(res, sc)
    assert m["rms_error"] == pytest.approx(mt.tracking_error(res.t, res["F"], res["FN_ref"], 1.0).rms, rel=1e-12)


def test_a_seed_whose_run_diverged_fails_the_claims_it_feeds(programme):
    # a diverged batch run has no metrics: the claims built on it do not hold on that seed, the others still do
    from pneuservo.experiments.reproduce import Reproduction, SeedRuns

    seed0 = programme.seed_runs()[0]
    rows = [r if (r["scenario"], r["controller"]) != ("position_adaptive", "pid") else
            {"scenario": "position_adaptive", "controller": "pid", "unit": "m", "finite": False, "diverged_at": 3.0}
            for r in seed0.rows]
    rep = Reproduction(rows=seed0.rows, deadband=seed0.deadband, extra_seeds=[SeedRuns(1, rows, seed0.deadband)])
    claims = {c.id: c for c in check_claims(rep)}
    bad = claims["apc_vs_pid"]
    assert not bad.passed and bad.holds == (True, False) and math.isnan(bad.values[1])
    assert math.isfinite(bad.value) and bad.minimum == bad.maximum == bad.values[0]
    assert claims["apc_vs_smc"].passed and claims["apc_vs_smc"].holds == (True, True)


def test_the_paper_deadband_claim_judges_each_seeds_calibration_against_eq32(programme):
    # the value is the worst of the four boundaries' deviations from Eq. 32, in %, of the calibration
    # each seed's learning run ended with (the deadband its other runs use)
    from pneuservo.experiments.reproduce import PAPER_DEADBAND, Reproduction, SeedRuns, paper_deadband_errors

    c = _claims(programme)["deadband_paper"]
    cal = programme.calibration
    learned = programme.deadband["learned"]
    assert (learned["d_n1"], learned["d_p1"], learned["d_n2"], learned["d_p2"]) == (
        cal.valve1.d_n, cal.valve1.d_p, cal.valve2.d_n, cal.valve2.d_p)
    for s in programme.seed_runs():
        worst = max(abs(100.0 * (s.deadband["learned"][k] - d) / d) for k, d in PAPER_DEADBAND.items())
        assert c.values[s.index] == pytest.approx(worst, rel=1e-12)
        assert max(map(abs, paper_deadband_errors(s.deadband).values())) == pytest.approx(worst, rel=1e-12)
    # a calibration 6 % above Eq. 32 on one boundary does not hold
    seed0 = programme.seed_runs()[0]
    off = dict(seed0.deadband, learned={**seed0.deadband["learned"], "d_p2": 1.06 * PAPER_DEADBAND["d_p2"]})
    rep = Reproduction(rows=seed0.rows, deadband=seed0.deadband, extra_seeds=[SeedRuns(1, seed0.rows, off)])
    bad = {x.id: x for x in check_claims(rep)}["deadband_paper"]
    assert bad.holds == (True, False) and not bad.passed and bad.values[1] == pytest.approx(6.0, rel=1e-9)


def test_the_report_lists_the_learned_boundaries_beside_eq32(programme):
    from pneuservo.experiments.report import render_report
    from pneuservo.experiments.reproduce import PAPER_DEADBAND

    text = render_report(programme)
    learned = programme.deadband["learned"]
    for key, paper in PAPER_DEADBAND.items():
        valve = "base" if key.endswith("1") else "rod"
        assert f"| {valve} | {key[:3]} | {paper:.3f} | {learned[key]:.3f} |" in text, key
