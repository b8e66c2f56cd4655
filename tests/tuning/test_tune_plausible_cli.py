"""``pneuservo tune --rig fit/rig.toml`` with a fit's report beside it: robust over the plausible set,
the per-rig summary and prediction.json; --plausible, --no-plausible, --amplitude, --offset."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pneuservo.plant.rig_params import load_rig

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "examples" / "rigs" / "bore16_stroke30.toml"


def _scenario_file(path: Path, scenario, rig_path: Path) -> Path:
    """``scenario`` moved to the rig of ``rig_path`` (its reference inside that rig's stroke), written to ``path``:
    a scenario file runs as written."""
    import tomli_w

    from pneuservo.sim.rig_defaults import rig_scenario
    from pneuservo.sim.scenario import scenario_to_dict

    path.write_text(tomli_w.dumps(scenario_to_dict(rig_scenario(scenario, load_rig(rig_path), move=True))))
    return path


def _fit(folder: Path, with_plausible: bool = True) -> Path:
    """A fitted rig (the 16 mm example) and a hand-made report beside it, as ``pneuservo identify`` writes them."""
    folder.mkdir(parents=True, exist_ok=True)
    rig_path = folder / "rig.toml"
    shutil.copy(SMALL, rig_path)
    rig = load_rig(rig_path)
    fields = [("valve_base.sonic_conductance", True, 0.1), ("valve_rod.overlap_negative", False, 0.03),
              ("mechanics.coulomb_friction", False, 0.1)]
    table = {"fields": [{"name": n, "value": getattr(getattr(rig, n.split(".")[0]), n.split(".")[1]), "log": log,
                         "lo": 0.0, "hi": 1e-5 if log else 4.5, "determined": True} for n, log, _ in fields],
             "covariance": np.diag([sd ** 2 for *_, sd in fields]).tolist(), "inflation": 3.0, "note": "by hand"}
    report = {"fit": {"cost": 0.01}, **({"plausible": table} if with_plausible else {})}
    (folder / "rig.report.json").write_text(json.dumps(report))
    return rig_path


@pytest.fixture(scope="module")
def robust_default(tmp_path_factory):
    """A study on a fitted rig with its report beside it, --robust left at its default, 4 trials."""
    base = tmp_path_factory.mktemp("fit")
    rig = _fit(base / "fit")
    out = base / "out"
    res = run_cli(["tune", "--rig", str(rig), "--scenario", "position_adaptive", "--amplitude", "0.008",
                   "--trials", "4", "--population", "4", "--workers", "1", "--out", str(out)])
    return res, out


def test_the_report_beside_the_rig_makes_the_study_robust_over_the_plausible_set(robust_default):
    res, out = robust_default
    assert res.exit_code == 0, res.output
    assert "rig set: 5 rigs: the fitted rig and 4 drawn from the fit's plausible set" in res.stdout
    s = json.loads((out / "tune_summary.json").read_text())
    assert s["rigs"] == 5 and s["rig_labels"] == ["fitted", "plausible 1", "plausible 2", "plausible 3", "plausible 4"]
    assert len(s["chatter_limits"]) == 5
    per_rig = s["comparison"]["tuned"]["per_scenario"][0]["per_rig"]
    assert [p["label"] for p in per_rig] == s["rig_labels"]
    md = (out / "tune_summary.md").read_text()
    assert "| position_adaptive | fitted |" in md and "| position_adaptive | plausible 4 |" in md
    assert "Predicted range on the real rig" in md and "worst rig" in md


def test_the_study_s_rigs_are_written_beside_its_gains_for_commissioning(robust_default):
    """model_rig.toml is the fitted rig, model_rig_set.toml the 4 others the study judged on (the same draws), and
    commissioning's model check reads all 5."""
    from pneuservo.tuning.commission import model_beside
    from pneuservo.tuning.tune import load_plausible, tuning_rigs

    _, out = robust_default
    fitted = load_rig(out / "model_rig.toml")
    drawn = tuning_rigs(fitted, 5, 0, load_plausible(out.parent / "fit" / "rig.report.json"))
    model = model_beside(out / "gains.toml")
    assert model.rig == fitted and model.others == drawn[1:] and len(model.rigs) == 5
    assert model.scenarios == ("position_adaptive",)


def test_prediction_json_is_the_fresh_prediction_set_and_matches_the_summary(robust_default):
    """The prediction is over 17 rigs drawn afresh (the fitted rig first; the others not the 5 tuned on); on the
    fitted rig, the rig both sets share, the same gains give the same figures as the comparison's."""
    _, out = robust_default
    s = json.loads((out / "tune_summary.json").read_text())
    p = json.loads((out / "prediction.json").read_text())
    assert p["schema"] == "pneuservo.prediction" and p["schema_version"] == 1 and p["controller"] == "apc"
    assert p["model_verdict"] is None  # the hand-made report has no verdict
    assert p["rigs"] == 17 and len(p["rig_labels"]) == 17 and p["rig_labels"][0] == "fitted"
    assert "drawn afresh" in p["rig_set"] and "not the rigs tuned on" in p["rig_set"]
    assert s["prediction"] == p
    md = (out / "tune_summary.md").read_text()
    assert "min – max over 17 rigs: the fitted rig and 16 drawn afresh" in md
    for key, label in (("scenarios", "tuned"), ("shipped_scenarios", "shipped")):
        entry = p[key]["position_adaptive"]
        fitted = s["comparison"][label]["per_scenario"][0]["per_rig"][0]
        assert entry["rms_error_mm"]["fitted"] == fitted["rms_error_mm"]
        assert entry["chatter_v"]["fitted"] == fitted["chatter"]
        for k in ("rms_error_mm", "chatter_v"):
            assert entry[k]["low"] <= entry[k]["fitted"] <= entry[k]["high"]
        tuned_on = [q["rms_error_mm"] for q in s["comparison"][label]["per_scenario"][0]["per_rig"]]
        assert entry["rms_error_mm"]["high"] not in tuned_on[1:] or entry["rms_error_mm"]["high"] == tuned_on[0]
        assert entry["amplitude_m"] == 0.008 and entry["offset_m"] == pytest.approx(0.015)  # 30 mm stroke: mid


def test_the_amplitude_reaches_the_runs(robust_default):
    """--amplitude 8 mm on the 30 mm stroke: the RMS share is of a 16 mm peak-to-peak."""
    _, out = robust_default
    p = json.loads((out / "tune_summary.json").read_text())["comparison"]["start"]["per_scenario"][0]["per_rig"][0]
    assert p["rms_error_mm"] == pytest.approx(1e3 * p["rms_norm"] * 0.016, rel=1e-6)


def test_no_plausible_and_robust_0_tune_on_the_rig_alone(tmp_path, short_scenario):
    rig = _fit(tmp_path / "fit")
    sc = _scenario_file(tmp_path / "short.toml", short_scenario, rig)
    for extra in (["--no-plausible"], ["--robust", "0"]):
        out = tmp_path / f"out{len(extra)}"
        res = run_cli(["tune", "--rig", str(rig), "--scenario", str(sc), *extra, "--trials", "2", "--population", "2",
                       "--workers", "1", "--no-compare", "--out", str(out)])
        assert res.exit_code == 0, res.output
        assert "rig set: the rig alone" in res.stdout
        assert json.loads((out / "tune_summary.json").read_text())["rigs"] == 1
    # a study on one rig writes an empty set, so a set of an earlier study in the same folder never stays behind
    from pneuservo.plant import default_rig, save_rigs
    from pneuservo.tuning.commission import MODEL_SET_FILE, model_beside

    save_rigs((default_rig(),), out / MODEL_SET_FILE, overwrite=True)  # as an earlier 2-rig study left it
    res = run_cli(["tune", "--rig", str(rig), "--scenario", str(sc), "--robust", "0", "--trials", "2",
                   "--population", "2", "--workers", "1", "--no-compare", "--out", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert model_beside(out / "gains.toml").others == ()


def test_a_report_without_a_plausible_set_is_said_and_left_out(tmp_path, short_scenario):
    rig = _fit(tmp_path / "fit", with_plausible=False)
    sc = _scenario_file(tmp_path / "short.toml", short_scenario, rig)
    res = run_cli(["tune", "--rig", str(rig), "--scenario", str(sc), "--robust", "2", "--trials", "2",
                   "--population", "2", "--workers", "1", "--no-compare", "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    assert "has no plausible set" in res.stdout and "2 rigs: the rig and 1 drawn around it" in res.stdout


@pytest.mark.parametrize("args, words", [
    (["--amplitude", "0.02"], ["--amplitude 0.02 m: must lie in (0, 0.015] m"]),
    (["--offset", "0.002"], ["--offset 0.002 m: with the amplitude"]),
    (["--plausible", "PLAIN", "--no-plausible"], ["give one of them"]),
    (["--plausible", "PLAIN"], ["has no 'plausible' set"]),
    (["--plausible", "MISSING"], ["no such file"]),
    (["--plausible", "STALE"], ["belongs to another fit"]),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, args, words):
    rig = _fit(tmp_path / "fit")
    plain = _fit(tmp_path / "plain", with_plausible=False).with_name("rig.report.json")
    stale = tmp_path / "stale.report.json"
    report = json.loads((tmp_path / "fit" / "rig.report.json").read_text())
    report["plausible"]["fields"][1]["value"] = 0.9
    stale.write_text(json.dumps(report))
    files = {"PLAIN": str(plain), "MISSING": str(tmp_path / "missing.json"), "STALE": str(stale)}
    out = tmp_path / "out"
    res = run_cli(["tune", "--rig", str(rig), *(files.get(a, a) for a in args), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.output
    for w in words:
        assert w in res.stderr, res.stderr
    assert not out.exists()


def test_simulate_with_a_fit_s_report_prints_the_predicted_range(tmp_path):
    """``simulate NAME --rig fit/rig.toml``: the RMS range over the plausible set, the fitted rig's being the run's."""
    import re

    rig = _fit(tmp_path / "fit")
    out = tmp_path / "sim"
    res = run_cli(["simulate", "position_adaptive", "--rig", str(rig), "--out", str(out)])
    assert res.exit_code == 0, res.output
    m = re.search(r"plausible set \(5 rigs, .*\): ([0-9.]+) mm on the fitted rig, ([0-9.]+)–([0-9.]+) mm", res.stdout)
    assert m, res.stdout
    fitted, low, high = (float(x) for x in m.groups())
    metrics = json.loads((out / "position_adaptive.metrics.json").read_text())
    assert fitted == pytest.approx(1e3 * metrics["rms_error"], abs=6e-4) and low <= fitted <= high and low < high
    plain = _fit(tmp_path / "plain", with_plausible=False)
    res = run_cli(["simulate", "position_adaptive", "--rig", str(plain), "--out", str(tmp_path / "sim2")])
    assert res.exit_code == 0 and "plausible set" not in res.stdout


@pytest.mark.parametrize("tunable", [False, True])
def test_a_fit_not_good_enough_to_tune_on_is_one_warning_recorded_in_the_summary(tmp_path, tunable):
    """The report beside the rig says the model is not good enough: one yellow warning naming commissioning on the
    rig (``tune --io … --gains``), and the same words in tune_summary; a tunable verdict gives none."""
    rig = _fit(tmp_path / "fit", with_plausible=False)
    report = json.loads((tmp_path / "fit" / "rig.report.json").read_text())
    report["verdict"] = {"tunable": tunable, "level": "not good enough" if not tunable else "good",
                         "reason": "it misses the held-back data by up to 9 % of a signal's range (more than 2 %); "
                                   "gains tuned on it may fail on the rig."}
    (tmp_path / "fit" / "rig.report.json").write_text(json.dumps(report))
    out = tmp_path / "out"
    res = run_cli(["tune", "--rig", str(rig), "--scenario", "position_adaptive", "--amplitude", "0.008",
                   "--trials", "2", "--population", "2", "--workers", "1", "--no-compare", "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "tune_summary.json").read_text())
    if tunable:
        assert "warning" not in res.stderr and s["warnings"] == []
        return
    assert res.stderr.count("warning:") == 1 and "not good enough to tune on" in res.stderr
    assert "tune --io" in res.stderr and "--gains" in res.stderr and "docs/tuning.md" in res.stderr
    assert len(s["warnings"]) == 1 and "misses the held-back data by up to 9 %" in s["warnings"][0]
    assert "not good enough to tune on" in (out / "tune_summary.md").read_text()


def test_a_fit_not_good_enough_narrows_every_box_about_the_starting_gains(tmp_path):
    """The report's verdict reaches the study (load_plausible); "not good enough" searches ×/÷ 2 about the rig's
    starting gains (and up to the shipped ones), "good" the full boxes; the summary says why."""
    from pneuservo.control.gains_file import load_gains
    from pneuservo.tuning.commission import trust_space
    from pneuservo.tuning.space import default_space
    from pneuservo.tuning.tune import MODEL_TRUST, load_plausible, model_trust, shipped_values, start_values

    rig_path = _fit(tmp_path / "fit")
    report = json.loads((tmp_path / "fit" / "rig.report.json").read_text())
    assert model_trust(load_plausible(tmp_path / "fit" / "rig.report.json")) is None  # no verdict: full boxes
    for level in ("good", "usable", "not good enough"):
        report["verdict"] = {"tunable": level != "not good enough", "level": level, "reason": "…"}
        (tmp_path / "fit" / "rig.report.json").write_text(json.dumps(report))
        table = load_plausible(tmp_path / "fit" / "rig.report.json")
        assert table["verdict"] == level and model_trust(table) == MODEL_TRUST[level]
    rig = load_rig(rig_path)
    full = default_space("apc", rig)
    start, shipped = start_values("apc", rig, full, clip=False), shipped_values("apc", full)
    out = tmp_path / "out"
    res = run_cli(["tune", "--rig", str(rig_path), "--scenario", "position_adaptive", "--amplitude", "0.008",
                   "--trials", "2", "--population", "2", "--workers", "1", "--robust", "1", "--no-compare",
                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "tune_summary.json").read_text())
    boxes = {d["name"]: (d["lo"], d["hi"]) for d in s["space"]}
    assert "g_v" not in boxes  # G_v follows G_fd at the starting ratio
    gains = load_gains(out / "gains.toml").gains
    assert gains["g_v"] == pytest.approx(start["g_v"] / start["g_fd"] * gains["g_fd"], rel=1e-12)
    for d in trust_space("apc", full, start, 2.0, include=shipped):
        if d.name == "g_v":
            continue
        assert boxes[d.name] == pytest.approx((d.lo, d.hi))
        lo = min(start[d.name] / 2.0, shipped[d.name])
        assert boxes[d.name][0] == pytest.approx(max(lo, next(f.lo for f in full if f.name == d.name)))
    assert any("×/÷ 2 of the rig's starting gains" in w and "G_v follows G_fd" in w and "not good enough" in w
               for w in s["warnings"])


def test_prediction_rigs_sets_the_prediction_set_and_is_checked(tmp_path):
    """--prediction-rigs sets the set; the fit's verdict goes into prediction.json, for run --io to say whether the
    range is a bound."""
    rig = _fit(tmp_path / "fit")
    report_path = tmp_path / "fit" / "rig.report.json"
    report = json.loads(report_path.read_text())
    report["verdict"] = {"tunable": False, "level": "not good enough", "reason": "…"}
    report_path.write_text(json.dumps(report))
    out = tmp_path / "out"
    res = run_cli(["tune", "--rig", str(rig), "--scenario", "position_adaptive", "--amplitude", "0.008",
                   "--trials", "2", "--population", "2", "--workers", "1", "--robust", "1",
                   "--prediction-rigs", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    p = json.loads((out / "prediction.json").read_text())
    assert p["rigs"] == 3 and p["rig_labels"] == ["fitted", "plausible 1", "plausible 2"]
    assert p["model_verdict"] == "not good enough"
    bad = run_cli(["tune", "--rig", str(rig), "--prediction-rigs", "-1", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "--prediction-rigs" in bad.stderr and not (tmp_path / "bad").exists()


def test_a_scenario_file_whose_reference_leaves_the_rigs_stroke_is_refused_before_any_run(tmp_path, short_scenario):
    """Written for the paper's 50.8 mm stroke, run as written on the 30 mm rig: refused in one line before the
    rigs' deadband learning, not after it."""
    import tomli_w

    from pneuservo.sim.scenario import scenario_to_dict

    rig = _fit(tmp_path / "fit")
    sc = tmp_path / "paper.toml"
    sc.write_text(tomli_w.dumps(scenario_to_dict(short_scenario)))
    res = run_cli(["tune", "--rig", str(rig), "--scenario", str(sc), "--trials", "2", "--workers", "1",
                   "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and "outside the rig's stroke [0, 30] mm" in res.stderr, res.output
    assert "calibrating" not in res.output and res.stderr.count("\n") == 1
