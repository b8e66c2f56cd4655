"""``tune --io --gains``: a refinement on the rig (the ``sim`` backend here) in a trust region about given gains."""

import json

import pytest

from cli_runner import run_cli
from pneuservo.control import ApcGains
from pneuservo.control.gains_file import GainsFile, load_gains, save_gains
from pneuservo.params import ParameterError, to_dict
from pneuservo.plant.rig_params import default_rig
from pneuservo.sim.scenario import scenario_to_dict
from pneuservo.tuning.commission import TRUST_FACTOR, trust_space
from pneuservo.tuning.space import default_space
from pneuservo.tuning.tune import shipped_values


@pytest.fixture(scope="module")
def setup(tmp_path_factory, short_scenario):
    import tomli_w

    d = tmp_path_factory.mktemp("refine")
    sc = d / "short_sine.toml"
    sc.write_text(tomli_w.dumps(scenario_to_dict(short_scenario)))
    io = d / "io.toml"
    io.write_text('[io]\nbackend = "sim"\n[io.sim]\nrealtime = false\n')
    cal = d / "deadband.toml"
    assert run_cli(["calibrate", "--out", str(cal)]).exit_code == 0
    return d, sc, io, cal


def _gains_file(path, **changes):
    g = to_dict(ApcGains())
    g.update(changes)
    return save_gains(GainsFile("apc", gains=g, note="given"), path)


def _refine(setup, gains, out, trials=3):
    d, sc, io, cal = setup
    return run_cli(["tune", "--io", str(io), "--calibration", str(cal), "--gains", str(gains), "--scenario", str(sc),
                    "--trials", str(trials), "--rest", "0", "--out", str(out)])


def test_the_boxes_are_a_trust_region_about_the_given_gains():
    space = default_space("apc", default_rig())
    # a value inside each box (a linear box may start at 0, which has no ×/÷ neighbourhood)
    given = {d.name: 2.0 * (d.lo * d.hi) ** 0.5 if d.log else 0.5 * (d.lo + d.hi) for d in space}
    assert any(not d.log for d in space)  # the Coulomb-friction rate's box is linear from 0
    for d, box in zip(trust_space("apc", space, given), space):
        if box.log:
            assert d.lo == pytest.approx(given[d.name] / TRUST_FACTOR)
            assert d.hi == pytest.approx(given[d.name] * TRUST_FACTOR)
        else:  # a linear box has no scale to narrow by: the refinement searches it whole
            assert (d.lo, d.hi, d.log) == (box.lo, box.hi, False)
    with pytest.raises(ParameterError, match="must be a number > 1"):
        trust_space("apc", space, given, 1.0)


def test_refining_starts_from_the_given_gains_and_writes_the_best_measured(setup, tmp_path):
    given = _gains_file(tmp_path / "given.toml", k=4.0, lam=180.0)
    out = tmp_path / "out"
    res = _refine(setup, given, out)
    assert res.exit_code == 0, res.output
    s = json.loads((out / "tune_summary.json").read_text())
    box = {d["name"]: d for d in s["space"]}
    assert box["k"]["lo"] == pytest.approx(4.0 / 1.5) and box["k"]["hi"] == pytest.approx(4.0 * 1.5)
    assert s["values"]["start"]["k"] == 4.0 and s["values"]["start"]["lam"] == 180.0
    m = s["measured_on_rig"]
    assert m["written"] in ("tuned", "shipped") and min(m["best_trial_cost"], m["shipped_cost"]) < 0.1
    written = load_gains(out / "gains.toml").gains
    if m["written"] == "tuned":
        assert m["best_trial_cost"] <= m["shipped_cost"]
        assert written["k"] == pytest.approx(s["values"]["tuned"]["k"])
    assert "shipped gains measured on the rig" in res.stdout


def test_given_gains_worse_than_the_shipped_ones_leave_the_shipped_ones_written(setup, tmp_path):
    """Given gains whose whole trust region limit-cycles (G_f 10 × the shipped): the shipped gains are written."""
    given = _gains_file(tmp_path / "bad.toml", g_f=1.5)
    out = tmp_path / "out"
    res = _refine(setup, given, out, trials=2)
    assert res.exit_code == 0, res.output
    m = json.loads((out / "tune_summary.json").read_text())["measured_on_rig"]
    assert m["shipped_cost"] < m["best_trial_cost"] and m["written"] == "shipped"
    written = load_gains(out / "gains.toml").gains
    shipped = shipped_values("apc", default_space("apc", default_rig()))
    assert all(written[k] == pytest.approx(v) for k, v in shipped.items())


def test_gains_without_io_and_for_another_controller_are_refused(setup, tmp_path):
    d, sc, io, cal = setup
    given = _gains_file(tmp_path / "g.toml")
    res = run_cli(["tune", "--gains", str(given), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--gains is for --io" in res.stderr and not (tmp_path / "o").exists()
    res = run_cli(["tune", "--io", str(io), "--controller", "pid", "--gains", str(given), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "the file is for controller 'apc'" in res.stderr and not (tmp_path / "o").exists()


@pytest.mark.parametrize("value,words", [
    ("io.toml", "expected IO.toml:SCENARIO"),
    ("io.toml:", "expected IO.toml:SCENARIO"),
    ("missing.toml:position_loaded", "no such I/O file 'missing.toml'"),
    ("io.toml:no_such_scenario", "--setup io.toml: no built-in scenario 'no_such_scenario'"),
    ("io.toml:force_sine_1hz", "--setup io.toml 'force_sine_1hz': a force_chamber scenario"),
    ("io.toml:position_loaded --rest -1", "--rest = -1.0 s: must be a finite number in [0, 600]"),
])
def test_a_bad_setup_is_one_line_exit_2_nothing_written(setup, tmp_path, value, words, monkeypatch):
    d, sc, io, cal = setup
    monkeypatch.chdir(d)
    res = run_cli(["tune", "--io", str(io), "--calibration", str(cal), "--scenario", str(sc), "--setup",
                   *value.split(), "--trials", "1", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and words in res.stderr and "Traceback" not in res.output, res.output
    assert not (tmp_path / "o").exists()
    assert res.stdout == "", res.stdout  # refused before the study shows its progress
    res = run_cli(["tune", "--io", str(io), "--calibration", str(cal), "--scenario", str(sc), "--setup",
                   f"{io}:{sc}", "--setup", f"{io}:{sc}", "--trials", "1", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "measured twice on the same set-up" in res.stderr and not (tmp_path / "o").exists()
    res = run_cli(["tune", "--setup", "io.toml:position_loaded", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--setup is for --io" in res.stderr and not (tmp_path / "o").exists()


def test_a_setup_s_scenarios_are_measured_through_its_own_io_file(setup, tmp_path):
    """``--setup IO2:SCENARIO``: the shipped gains and every trial run that scenario on the second set-up too, named
    with its file; the summary's per-scenario rows hold both."""
    d, sc, io, cal = setup
    io2 = tmp_path / "io_second.toml"
    io2.write_text(io.read_text())
    out = tmp_path / "out"
    res = run_cli(["tune", "--io", str(io), "--calibration", str(cal), "--scenario", str(sc),
                   "--setup", f"{io2}:{sc}", "--trials", "2", "--rest", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "tune_summary.json").read_text())["measured_on_rig"]
    name = json.loads((out / "tune_summary.json").read_text())["scenarios"][0]
    assert [r["scenario"] for r in m["per_scenario"]] == [name, f"{name} (io_second.toml)"]
    assert all(len(c["figures"]) == 2 for c in m["candidates"])
    # the same simulated rig behind both files: the same figures
    assert m["per_scenario"][0]["shipped"]["rms_error_mm"] == pytest.approx(m["per_scenario"][1]["shipped"]["rms_error_mm"])


def test_a_setup_s_scenarios_run_on_its_own_rig_file_as_run_io_runs_them(setup, tmp_path):
    """A set-up whose rig file states a payload: commissioning moves its scenario to that rig (the mass estimate
    starts at moving mass plus payload), so the shipped gains' figure there is what `run --io` of that set-up
    measures, not the run of the main rig's starting settings on the loaded plant."""
    import tomli_w

    d, sc, io, cal = setup
    rig = tmp_path / "loaded_rig.toml"
    rig.write_text(tomli_w.dumps({"mechanics": {"payload_mass": 0.5}}))
    io2 = tmp_path / "io_loaded.toml"
    io2.write_text('[io]\nbackend = "sim"\nrig = "loaded_rig.toml"\n[io.sim]\nrealtime = false\n')
    out = tmp_path / "out"
    res = run_cli(["tune", "--io", str(io), "--calibration", str(cal), "--scenario", str(sc),
                   "--setup", f"{io2}:{sc}", "--trials", "1", "--rest", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "tune_summary.json").read_text())["measured_on_rig"]
    measured = m["per_scenario"][1]["shipped"]["rms_error_mm"]
    run = run_cli(["run", str(sc), "--io", str(io2), "--calibration", str(cal), "--out", str(tmp_path / "run"),
                   "--no-status"])
    assert run.exit_code == 0, run.output
    summary = json.loads(next((tmp_path / "run").glob("*_summary.json")).read_text())
    assert measured == pytest.approx(summary["metrics"]["rms_error"] * 1e3, rel=1e-9)
    assert measured != pytest.approx(m["per_scenario"][0]["shipped"]["rms_error_mm"], rel=1e-3)  # the payload shows
    # the gains file leaves the mass estimate's start to the rig of each set-up (not a note's "left to each scenario")
    written = load_gains(out / "gains.toml")
    assert "m_init" not in written.settings and "m_init" not in written.note, (written.settings, written.note)


def test_a_study_resumed_with_another_setup_file_is_refused(setup, tmp_path):
    """The set-ups' I/O tables are part of the study's fingerprint: the same journal with a set-up whose file now
    sets other safety limits is another study (one line, exit 2)."""
    d, sc, io, cal = setup
    io2 = tmp_path / "io_second.toml"
    io2.write_text(io.read_text())
    out = tmp_path / "out"
    def args(trials):
        return ["tune", "--io", str(io), "--calibration", str(cal), "--scenario", str(sc), "--setup", f"{io2}:{sc}",
                "--trials", str(trials), "--rest", "0", "--out", str(out), "--force"]

    assert run_cli(args(1)).exit_code == 0
    assert run_cli(args(2)).exit_code == 0  # the same set-up: the study resumes
    io2.write_text(io.read_text() + "[io.safety]\nx_min = 0.001\n")
    res = run_cli(args(3))
    assert res.exit_code == 2 and "made for other parameters" in res.stderr, res.output
    # ... before the rig runs anything (the shipped gains' reference experiments would take minutes on a real rig)
    from pneuservo.control import load_calibration
    from pneuservo.tuning.commission import tune_on_rig
    from pneuservo.tuning.study import StudyConfig

    ran = []

    def run(*args, **kwargs):
        ran.append(args[0].name)
        raise AssertionError("an experiment ran")

    config = StudyConfig(name="pneuservo-apc", storage=str(out / "study.log"), trials=3)
    with pytest.raises(ParameterError, match="made for other parameters"):
        tune_on_rig(io, load_calibration(cal), config=config, scenarios=[str(sc)], rest=0.0,
                    setups=[(io2, [str(sc)])], run=run)
    assert ran == []
