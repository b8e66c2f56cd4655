"""Structure mismatch: logs from a rig whose physics differ from pneuservo's (tests/identify/other_physics.py).

The fit cannot reproduce them exactly; the report must say how far off it is (the held-back
NRMSE it states is what the fitted rig really does), and a controller tuned on the fitted rig
must still do better on the mismatched rig than the shipped gains.

With ``--structure auto`` (the default) the basic fit leaves far more than 10× the noise
floor, so the extended structure (each valve's flow-law shape and spool bandwidth) is tried
from its solution, and kept because its held-back error is clearly lower.

The tuner is what ``pneuservo tune --controller pid --rig fitted.toml`` runs
(:func:`pneuservo.tuning.tune.tune`), with a small budget of trials and one worker.
"""

import dataclasses
import math

import numpy as np
import pytest

from identify import other_physics as op
from pneuservo.control.baselines import PIDController, PIDGains
from pneuservo.identify import FitSettings, identify
from pneuservo.identify.excitation import recommended_programmes
from pneuservo.identify.logs import MeasuredLog
from pneuservo.identify.report import fit_report
from pneuservo.plant import default_rig
from pneuservo.sim.open_loop import simulate_open_loop
from pneuservo.tuning.study import StudyConfig
from pneuservo.tuning.tune import tune

BORE, ROD, MASS = 0.040, 0.012, 1.5
OTHER = op.params(bore=BORE, rod=ROD, mass=MASS)
START = dataclasses.replace(default_rig(), cylinder=dataclasses.replace(default_rig().cylinder, bore=BORE, rod_diameter=ROD))


def other_logs():
    logs = []
    for k, pr in enumerate(recommended_programmes(START, short=True)):
        u1, u2 = pr.commands()
        rows = op.simulate(OTHER, u1, u2, seed=10 + k, blocked=pr.blocked)
        n = len(u1) + 1
        logs.append(MeasuredLog(pr.name, pr.name, 1e-3, np.arange(n) * 1e-3, np.append(u1, u1[-1]),
                                np.append(u2, u2[-1]), np.zeros(n), None, rows[:, 0], rows[:, 1], rows[:, 2],
                                pr.blocked))
    return logs


def tracking_rms(gains: PIDGains, seconds: float = 6.0) -> float:
    """RMS position error (m) of PID on the mismatched rig, 1 Hz sine 38 mm p-p about mid-stroke, after 2 s."""
    ctrl = PIDController(gains, 1e-3)
    s = op.initial_state(OTHER)
    rng = np.random.default_rng(3)
    w = 2 * math.pi
    sq = []
    for k in range(int(seconds * 1000)):
        t = k * 1e-3
        x, p1, p2 = op.measure(s, OTHER, rng)
        u1, u2 = ctrl.step(t, x, p1, p2, 0.0254 + 0.019 * math.sin(w * t), 0.019 * w * math.cos(w * t),
                           -0.019 * w * w * math.sin(w * t))
        op.step(s, u1, u2, 620e3, OTHER, 1e-4, 10)
        if t >= 2.0:
            sq.append((s[0] - 0.0254 - 0.019 * math.sin(w * (t + 1e-3))) ** 2)
    return float(np.sqrt(np.mean(sq)))


@pytest.fixture(scope="module")
def fitted():
    logs = other_logs()
    # a short search: a model that cannot match never reaches the noise floor, so no restarts
    ident = identify(logs, START, settings=FitSettings(starts=4, refine=1, refine_evaluations=4, max_evaluations=8,
                                                        restarts=0, extended_evaluations=8))
    return logs, ident, fit_report(ident)


@pytest.mark.slow
def test_mismatch_is_reported_honestly(fitted):
    logs, ident, report = fitted
    assert ident.cost < 0.5 * ident.start_cost  # the fit helps ...
    worst = report["nrmse_worst"]["held"]
    assert worst > 0.005  # ... but the other physics shows, and the report does not hide it
    # the stated held-back error of the blocked-rod log is what the fitted rig does: replay it
    # independently through the open loop (no synchronisations in a blocked-rod log)
    i = next(k for k, log in enumerate(logs) if log.blocked)
    log, rep = logs[i], ident.problem.replays[i]
    rig = rep.rig_for(ident.rig)
    res = simulate_open_loop(rig, log.u1[:-1], log.u2[:-1], log.duration, x0=rep.initial_state(rig), noise=False)
    held = ident.problem.held_index[i]
    meas = log.measured().ravel()[held]
    sim = np.column_stack([res["x_meas"], res["p1_meas"], res["p2_meas"]]).ravel()[held]
    scale = np.tile(ident.problem.scales[i], log.n)[held]
    for s, name in ((1, "p1"), (2, "p2")):
        sel = (held % 3) == s
        independent = np.sqrt(np.mean(((sim[sel] - meas[sel]) / scale[sel]) ** 2))
        stated = report["logs"][i]["nrmse"][name]["held"]
        assert stated == pytest.approx(independent, rel=0.02, abs=2e-4)
    # with a model that cannot match, the intervals widen and the report names what is not determined
    assert report["undetermined"]


@pytest.mark.slow
def test_gains_tuned_on_the_fitted_rig_beat_the_shipped_ones(fitted):
    _, ident, _ = fitted
    result = tune("pid", rig=ident.rig, config=StudyConfig(trials=64, population=8, workers=1), compare=False)
    shipped, tuned = tracking_rms(PIDGains(**result.values["shipped"])), tracking_rms(PIDGains(**result.values["tuned"]))
    assert result.values["shipped"] == {k: getattr(PIDGains(), k) for k in result.values["shipped"]}
    # how much better depends on where a 64-trial study lands on the fitted rig: over sampler seeds
    # 0-4 the tuned/shipped RMS ratio was 0.47-0.82 here, and seed 0 moved from 0.63 to 0.82 when
    # the plant's arithmetic changed in the last bits (fused multiply-adds); 0.9 keeps a margin
    # over that spread, and shipped gains or a tuner that does not help give 1.0 or more
    assert tuned < 0.9 * shipped, (tuned, shipped)


@pytest.mark.slow
def test_the_extended_structure_is_chosen_for_other_flow_physics(fitted):
    _, ident, report = fitted
    basic, extended = report["structure"]["tried"]
    assert report["structure"]["chosen"] == ident.structure == "extended" and extended["chosen"]
    assert basic["unexplained"] > 10  # why it was tried
    assert extended["held_back_cost"] < 0.9 * basic["held_back_cost"]
    assert extended["nrmse_worst"]["held"] < basic["nrmse_worst"]["held"]
    rows = {r["field"]: r for r in report["fields"]}
    # the isentropic nozzle chokes at 0.528; the fitted ISO 6358 b moves from 0.35 towards it
    for valve in ("valve_base", "valve_rod"):
        assert rows[f"{valve}.critical_ratio"]["value"] > 0.4
    # the verdict is plain about it: the held-back error is still above what gains can be tuned on
    assert report["verdict"]["level"] == "not good enough" and not report["verdict"]["tunable"]


@pytest.mark.slow
def test_intervals_of_a_poor_fit_stay_in_each_fields_range(fitted):
    _, ident, report = fitted
    rows = {r["field"]: r for r in report["fields"]}
    for f in ident.fields:
        section, key = f.name.split(".")
        meta = {g.name: g.metadata for g in dataclasses.fields(getattr(START, section))}[key]
        row = rows[f.name]
        if math.isfinite(row["low"]):
            assert meta["lo"] <= row["low"] <= row["value"] <= row["high"] <= meta["hi"], row


@pytest.mark.slow
def test_the_plausible_set_of_a_poor_fit_is_wider_and_still_a_covariance(fitted):
    import json

    from pneuservo.identify.report import INFLATION_MAX

    _, ident, report = fitted
    plausible = json.loads(json.dumps(report["plausible"], allow_nan=False))
    cov = np.array(plausible["covariance"])
    assert cov.shape == (len(ident.fields),) * 2 and np.array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() >= -1e-12 * np.abs(cov).max()
    # a fit leaving hundreds of times the noise floor is widened beyond its own covariance
    assert 1.0 < plausible["inflation"] <= INFLATION_MAX
