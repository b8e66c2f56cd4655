"""``pneuservo tune`` as a user runs it: files, --gains in the other commands, bad input, --io."""

import json
from pathlib import Path

import pytest

from cli_runner import run_cli
from pneuservo.control.gains_file import load_gains
from pneuservo.sim.scenario import scenario_to_dict

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "examples" / "rigs" / "bore16_stroke30.toml"


@pytest.fixture(scope="module")
def short_file(tmp_path_factory, short_scenario):
    import tomli_w

    p = tmp_path_factory.mktemp("sc") / "short_sine.toml"
    p.write_text(tomli_w.dumps(scenario_to_dict(short_scenario)))
    return p


@pytest.fixture(scope="module")
def tuned(tmp_path_factory, short_file):
    """A small study on the smaller rig: 12 trials, one short scenario moved to the rig."""
    out = tmp_path_factory.mktemp("tune") / "out"
    res = run_cli(["tune", "--rig", str(SMALL), "--scenario", "position_adaptive", "--trials", "12",
                   "--population", "6", "--workers", "1", "--out", str(out)])
    return res, out


def test_tune_writes_its_files_and_a_loadable_gains_file(tuned):
    res, out = tuned
    assert res.exit_code == 0, res.output
    for name in ("gains.toml", "tune_history.png", "tune_importance.png", "tune_summary.md", "tune_summary.json",
                 "study.log"):
        assert (out / name).is_file(), name
    g = load_gains(out / "gains.toml")
    summary = json.loads((out / "tune_summary.json").read_text())
    assert g.controller == "apc" and summary["trials_done"] == 12
    tuned_values = summary["values"]["tuned"]
    assert all(g.gains[k] == pytest.approx(v) for k, v in tuned_values.items() if k in g.gains)
    assert summary["comparison"]["tuned"]["cost"] <= summary["comparison"]["start"]["cost"]  # the start is trial 0
    assert "best cost" in res.stdout and "position_adaptive" in res.stdout


def test_the_gains_file_runs_the_study_s_best_trial_in_simulate(tuned, tmp_path):
    """``simulate --rig R --gains gains.toml`` reproduces what the study measured for its best trial."""
    _, out = tuned
    res = run_cli(["simulate", "position_adaptive", "--rig", str(SMALL), "--gains", str(out / "gains.toml"),
                   "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "position_adaptive.metrics.json").read_text())
    summary = json.loads((out / "tune_summary.json").read_text())
    best = summary["comparison"]["tuned"]["per_scenario"][0]
    assert metrics["rms_norm"] == pytest.approx(best["rms_norm"], rel=1e-9)


def test_resuming_a_finished_study_with_a_bigger_budget_runs_only_the_rest(tuned):
    _, out = tuned
    res = run_cli(["tune", "--rig", str(SMALL), "--scenario", "position_adaptive", "--trials", "18", "--population",
                   "6", "--workers", "1", "--out", str(out), "--force", "--no-compare"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "tune_summary.json").read_text())
    assert summary["trials_done"] == 18 and summary["trials_this_run"] == 6


@pytest.mark.parametrize("args, words", [
    (["--param", "nope=1:2"], ["--param 'nope'", "not a tunable"]),
    (["--param", "k=5:1"], ["k = 5.0:1.0", "low bound must be below"]),
    (["--trials", "0"], ["--trials", "at least 1"]),
    (["--storage", "postgresql://nobody:pw@127.0.0.1:1/db"], ["cannot use the database"]),
    (["--storage", "/nonexistent/folder/study.log"], ["does not exist"]),
    (["--storage", ""], ["--storage: an empty path"]),
    (["--scenario", "force_sine_1hz"], ["force_chamber scenario", "judges position tracking"]),
    (["--scenario", "position_adaptive", "--weight", "1", "--weight", "2"], ["2 weights for 1"]),
    (["--controller", "lqr"], ["lqr"]),
    (["--robust", "100000"], ["--robust"]),
    (["--io", "examples/io_sim.toml", "--rig", "x.toml"], ["--io tunes on the rig"]),
    (["--calibration", "deadband.toml"], ["--calibration is for --io"]),
    (["--backend", "dask"], ["needs --scheduler"]),
    (["--scenario", "position_adaptive", "--weight", "0"], ["--weight 0: every weight is 0"]),
    # options a simulated study would ignore
    (["--rest", "5"], ["--rest is for --io"]),
    (["--percentile", "50"], ["--percentile 50: for --aggregate percentile"]),
    # boxes whose corners no run accepts: refused before the first trial (the study aborted at it, and its journal
    # then refused the corrected command)
    (["--scenario", "position_adaptive", "--trials", "2", "--param", "m_max=0.02:0.05"],
     ["--param m_max=0.02:0.05: no run accepts the controller at m_max = 0.02", "m_init = 0.1 kg"]),
    (["--scenario", "position_adaptive", "--trials", "2", "--param", "f0=300:400:linear"],
     ["--param f0=300:400: no run accepts the controller at f0 = 400", "chamber force caps"]),
    (["--scenario", "position_adaptive", "--trials", "2", "--param", "m_init=0.05:0.2", "--param", "m_max=0.1:0.3"],
     ["--param m_init=0.05:0.2, --param m_max=0.1:0.3", "at m_init = 0.2, m_max = 0.1"]),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, args, words):
    out = tmp_path / "out"
    res = run_cli(["tune", *args, "--out", str(out)], cwd=str(ROOT))
    assert res.exit_code == 2, res.output
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.output
    for w in words:
        assert w in res.stderr, res.stderr
    assert not out.exists()


def test_a_rig_file_that_fails_validation_is_one_line(tmp_path):
    bad = tmp_path / "rig.toml"
    bad.write_text("[cylinder]\nbore = -0.04\n")
    out = tmp_path / "out"
    res = run_cli(["tune", "--rig", str(bad), "--out", str(out)])
    assert res.exit_code == 2 and "bore" in res.stderr and res.stderr.count("\n") == 1
    assert not out.exists()


def test_outputs_are_never_replaced_without_force(tuned):
    _, out = tuned
    before = (out / "gains.toml").read_bytes()
    res = run_cli(["tune", "--rig", str(SMALL), "--trials", "12", "--out", str(out)])
    assert res.exit_code == 2 and "already exists" in res.stderr
    assert (out / "gains.toml").read_bytes() == before


def test_gains_files_are_checked_by_every_command_that_takes_them(tmp_path):
    bad = tmp_path / "gains.toml"
    bad.write_text('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "apc"\n[gains]\nk = -3.0\n')
    for cmd in (["simulate", "position_adaptive"], ["reproduce"], ["robustness", "--n", "2"],
                ["run", "position_adaptive", "--io", str(ROOT / "examples" / "io_sim.toml")]):
        res = run_cli([*cmd, "--gains", str(bad), "--out", str(tmp_path / "o")])
        assert res.exit_code == 2, (cmd, res.output)
        assert "gains.k" in res.stderr and res.stderr.count("\n") == 1, res.stderr
        assert not (tmp_path / "o").exists()


def _io_file(tmp_path, safety: str = "") -> Path:
    p = tmp_path / "io.toml"
    p.write_text('[io]\nbackend = "sim"\n[io.sim]\nrealtime = false\n' + safety)
    return p


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    p = tmp_path_factory.mktemp("cal") / "deadband.toml"
    assert run_cli(["calibrate", "--out", str(p)]).exit_code == 0
    return p


def test_tune_on_a_rig_through_the_runtime(tmp_path, calibration, short_file):
    """``--io`` on the sim backend: each trial one experiment through the runtime, population 1."""
    out = tmp_path / "out"
    res = run_cli(["tune", "--io", str(_io_file(tmp_path)), "--calibration", str(calibration), "--scenario",
                   str(short_file), "--trials", "3", "--rest", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "tune_summary.json").read_text())
    assert s["trials_done"] == 3 and s["study"]["population"] == 1 and s["best"]["cost"] < 0.1


def test_on_a_rig_a_safety_trip_fails_the_trial_and_counts(tmp_path, calibration, short_file):
    """A limit breach (x_max below the reference's top) sends the valves to 5 V and costs the trial."""
    out = tmp_path / "out"
    io = _io_file(tmp_path, "[io.safety]\nx_max = 0.03\n")
    res = run_cli(["tune", "--io", str(io), "--calibration", str(calibration), "--scenario", str(short_file),
                   "--trials", "2", "--rest", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "tune_summary.json").read_text())
    assert s["trials_done"] == 2 and s["best"]["cost"] == 10.0  # FAIL_COST: every trial tripped


def test_on_a_rig_a_box_no_run_accepts_is_refused_before_the_rig_moves(tmp_path, calibration, short_file):
    """A box whose corner no run accepts (m_max below the starting m_init) aborted the study at a trial, after the
    shipped gains had been measured on the rig, and left a journal behind."""
    out = tmp_path / "out"
    res = run_cli(["tune", "--io", str(_io_file(tmp_path)), "--calibration", str(calibration), "--scenario",
                   str(short_file), "--trials", "2", "--rest", "0", "--param", "m_max=0.02:0.05", "--out", str(out)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.output
    assert "--param m_max=0.02:0.05: no run accepts the controller at m_max = 0.02" in res.stderr
    assert not out.exists()


def test_tune_on_a_rig_needs_a_calibration_for_the_paper_s_controller(tmp_path):
    res = run_cli(["tune", "--io", str(_io_file(tmp_path)), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and "--calibration FILE" in res.stderr
    assert not (tmp_path / "out").exists()


def test_a_baseline_is_tuned_by_the_same_machinery(tmp_path):
    """``--controller pid``: the same study, a [baseline] gains file that simulate accepts for a PID run."""
    out = tmp_path / "out"
    res = run_cli(["tune", "--controller", "pid", "--scenario", "position_adaptive", "--trials", "6", "--population",
                   "3", "--workers", "1", "--no-compare", "--out", str(out)])
    assert res.exit_code == 0, res.output
    g = load_gains(out / "gains.toml")
    assert g.controller == "pid" and set(g.baseline) >= {"kp", "ki", "kd"}
    sim = run_cli(["simulate", "position_adaptive", "--set", "controller=pid", "--gains", str(out / "gains.toml"),
                   "--out", str(tmp_path / "sim")])
    assert sim.exit_code == 0, sim.output
    wrong = run_cli(["simulate", "position_adaptive", "--gains", str(out / "gains.toml"), "--out", str(tmp_path / "w")])
    assert wrong.exit_code == 2 and "for controller 'pid'" in wrong.stderr


def test_a_study_of_another_rig_is_not_resumed(tmp_path, short_file):
    """``--storage`` of a study tuned on the paper's rig, now with another rig: refused, nothing written."""
    first = tmp_path / "first"
    res = run_cli(["tune", "--controller", "pid", "--scenario", str(short_file), "--trials", "4", "--population", "4",
                   "--workers", "1", "--no-compare", "--out", str(first)])
    assert res.exit_code == 0, res.output
    other = tmp_path / "other"
    res = run_cli(["tune", "--controller", "pid", "--rig", str(ROOT / "examples" / "rigs" / "bore40_stroke100.toml"),
                   "--scenario", str(short_file), "--trials", "8", "--population", "4", "--workers", "1",
                   "--storage", str(first / "study.log"), "--out", str(other)])
    assert res.exit_code == 2, res.output
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.output
    assert "made for other parameters" in res.stderr and "the rig" in res.stderr and "--storage" in res.stderr
    assert not other.exists()


def test_the_gains_file_keeps_a_scenario_file_s_own_settings(tmp_path, short_scenario):
    """A scenario file's [apc.settings] win over the rig's in the study; the gains file must not undo them."""
    import dataclasses

    import tomli_w

    own = dataclasses.replace(short_scenario, name="own_settings", apc={"settings": {"f0": 30.0, "m_max": 0.5}})
    sc = tmp_path / "own_settings.toml"
    sc.write_text(tomli_w.dumps(scenario_to_dict(own)))
    out = tmp_path / "out"
    res = run_cli(["tune", "--scenario", str(sc), "--trials", "8", "--population", "4", "--workers", "1",
                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    g = load_gains(out / "gains.toml")
    assert g.settings["f0"] == 30.0 and g.settings["m_max"] == 0.5
    sim = run_cli(["simulate", str(sc), "--gains", str(out / "gains.toml"), "--out", str(tmp_path / "sim")])
    assert sim.exit_code == 0, sim.output
    metrics = json.loads((tmp_path / "sim" / "own_settings.metrics.json").read_text())
    best = json.loads((out / "tune_summary.json").read_text())["comparison"]["tuned"]["per_scenario"][0]
    assert metrics["rms_norm"] == pytest.approx(best["rms_norm"], rel=1e-9)
