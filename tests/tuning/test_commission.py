"""Commissioning on the rig (``tune --io``): the gains kept are never worse than the shipped gains as measured.

A fake rig stands in for the runtime (``run=`` of :func:`tune_on_rig`): each experiment's figures are a
function of the gains it ran with, so which candidate qualifies is known without simulating.
"""

import math
from types import SimpleNamespace

import pytest

from pneuservo.control import ApcGains
from pneuservo.control.gains_file import GainsFile, load_gains
from pneuservo.params import to_dict
from pneuservo.tuning import commission as commission_module
from pneuservo.tuning.commission import COMMISSION_RMS_FACTOR, commission_bar, commission_objections, tune_on_rig
from pneuservo.tuning.report import write_outputs
from pneuservo.tuning.study import StudyConfig

K0 = ApcGains().k  # the shipped (and, on the paper's rig, starting) K


def _run(rms=0.01, chatter=0.01, saturation=0.0, failed=False):
    return {"failed": failed, "cost": 10.0 if failed else rms + 0.05 * chatter + 0.2 * saturation, "rms_norm": rms,
            "rms_error_mm": 38.0 * rms, "chatter": chatter, "saturation": saturation}


NAMES = ("position_adaptive", "position_sine_5hz")


def test_a_candidate_worse_by_more_than_the_tolerance_on_one_scenario_does_not_qualify():
    ref = [_run(0.01), _run(0.02)]
    assert commission_objections([_run(0.005), _run(0.02 * COMMISSION_RMS_FACTOR * 0.999)], ref, NAMES) == []
    why = commission_objections([_run(0.001), _run(0.02 * COMMISSION_RMS_FACTOR * 1.01)], ref, NAMES)
    assert len(why) == 1 and why[0].startswith("position_sine_5hz: RMS")


def test_more_chatter_or_a_new_failure_does_not_qualify_but_a_failed_or_saturated_reference_sets_no_bar():
    ref = [_run(0.01, chatter=0.02), _run(0.02, chatter=0.02)]
    assert "chatter" in commission_objections([_run(0.005, chatter=0.021), _run(0.02)], ref, NAMES)[0]
    assert "failed" in commission_objections([_run(failed=True), _run(0.02)], ref, NAMES)[0]
    pinned = [_run(0.01, chatter=0.02), _run(0.5, chatter=0.0, saturation=1.0)]  # rod at a stop, valves at a rail
    assert commission_objections([_run(0.01, chatter=0.02), _run(0.05, chatter=0.3)], pinned, NAMES) == []
    failed = [_run(0.01, chatter=0.02), _run(failed=True)]
    assert commission_objections([_run(0.01, chatter=0.02), _run(failed=True)], failed, NAMES) == []
    assert commission_objections(ref, ref, NAMES) == []  # the shipped gains always qualify


def test_given_gains_that_qualify_raise_the_bar_where_they_track_better():
    """Shipped 1 Hz 1 %, 5 Hz failed; the given gains 0.3 % and 4 %: a trial at 1 % and 2 % (better on the mean)
    is 3× worse than the given gains at 1 Hz and is not kept; one at 0.32 % and 3 % is."""
    shipped = [_run(0.01, chatter=0.02), _run(failed=True)]
    given = [_run(0.003, chatter=0.02), _run(0.04, chatter=0.05)]
    bar = commission_bar(shipped, given)
    assert bar[0]["rms_norm"] == 0.003 and bar[1]["rms_norm"] == 0.04
    assert commission_objections([_run(0.01, chatter=0.02), _run(0.02, chatter=0.05)], shipped, NAMES) == []
    why = commission_objections([_run(0.01, chatter=0.02), _run(0.02, chatter=0.05)], bar, NAMES)
    assert len(why) == 1 and "the given gains'" in why[0] and why[0].startswith("position_adaptive: RMS")
    assert commission_objections([_run(0.0032, chatter=0.02), _run(0.03, chatter=0.04)], bar, NAMES) == []
    worse = [_run(0.02, chatter=0.02), _run(0.04, chatter=0.05)]  # 2× the shipped at 1 Hz: raises no bar
    assert commission_bar(shipped, worse) == shipped and commission_bar(shipped, None) == shipped


def _fake_rig(monkeypatch, law):
    """A runner whose runs' figures are ``law(scenario name, gains table)``; tuning_metrics passes them through."""
    calls = []

    def run(sc, cfg, calibration, out_dir, install_signals=True):
        gains = {**to_dict(ApcGains()), **sc.apc.get("gains", {})}
        calls.append((sc.name, dict(gains)))
        figs = law(sc.name, gains)
        ok = figs is not None
        return SimpleNamespace(outcome=SimpleNamespace(completed=ok, trip=None), result=figs)

    def metrics(result, scenario):
        return {"finite": True, "rms_norm": result["rms"], "rms_error": 0.038 * result["rms"],
                "chatter": result["chatter"], "saturation": 0.0}

    monkeypatch.setattr(commission_module, "tuning_metrics", metrics)
    return run, calls


@pytest.fixture
def io_file(tmp_path):
    p = tmp_path / "io.toml"
    p.write_text('[io]\nbackend = "sim"\n[io.sim]\nrealtime = false\n')
    return p


def _commission(io_file, run, trials=8, gains=None):
    cfg = StudyConfig(name="commission", storage=None, trials=trials, population=1, seed=0)
    return tune_on_rig(io_file, "fake calibration", "apc", cfg, rest=0.0, gains=gains, run=run)


def _k_helps_1hz_and_hurts_5hz(name, g):
    r = g["k"] / K0
    return {"rms": 0.01 / r if name == "position_adaptive" else 0.01 * math.sqrt(r), "chatter": 0.01}


def test_the_kept_gains_are_the_best_measured_that_are_nowhere_worse_than_the_shipped(monkeypatch, io_file, tmp_path):
    """Higher K helps the 1 Hz sine and hurts the 5 Hz one: the best mean cost (the given K = 1.5 K0) is 22 %
    worse at 5 Hz, so it must not be kept; what is kept qualifies and has the lowest cost of those that do."""

    run, calls = _fake_rig(monkeypatch, _k_helps_1hz_and_hurts_5hz)
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": 1.5 * K0}, note="tuned on a model")
    res = _commission(io_file, run, gains=given)
    m = res.measured
    assert [c[0] for c in calls[:2]] == list(NAMES) and calls[0][1]["k"] == K0  # the shipped gains measured first
    assert len(calls) == 2 * (1 + 8)  # the reference and the budget's trials, both scenarios each
    given_trial = m["candidates"][0]
    assert given_trial["cost"] < m["shipped_cost"] and not given_trial["qualifies"]  # better on the mean, not kept
    qualified = [c for c in m["candidates"] if c["qualifies"]]
    assert m["kept_cost"] == min([m["shipped_cost"], *(c["cost"] for c in qualified)])
    for row in m["per_scenario"]:
        assert row["kept"]["rms_norm"] <= COMMISSION_RMS_FACTOR * row["shipped"]["rms_norm"]
    assert m["kept"] != "trial 0"
    for c in m["candidates"]:  # each trial's measured figures, as the law gives them
        k = [g for name, g in calls if name == NAMES[0]][1 + c["trial"]]["k"]
        assert [f["scenario"] for f in c["figures"]] == list(NAMES)
        assert c["figures"][0]["rms_error_mm"] == pytest.approx(38.0 * 0.01 * K0 / k)
    written = load_gains(write_outputs(res, tmp_path / "out")[0]).gains
    md = (tmp_path / "out" / "tune_summary.md").read_text()
    assert "| trial | position_adaptive | position_sine_5hz | cost | qualifies |" in md
    assert "| 0 | " in md and "| no: position_sine_5hz: RMS" in md
    assert written["k"] == pytest.approx(res.values["tuned"]["k"])
    if m["written"] == "tuned":
        assert written["k"] <= 1.21 * K0  # sqrt(r) <= 1.1


def test_the_sampler_is_told_a_failure_for_a_trial_that_cannot_be_kept_the_summary_its_measured_cost(
        monkeypatch, io_file):
    """The law of the test above: the given K = 1.5 K0 has the lowest mean cost but is 22 % worse at 5 Hz. The
    sampler is told FAIL_COST for it (so it searches where trials qualify) and the measured cost for a trial that
    qualifies; the outcome (history, best trial) and the candidate rows hold the costs measured."""
    from pneuservo.tuning.objective import FAIL_COST

    told = {}
    real_run_study = commission_module.run_study

    def run_study(*args, evaluate, **kwargs):
        def telling(pairs):
            out = evaluate(pairs)
            told.update({t: cost for t, (cost, _) in out.items()})
            return out

        return real_run_study(*args, evaluate=telling, **kwargs)

    monkeypatch.setattr(commission_module, "run_study", run_study)
    run, _ = _fake_rig(monkeypatch, _k_helps_1hz_and_hurts_5hz)
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": 1.5 * K0}, note="tuned on a model")
    res = _commission(io_file, run, gains=given)
    candidates = res.measured["candidates"]
    assert not candidates[0]["qualifies"] and candidates[0]["cost"] < FAIL_COST
    for c in candidates:
        assert told[c["trial"]] == (pytest.approx(c["cost"]) if c["qualifies"] else FAIL_COST), c
    assert dict(res.outcome.history) == pytest.approx({c["trial"]: c["cost"] for c in candidates})
    best = min(candidates, key=lambda c: c["cost"])  # the lowest measured cost, kept or not
    assert (res.outcome.best_trial, res.outcome.best_cost) == (best["trial"], best["cost"])
    assert res.measured["best_trial_cost"] == best["cost"]


def test_when_every_trial_chatters_more_the_shipped_gains_are_written(monkeypatch, io_file, tmp_path):
    """Every given-gains trial tracks better but chatters more than the shipped gains: the file is the shipped one,
    the rig's starting gains and settings, not the given file's."""

    def law(name, g):
        return {"rms": 0.01 * (K0 / g["k"]), "chatter": 0.01 * g["k"] / K0}

    run, _ = _fake_rig(monkeypatch, law)
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": 2.0 * K0, "lam": 150.0}, note="tuned on a model")
    res = _commission(io_file, run, trials=4, gains=given)
    m = res.measured
    assert m["written"] == "shipped" and m["qualified"] == 0
    assert all(c["cost"] < m["shipped_cost"] for c in m["candidates"])  # all better on cost, all chatter more
    written = load_gains(write_outputs(res, tmp_path / "out")[0]).gains
    assert written["k"] == pytest.approx(K0) and written["lam"] == pytest.approx(ApcGains().lam)


def test_given_gains_equal_to_the_shipped_ones_qualify_despite_last_bit_differences(monkeypatch, io_file):
    """A model study that kept the starting gains hands them back with their last bits changed (a box's ends); the
    rig answers with chatter higher by as little: the trial is the shipped gains and qualifies."""

    def law(name, g):
        return {"rms": 0.01, "chatter": 0.01 * g["k"] / K0}

    run, _ = _fake_rig(monkeypatch, law)
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": K0 * (1.0 + 1e-12)}, note="tuned on a model")
    res = _commission(io_file, run, trials=10, gains=given)
    first = res.measured["candidates"][0]
    assert first["qualifies"] and first["objections"] == []
    chattering = [c for c in res.measured["candidates"] if any("chatter" in w for w in c["objections"])]
    assert chattering  # a trial that really chatters more is still refused


def test_a_shipped_run_that_fails_lets_a_candidate_that_completes_be_kept(monkeypatch, io_file):
    """Plain ``tune --io`` (no given gains): the shipped gains fail the 5 Hz sine (a pressure trip); a trial
    that completes it is kept over them."""

    def law(name, g):
        if name == "position_sine_5hz" and g["k"] == K0:
            return None  # the run stopped
        return {"rms": 0.01, "chatter": 0.01}

    run, _ = _fake_rig(monkeypatch, law)
    res = _commission(io_file, run, trials=3)
    m = res.measured
    assert m["per_scenario"][1]["shipped"]["failed"] and m["shipped_cost"] > 5.0
    assert m["written"] == "tuned" and not m["per_scenario"][1]["kept"]["failed"]


def test_a_candidate_the_model_rejects_under_an_unmeasured_load_is_not_kept(monkeypatch, io_file):
    """Higher K tracks better on both measured sines; on the model, the loaded scenario (not measured) rejects every
    candidate with K above 1.2 K0: the kept gains are the best measured among the others."""

    def law(name, g):
        return {"rms": 0.01 * K0 / g["k"], "chatter": 0.01}

    seen = {}

    def fake_model(controller, model, measured, space, candidates, gains, **kw):
        seen.update(measured=list(measured), labels=sorted(candidates))
        return ({k: ["fitted / position_loaded: chatter 0.05 V > limit 0.04 V (simulated on the model, not measured)"]
                 if v["k"] > 1.2 * K0 else [] for k, v in candidates.items()}, ("position_loaded",))

    monkeypatch.setattr(commission_module, "model_objections", fake_model)
    run, _ = _fake_rig(monkeypatch, law)
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": 1.5 * K0}, note="tuned on a model")
    model = commission_module.ModelCheck(rig=None, scenarios=(*NAMES, "position_loaded"), source="model_rig.toml")
    cfg = StudyConfig(name="commission", storage=None, trials=10, population=1, seed=0)
    res = tune_on_rig(io_file, "fake calibration", "apc", cfg, rest=0.0, gains=given, run=run, model=model)
    m = res.measured
    assert seen["measured"] == list(NAMES) and "trial 0" in seen["labels"]
    assert m["model_check"] == {"rig": "model_rig.toml", "rigs": 1, "scenarios": ["position_loaded"],
                                "rejected": sum(1 for c in m["candidates"] if any("model" in w for w in c["objections"]))}
    assert m["model_check"]["rejected"] >= 1 and not m["candidates"][0]["qualifies"]  # the given K = 1.5 K0
    assert res.values["tuned"]["k"] <= 1.2 * K0
    best_allowed = min(c["cost"] for c in m["candidates"] if c["qualifies"])
    assert m["kept_cost"] == pytest.approx(min(best_allowed, m["shipped_cost"]))


def test_model_objections_simulate_the_unmeasured_scenarios_on_the_model_rig():
    """On the paper's rig as the model: the shipped gains pass the loaded scenario; a force-loop gain of 2
    (13 × the shipped 0.15) chatters there at 1.5 V per sample and is rejected; the measured sines are not simulated."""
    from pneuservo.plant import default_rig
    from pneuservo.tuning.space import default_space

    rig = default_rig()
    space = tuple(d for d in default_space("apc", rig) if d.name == "g_f")
    model = commission_module.ModelCheck(rig, (*NAMES, "position_loaded"))
    why, checked = commission_module.model_objections("apc", model, NAMES, space,
                                                      {"calm": {"g_f": ApcGains().g_f}, "wild": {"g_f": 2.0}}, None)
    assert checked == ("position_loaded",)
    assert why["calm"] == []
    assert why["wild"] and all(w.startswith("rig / position_loaded:") and w.endswith("(simulated on the model, "
                                                                                     "not measured)") for w in why["wild"])


def test_the_first_trials_walk_from_the_shipped_gains_geometrically_in_log_boxes_and_linearly_in_linear_ones(
        monkeypatch, io_file):
    """Given K = 2 K0 and a Coulomb rate of 1200 N/m (shipped: 0, a linear box): after the given gains the study runs
    the points a quarter, half and three quarters of the way, K = K0·2^t and the rate 1200·t (a geometric way from 0
    would stay at the given rate), then the Coulomb rung above that rate (1500 N/m, half the box of the default rig)."""
    from pneuservo.plant import default_rig
    from pneuservo.sim.rig_defaults import rig_gains
    from pneuservo.tuning.commission import COMMISSION_PATH

    box_top = 10.0 * rig_gains(default_rig()).ggamma_eta
    assert box_top == pytest.approx(3000.0)  # so of the rungs at 1/2 and 1/6 of it, 1500 N/m lies above 1200 N/m
    run, calls = _fake_rig(monkeypatch, lambda name, g: {"rms": 0.01, "chatter": 0.01})
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": 2.0 * K0, "ggamma_fc": 1200.0}, note="model")
    _commission(io_file, run, trials=2 + len(COMMISSION_PATH), gains=given)
    trials = [g for name, g in calls[2:] if name == NAMES[0]]  # after the shipped gains' two runs
    assert trials[0]["k"] == pytest.approx(2.0 * K0) and trials[0]["ggamma_fc"] == pytest.approx(1200.0)
    for t, g in zip(COMMISSION_PATH, trials[1:-1], strict=True):
        assert g["k"] == pytest.approx(K0 * 2.0**t, rel=1e-12)
        assert g["ggamma_fc"] == pytest.approx(1200.0 * t, rel=1e-12)
    assert trials[-1]["k"] == pytest.approx(2.0 * K0) and trials[-1]["ggamma_fc"] == pytest.approx(1500.0)


def test_given_gains_equal_to_the_shipped_ones_have_no_way_to_walk_and_no_trial_repeats_them(monkeypatch, io_file):
    """A model study that kept the starting gains gives them back: the points on the way would be the same gains
    measured three more times, so after the Coulomb rungs the sampler's trials follow at once."""
    from pneuservo.tuning.commission import COMMISSION_COULOMB_RUNGS

    run, calls = _fake_rig(monkeypatch, lambda name, g: {"rms": 0.01 * K0 / g["k"], "chatter": 0.01})
    _commission(io_file, run, trials=5, gains=GainsFile("apc", gains=to_dict(ApcGains()), note="the shipped gains"))
    trials = [g for name, g in calls[2:] if name == NAMES[0]]
    assert len(trials) == 5 and trials[0]["k"] == pytest.approx(K0)
    rungs = len(COMMISSION_COULOMB_RUNGS)
    assert all(g["k"] == pytest.approx(K0) and g["ggamma_fc"] > 0.0 for g in trials[1:1 + rungs])
    assert all(not (g["k"] == pytest.approx(K0) and g["ggamma_fc"] == pytest.approx(0.0)) for g in trials[1:])
    assert all(g["k"] != pytest.approx(K0) for g in trials[1 + rungs:])  # the sampler's, not the shipped K again


@pytest.mark.parametrize("given_rate", [0.0, 123.0])
def test_given_gains_are_measured_with_the_coulomb_term_at_each_rung_after_the_way(monkeypatch, io_file, given_rate):
    """Given K = 2 K0 and the Coulomb term off or weak: the trials after the given gains are the way from the shipped
    gains, then the same gains with the rate at each rung's share of its box (0–10·G_Γ[η] of the rig's starting
    gains)."""
    from pneuservo.plant import default_rig
    from pneuservo.sim.rig_defaults import rig_gains
    from pneuservo.tuning.commission import COMMISSION_COULOMB_RUNGS, COMMISSION_PATH

    run, calls = _fake_rig(monkeypatch, lambda name, g: {"rms": 0.01, "chatter": 0.01})
    given = GainsFile("apc", gains={**to_dict(ApcGains()), "k": 2.0 * K0, "ggamma_fc": given_rate}, note="model")
    _commission(io_file, run, trials=1 + len(COMMISSION_COULOMB_RUNGS) + len(COMMISSION_PATH), gains=given)
    trials = [g for name, g in calls[2:] if name == NAMES[0]]
    box_top = 10.0 * rig_gains(default_rig()).ggamma_eta  # docs/tuning.md: the rate's box ends at 10·G_Γ[η]
    way = trials[1:1 + len(COMMISSION_PATH)]
    for t, g in zip(COMMISSION_PATH, way, strict=True):
        assert g["k"] == pytest.approx(K0 * 2.0**t, rel=1e-12) and g["ggamma_fc"] == pytest.approx(given_rate * t)
    for share, g in zip(COMMISSION_COULOMB_RUNGS, trials[1 + len(way):], strict=True):
        assert g["k"] == pytest.approx(2.0 * K0) and g["ggamma_fc"] == pytest.approx(share * box_top, rel=1e-12)


def test_model_objections_judge_on_every_rig_of_the_study_s_set():
    """A model with a second rig (the paper's rig with a 20 % heavier moving mass): the calm force-loop gain passes on
    both, the wild one (g_f = 2) is rejected on each, named by its label."""
    from pneuservo.plant import default_rig
    from pneuservo.plant.rig_params import with_field_values
    from pneuservo.tuning.space import default_space

    rig = default_rig()
    heavier = with_field_values(rig, {"mechanics.moving_mass": 1.2 * rig.mechanics.moving_mass})
    space = tuple(d for d in default_space("apc", rig) if d.name == "g_f")
    model = commission_module.ModelCheck(rig, (*NAMES, "position_loaded"), others=(heavier,))
    assert model.rigs == (rig, heavier)
    why, checked = commission_module.model_objections("apc", model, NAMES, space,
                                                      {"calm": {"g_f": ApcGains().g_f}, "wild": {"g_f": 2.0}}, None)
    assert checked == ("position_loaded",) and why["calm"] == []
    assert {w.split(" / ")[0] for w in why["wild"]} == {"fitted", "plausible 1"}


def test_model_beside_reads_the_rig_and_scenarios_a_simulated_study_wrote(tmp_path):
    from pneuservo.plant import default_rig, save_rig

    assert commission_module.model_beside(tmp_path / "gains.toml") is None  # a hand-written gains file: no model
    save_rig(default_rig(), tmp_path / commission_module.MODEL_RIG_FILE)
    (tmp_path / "tune_summary.json").write_text('{"scenarios": ["position_adaptive", "position_loaded"]}')
    m = commission_module.model_beside(tmp_path / "gains.toml")
    assert m.scenarios == ("position_adaptive", "position_loaded") and m.rig == default_rig()
    assert m.others == () and m.rigs == (default_rig(),)
    (tmp_path / "tune_summary.json").write_text('{"scenarios": 3}')
    with pytest.raises(commission_module.ParameterError, match="'scenarios' must be a list"):
        commission_module.model_beside(tmp_path / "gains.toml")


def test_commissioning_moves_g_v_with_g_fd_at_the_given_ratio(monkeypatch, io_file, tmp_path):
    """Every trial runs G_v = r · G_fd with the given file's ratio r (not the shipped one), the box list has no G_v,
    and the file written keeps the tie; a kept shipped set keeps its own G_v."""

    def law(name, g):
        return {"rms": 0.01 * ApcGains().g_fd / g["g_fd"], "chatter": 0.01}

    run, calls = _fake_rig(monkeypatch, law)
    given_gains = {**to_dict(ApcGains()), "g_fd": 1.2 * ApcGains().g_fd, "g_v": 3.0 * 1.2 * ApcGains().g_fd}
    res = _commission(io_file, run, trials=6, gains=GainsFile("apc", gains=given_gains, note="tuned on a model"))
    assert "g_v" not in {d.name for d in res.space}
    trials = calls[2:]  # after the shipped gains' two runs
    assert trials and all(g["g_v"] == pytest.approx(3.0 * g["g_fd"], rel=1e-12) for _, g in trials)
    assert calls[0][1]["g_v"] == pytest.approx(ApcGains().g_v)  # the shipped run is untouched
    written = load_gains(write_outputs(res, tmp_path / "out")[0]).gains
    if res.measured["written"] == "tuned":
        assert written["g_v"] == pytest.approx(3.0 * written["g_fd"], rel=1e-12)
    else:
        assert written["g_v"] == pytest.approx(ApcGains().g_v)


@pytest.mark.parametrize("given", [None, "file"], ids=["from the shipped gains", "commissioning"])
def test_a_setting_added_with_param_is_reported_with_its_shipped_value(monkeypatch, io_file, tmp_path, given):
    """``--param c_init=0:80:linear`` adds a setting to the boxes: the study's report and gains file are written
    (the shipped and the given values of every dimension searched are known), and a trial run as the shipped
    gains is still recognised as them."""
    from pneuservo.control import ApcSettings
    from pneuservo.tuning.space import Dimension

    run, calls = _fake_rig(monkeypatch, lambda name, g: {"rms": 0.01 * K0 / g["k"], "chatter": 0.01})
    gains = None if given is None else GainsFile("apc", gains={**to_dict(ApcGains()), "k": 1.2 * K0}, note="model")
    cfg = StudyConfig(name="commission", storage=None, trials=3, population=1, seed=0)
    res = tune_on_rig(io_file, "fake calibration", "apc", cfg, rest=0.0, gains=gains, run=run,
                      params=(Dimension("c_init", "settings", 0.0, 80.0, log=False),))
    assert "c_init" in {d.name for d in res.space}
    assert res.values["shipped"]["c_init"] == ApcSettings().c_init
    assert res.values["start"]["c_init"] == ApcSettings().c_init
    summary = write_outputs(res, tmp_path / "out")
    text = (tmp_path / "out" / "tune_summary.md").read_text()
    assert any(line.startswith("| c_init |") for line in text.splitlines())
    assert load_gains(summary[0]).controller == "apc"
