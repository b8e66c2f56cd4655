"""The plant backend (the user's plant in Python behind the runtime), controller_from_files, run's prediction check."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pneuservo.params import ParameterError
from pneuservo.rt.config import BackendName, IoConfig, PlantIo, load_io_config

from . import tiny_plant
from .helpers import play_learning, play_programme_on, play_scenario, short_learning, short_position

pytestmark = pytest.mark.untimed  # no wall-clock waits: the first pass (tests/conftest.py)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
TINY = Path(tiny_plant.__file__)
#: the test plant as a module target: the tests see the plants it made (tiny_plant.MADE)
MODULE_TARGET = f"{tiny_plant.__name__}:make_plant"
SHORT = ["--set", "duration=0.6", "--set", "metrics_start=0.3"]


def plant_cfg(target: str = MODULE_TARGET, **options) -> IoConfig:
    return IoConfig(backend=BackendName.PLANT, plant=PlantIo(target=target, options=options))


def write_io(folder: Path, target: str = MODULE_TARGET, options: str = "", extra: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "io.toml"
    opts = f"options = {{ {options} }}\n" if options else ""
    path.write_text(f'[io]\nbackend = "plant"\n{extra}[io.plant]\ntarget = "{target}"\n{opts}')
    return path


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------ the backend through the runtime
def test_a_run_drives_the_users_plant_with_the_controllers_commands():
    tiny_plant.MADE.clear()
    sc = short_position(0.5)
    report = play_scenario(sc, plant_cfg(), install_signals=False)
    assert report.exit_code == 0 and report.outcome.completed
    plant = tiny_plant.MADE[-1]
    assert plant.resets[-1] is False and plant.closed
    r = report.result
    # every period one write, with the commands the controller computed (clipped to 0-10 V), which the log shows
    writes = np.array(plant.writes)
    # ... and one more period at 5 V as the runtime closes: the last commands the plant is left with
    assert len(writes) == report.outcome.samples + 1 == 501 and tuple(writes[-1]) == (5.0, 5.0)
    writes = writes[:-1]
    assert np.array_equal(writes[:, 0], np.clip(r["u1_cmd"], 0.0, 10.0))
    assert np.array_equal(writes[:, 1], np.clip(r["u2_cmd"], 0.0, 10.0))
    assert np.array_equal(r["u1"], writes[:, 0])
    # the controller moved the rod (not only held it): the plant responded to the commands
    assert np.ptp(r["x_meas"]) > 2e-3
    assert r.metadata["rt"]["backend"]["backend"] == "plant" and r.metadata["rt"]["strategy"] == "free"
    assert np.all(np.isnan(r["v"]))  # no plant truth: the velocity is unknown
    assert report.summary["metrics"]["finite"]  # ... which does not make the run 'not finite'


def test_clamped_is_signalled_for_learning_force_and_blocked_programme_runs():
    from pneuservo.sim.programme import Programme, Segment
    from pneuservo.sim.scenario import Calibration, builtin_scenario

    tiny_plant.MADE.clear()
    assert play_learning(plant_cfg(), short_learning(0.5, (0.5,)), install_signals=False).exit_code == 0
    force = builtin_scenario("force_sine_1hz").replace(duration=0.3, metrics_start=0.1, calibration=Calibration.NONE)
    assert play_scenario(force, plant_cfg(), install_signals=False).exit_code == 0
    blocked = Programme("clamped", "hold at 5 V", True, (Segment("hold", 0.2, u1=5.0, u2=5.0),))
    assert play_programme_on(blocked, plant_cfg(), install_signals=False).exit_code == 0
    assert play_scenario(short_position(0.2), plant_cfg(), install_signals=False).exit_code == 0
    assert [p.resets[-1] for p in tiny_plant.MADE] == [True, True, True, False]


def test_safe_holds_5V_for_periods_the_plant_still_lives_through():
    from pneuservo.rt.backends.plant import PlantBackend
    from pneuservo.rt.io import RunContext
    from pneuservo.sim.instance import instantiate
    from pneuservo.sim.plan import prepare

    tiny_plant.MADE.clear()
    backend = PlantBackend(plant_cfg(), RunContext(instantiate(prepare(short_position(0.2)))))
    backend.open()
    backend.start(0.001)
    assert backend.read(0).index == 0
    assert backend.write(12.0, -1.0) == (10.0, 0.0)  # clipped before the plant sees them
    backend.safe()
    s = backend.read(4)  # a paced loop that skipped deadlines 1-3: the plant lived through them at 5 V
    assert s.index == 4 and s.t == pytest.approx(0.004)
    assert tiny_plant.MADE[-1].writes == [(10.0, 0.0), (5.0, 5.0), (5.0, 5.0), (5.0, 5.0)]
    backend.close()
    assert tiny_plant.MADE[-1].closed


def test_a_plant_whose_close_fails_is_reported_and_the_safe_state_not_confirmed(tmp_path):
    from pneuservo.rt.backends.plant import PlantBackend
    from pneuservo.rt.io import RunContext
    from pneuservo.sim.instance import instantiate
    from pneuservo.sim.logs import open_log
    from pneuservo.sim.plan import prepare

    expected = ("plant backend: closing plant tiny_plant.py:make_plant failed "
                "(OSError: the model's log file could not be flushed)")
    backend = PlantBackend(plant_cfg(f"{TINY}:make_plant", fail_close=True),
                           RunContext(instantiate(prepare(short_position(0.2)))))
    backend.open()
    backend.close()
    backend.close()  # idempotent: the plant is released, and the failure said, once
    assert backend.safe_failures == [expected]
    # through the runtime: the line on stderr, a non-zero exit code, safe_confirmed = false in the log
    io = write_io(tmp_path, f"{TINY}:make_plant", "fail_close = true")
    res = run_cli(["run", "position_adaptive", "--io", io, "--out", tmp_path / "out", "--no-status",
                   "--set", "calibration=none", *SHORT])
    assert res.exit_code == 1, res.output
    assert expected in res.stderr.splitlines()
    rt = open_log(tmp_path / "out" / "position_adaptive.parquet").metadata["rt"]
    assert rt["safe_confirmed"] is False and rt["safe_failures"] == [expected]


# ------------------------------------------------------------------ user errors and plant failures
@pytest.mark.parametrize("target, options, words", [
    ("missing.py:make_plant", "", "no such file"),
    (f"{TINY}:no_such", "", "has no 'no_such'"),
    (f"{TINY}:NOT_CALLABLE", "", "is a int, not a callable"),
    (f"{TINY}:not_a_plant", "", "without reset(), read(), write()"),
    (f"{TINY}:make_plant", "colour = 3", "raised TypeError"),
    (f"{TINY}:make_plant", "period = 0.002", "period = 0.002 s differs from the rig's control_period 0.001 s"),
    (f"{TINY}:make_plant", "bad_at = 0, bad_value = [1.0, 2.0]", "read() returned [1.0, 2.0] after reset"),
    (f"{TINY}:make_plant", "bad_at = 0, bad_value = [0.0, nan, 2e5]", "non-finite measurement after reset"),
    ("no_such_package.plant:make", "", "cannot import no_such_package.plant"),
    ("make_plant", "", "expected 'FILE.py:callable'"),
])
def test_a_plant_that_cannot_run_is_one_line_before_the_run(tmp_path, target, options, words):
    io = write_io(tmp_path, target, options)
    out = tmp_path / "out"
    res = run_cli(["run", "position_adaptive", "--io", io, "--out", out, "--no-status", "--set", "calibration=none",
                   *SHORT])
    assert res.exit_code == 2, res.output
    assert words in one_line(res.stderr)
    assert not out.exists() or not any(out.iterdir())  # nothing written


@pytest.mark.parametrize("options, words", [
    ("fail_at = 100", "raised RuntimeError: the model's solver gave up at sample 100"),
    ("bad_at = 100, bad_value = [0.02, inf, 3e5]", "non-finite measurement at sample 100"),
    ("bad_at = 100, bad_value = 'x'", "read() returned 'x' at sample 100"),
])
def test_a_plant_failing_during_the_run_trips_the_safe_state_in_one_line(tmp_path, options, words):
    io = write_io(tmp_path, f"{TINY}:make_plant", options)
    res = run_cli(["run", "position_adaptive", "--io", io, "--out", tmp_path / "out", "--no-status",
                   "--set", "calibration=none", *SHORT])
    assert res.exit_code == 1, res.output
    lines = res.stderr.strip().splitlines()
    if "fail_at" in options:  # its write raises again for the 5 V the runtime then hands it: said, not confirmed
        assert len(lines) == 2 and "5 V to both valves of plant tiny_plant.py:make_plant failed" in lines[0], lines
        assert "the model's solver gave up" in lines[0]
        lines = lines[1:]
    line = one_line("\n".join(lines))
    # a failed write trips at its sample, a failed read at the last sample read (rt/loop.py)
    assert "run stopped: safe state (both valves at 5 V) at sample " in line
    assert "backend error" in line and "plant tiny_plant.py:make_plant: " in line and words in line
    from pneuservo.sim.logs import open_log

    result = open_log(tmp_path / "out" / "position_adaptive.parquet")
    trip = result.metadata["rt"]["trip"]
    assert trip["reason"] == "backend_error" and trip["index"] == (100 if "write" in options or "fail" in options else 99)
    assert f"at sample {trip['index']} " in line
    assert result.t[-1] <= 0.1 + 1e-12  # the run ended at the failure: nothing was asked of the plant after it


@pytest.mark.parametrize("options", [{}, {"bad_at": 100, "bad_value": "x"}, {"exit_at": 100}])
def test_the_plant_is_left_at_5V_when_the_run_ends_or_fails(options):
    """The last commands the plant gets are 5 V (a plant may be a gateway to real valves, which keep the last
    command): after a completed run, a reading that failed, or the plant's own sys.exit() in read()."""
    tiny_plant.MADE.clear()
    report = play_scenario(short_position(0.2), plant_cfg(**options), install_signals=False)
    plant = tiny_plant.MADE[-1]
    assert plant.writes[-1] == (5.0, 5.0) and plant.writes[-2] != (5.0, 5.0) and plant.closed
    assert report.outcome.completed == (not options)
    if options:
        trip = report.outcome.trip
        assert trip.reason.name == "BACKEND_ERROR" and ("SystemExit" in trip.message) == ("exit_at" in options)
        assert report.exit_code != 0


def test_the_plant_table_is_checked_and_a_relative_file_is_the_io_files_neighbour(tmp_path):
    path = write_io(tmp_path / "a")
    path.write_text(path.read_text() + "optons = {}\n")
    with pytest.raises(ParameterError, match=r"io.plant: unknown key 'optons'"):
        load_io_config(path)
    path = write_io(tmp_path / "b", target="")
    with pytest.raises(ParameterError, match=r"io.plant.target: required with backend = 'plant'"):
        load_io_config(path)
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "tiny.py").write_text(TINY.read_text())
    cfg = load_io_config(write_io(tmp_path / "c", target="tiny.py:make_plant", options="flow = 0.003"))
    assert cfg.plant.target == f"{tmp_path / 'c' / 'tiny.py'}:make_plant" and cfg.plant.options == {"flow": 0.003}
    assert play_scenario(short_position(0.2), cfg, install_signals=False).exit_code == 0


# ------------------------------------------------------------------ every runtime command against the plant
@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """``pneuservo calibrate --io`` on the test plant (the full deadband-learning programme, 82 s of plant time)."""
    folder = tmp_path_factory.mktemp("plant")
    io = write_io(folder, f"{TINY}:make_plant")
    res = run_cli(["calibrate", "--io", io, "--out", folder / "deadband.toml"])
    assert res.exit_code == 0, res.output
    return folder, io, folder / "deadband.toml"


def test_calibrate_run_programme_and_tune_run_against_the_plant(calibrated, tmp_path):
    from pneuservo.control import load_calibration, load_gains

    folder, io, cal = calibrated
    load_calibration(cal)  # a readable calibration file
    res = run_cli(["run", "position_adaptive", "--io", io, "--calibration", cal, "--out", tmp_path / "run",
                   "--no-status", *SHORT])
    assert res.exit_code == 0, res.output
    assert "position_adaptive on plant: 600 samples" in res.stdout and "RMS error" in res.stdout
    # a clamped-rod programme of `pneuservo excitation` (cut short), and --rod-clamped
    from pneuservo.sim.programme import Programme, Segment

    prog = Programme("clamped_steps", "steps", True, (Segment("hold", 0.2, u1=6.0, u2=4.0),)).save(
        tmp_path / "clamped_steps.toml")
    for extra in ([], ["--rod-clamped"]):
        res = run_cli(["run", prog, "--io", io, "--out", tmp_path / f"prog{len(extra)}", "--no-status", *extra])
        assert res.exit_code == 0, res.output
        assert "open loop on your plant (plant backend), rod clamped at mid-stroke" in res.stdout
    # tune --io: two trials of a short scenario
    short = tmp_path / "short.toml"
    short.write_text('name = "short_sine"\nmode = "position"\nduration = 0.6\nmetrics_start = 0.3\n'
                     '[reference]\nkind = "sine"\namplitude = 0.01\noffset = 0.0254\nfrequency = 2.0\n')
    res = run_cli(["tune", "--io", io, "--calibration", cal, "--scenario", short, "--trials", "2", "--rest", "0",
                   "--out", tmp_path / "tune"])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "tune" / "tune_summary.json").read_text())
    assert summary  # the study's report
    load_gains(tmp_path / "tune" / "gains.toml")
    assert "best cost 10 " not in res.output  # trials that ran on the plant were judged, not failed


def test_a_loaded_run_on_a_rig_file_without_the_payload_says_where_the_mass_estimate_starts(calibrated, tmp_path):
    """``run position_loaded --io``: the weight the scenario hangs (16.9 N on the paper-sized rig, 1.72 kg) and a rig
    file stating no payload: one yellow note naming payload_mass and the mass estimate's start; none once the rig
    file states the payload (docs/tuning.md, "A set-up that carries a payload")."""
    folder, _, cal = calibrated
    for payload, noted in ((0.0, True), (16.9 / 9.80665, False)):
        d = tmp_path / f"p{payload:.2f}"
        d.mkdir()
        (d / "rig.toml").write_text(f"[mechanics]\npayload_mass = {payload!r}\n")
        io = write_io(d, f"{TINY}:make_plant", extra='rig = "rig.toml"\n')
        res = run_cli(["run", "position_loaded", "--io", io, "--calibration", cal, "--out", d / "run", "--no-status",
                       *SHORT])
        assert res.exit_code == 0, res.output
        said = "payload_mass = 0 kg, so the controller's mass estimate starts at 0.1 kg" in " ".join(res.stderr.split())
        assert said == noted, res.stderr


# ------------------------------------------------------------------ the prediction beside the gains
def prediction_doc(name: str = "position_adaptive", low: float = 0.01, high: float = 50.0, **entry) -> dict:
    figures = {"rms_error_mm": {"fitted": (low + high) / 2, "low": low, "high": high},
               "chatter_v": {"fitted": 0.01, "low": 0.005, "high": 0.02}, "amplitude_m": 0.019, "offset_m": 0.0254}
    figures.update(entry)
    return {"schema": "pneuservo.prediction", "schema_version": 1, "controller": "apc", "rigs": 3,
            "scenarios": {name: figures}, "shipped_scenarios": None}


@pytest.fixture()
def tuned(tmp_path):
    from pneuservo.control import GainsFile, save_gains

    folder = tmp_path / "tuned"
    folder.mkdir()
    save_gains(GainsFile.from_gains("apc", {"k": 5.0}), folder / "gains.toml")
    return folder


def run_with_prediction(tmp_path, gains_dir, doc, *extra):
    if doc is not None:
        (gains_dir / "prediction.json").write_text(json.dumps(doc))
    return run_cli(["run", "position_adaptive", "--io", EXAMPLES / "io_sim.toml", "--gains", gains_dir / "gains.toml",
                    "--out", tmp_path / "out", "--no-status", "--set", "calibration=none", *SHORT, *extra])


@pytest.mark.parametrize("low, high, verdict, words", [
    (0.001, 100.0, "inside", "inside the predicted"),
    (0.001, 0.002, "above", "ABOVE the predicted 0.001-0.002 mm (fitted rig 0.0015 mm): the model of the rig misses "
                            "something; tune on the rig (tune --io, docs/tuning.md)"),
    (60.0, 100.0, "below", "below the predicted 60.00-100.00 mm"),
])
def test_run_compares_the_measured_error_with_the_prediction_beside_the_gains(tmp_path, tuned, low, high, verdict,
                                                                               words):
    res = run_with_prediction(tmp_path, tuned, prediction_doc(low=low, high=high))
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "out" / "position_adaptive_summary.json").read_text())
    p = summary["prediction"]
    assert p["verdict"] == verdict and p["found"] and p["file"] == str(tuned / "prediction.json")
    assert p["measured_rms_error_mm"] == pytest.approx(summary["metrics"]["rms_error"] * 1e3, rel=1e-12)
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("measured "))
    assert line == p["line"] and words in line and f"measured {p['measured_rms_error_mm']:.2f} mm RMS" in line
    assert "warning" not in res.stderr  # the reference is the predicted one


@pytest.mark.parametrize("low, high, verdict", [(0.001, 100.0, "inside"), (0.001, 0.002, "above"),
                                                (60.0, 100.0, "below")])
def test_a_prediction_of_a_model_not_good_enough_is_said_to_be_no_bound(tmp_path, tuned, low, high, verdict):
    """prediction.json's model_verdict "not good enough" (the fit's, as tune writes it): whichever way the run falls,
    the line says the range is no bound; another verdict adds nothing."""
    res = run_with_prediction(tmp_path, tuned, {**prediction_doc(low=low, high=high), "model_verdict": "not good enough"})
    assert res.exit_code == 0, res.output
    p = json.loads((tmp_path / "out" / "position_adaptive_summary.json").read_text())["prediction"]
    assert p["verdict"] == verdict
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("measured "))
    assert line == p["line"] and "not good enough to tune on" in line
    if verdict != "above":
        assert "its range is no bound: commission the gains on the rig (tune --io --gains, docs/tuning.md)" in line
    res = run_with_prediction(tmp_path, tuned, {**prediction_doc(low=low, high=high), "model_verdict": "usable"},
                              "--force")
    assert res.exit_code == 0, res.output
    assert "not good enough" not in res.stdout


def test_a_scenario_not_predicted_or_another_reference_is_said_in_one_line(tmp_path, tuned):
    res = run_with_prediction(tmp_path, tuned, prediction_doc(name="position_sine_5hz"))
    assert res.exit_code == 0, res.output
    assert "no prediction for scenario 'position_adaptive' (it predicts position_sine_5hz); no comparison" in res.stdout
    res = run_with_prediction(tmp_path, tuned, prediction_doc(amplitude_m=0.01), "--force")
    assert res.exit_code == 0, res.output
    assert "reference amplitude 19.000 mm (predicted for 10.000 mm)" in one_line(res.stderr)
    # --prediction FILE names one elsewhere; nulls (failed predicting runs) are read
    other = tmp_path / "elsewhere.json"
    other.write_text(json.dumps(prediction_doc(rms_error_mm={"fitted": None, "low": 0.001, "high": None})))
    res = run_with_prediction(tmp_path, tuned, None, "--force", "--prediction", other)
    assert res.exit_code == 0, res.output
    assert "0.001 mm or more (the fitted rig's run failed)" in res.stdout


@pytest.mark.parametrize("doc, words", [
    ("{not json", "not a readable JSON file"),
    ({"schema": "pneuservo.gains"}, "schema = 'pneuservo.gains': expected 'pneuservo.prediction'"),
    ({**prediction_doc(), "schema_version": 2}, "schema_version = 2"),
    ({**prediction_doc(), "controller": "pid"}, "controller = 'pid', but the gains are for 'apc'"),
    (prediction_doc(rms_error_mm={"fitted": 1.0, "low": 2.0, "high": 1.0}), "low = 2.0 lies above high = 1.0"),
    (prediction_doc(rms_error_mm={"fitted": "a", "low": 2.0, "high": 1.0}), "rms_error_mm.fitted = 'a'"),
    (prediction_doc(rms_error_mm=None), "position_adaptive.rms_error_mm: expected an object"),
    ({**prediction_doc(), "model_verdict": 3}, "model_verdict = 3: expected the fit's verdict"),
    (prediction_doc(mass_estimate_start_kg=-1.0), "position_adaptive.mass_estimate_start_kg = -1.0"),
    (prediction_doc(mass_estimate_start_kg=0.0), "position_adaptive.mass_estimate_start_kg = 0"),
])
def test_a_malformed_prediction_is_one_line_before_the_run(tmp_path, tuned, doc, words):
    (tuned / "prediction.json").write_text(doc if isinstance(doc, str) else json.dumps(doc))
    res = run_with_prediction(tmp_path, tuned, None)
    assert res.exit_code == 2, res.output
    assert words in one_line(res.stderr) and "prediction.json" in res.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_prediction_without_gains_is_refused(tmp_path):
    doc = tmp_path / "prediction.json"
    doc.write_text(json.dumps(prediction_doc()))
    res = run_cli(["run", "position_adaptive", "--io", EXAMPLES / "io_sim.toml", "--prediction", doc,
                   "--out", tmp_path / "out", "--no-status"])
    assert res.exit_code == 2 and "give them with --gains FILE" in one_line(res.stderr)


# ------------------------------------------------------------------ controller_from_files
@pytest.mark.parametrize("controller", ["apc", "pid"])
def test_controller_from_files_is_the_controller_of_a_run(tmp_path, controller):
    """The controller from the rig, gains and calibration files steps exactly as the one `pneuservo run --io
    --gains --calibration` ran (its logged commands, bit for bit), on a rig other than the paper's."""
    from pneuservo.control import GainsFile, load_calibration, save_calibration, save_gains
    from pneuservo.rt import controller_from_files
    from pneuservo.sim.logs import open_log

    rig = EXAMPLES / "rigs" / "bore40_stroke100.toml"
    io = tmp_path / "io.toml"
    io.write_text(f'[io]\nbackend = "sim"\nrig = "{rig}"\n[io.safety]\nx_max = 0.102\np_max = 800e3\n')
    gains = {"apc": GainsFile.from_gains("apc", {"k": 3.0, "lam": 40.0}, {"theta_leakage": 0.2}),
             "pid": GainsFile.from_gains("pid", {"kp": 150.0})}[controller]
    save_gains(gains, tmp_path / "gains.toml")
    args = ["run", "position_adaptive", "--io", io, "--gains", tmp_path / "gains.toml", "--out", tmp_path / "out",
            "--no-status", "--set", "duration=0.4", "--set", "metrics_start=0.2"]
    cal = None
    if controller == "apc":
        from pneuservo.control import AdaptiveController
        from pneuservo.plant import load_rig

        # a calibration of this rig's cylinder (different from the initial deadband guess)
        probe = AdaptiveController(load_rig(rig).cylinder)
        probe.set_deadband(1, 0.6, 0.4, 0.02)
        probe.set_deadband(2, 0.3, 0.5, -0.03)
        cal = save_calibration(probe.calibration(), tmp_path / "deadband.toml")
        args += ["--calibration", cal]
    else:
        args += ["--set", "controller=pid"]
    res = run_cli(args)
    assert res.exit_code == 0, res.output
    logged = open_log(tmp_path / "out" / "position_adaptive.parquet")
    ctrl = controller_from_files(rig=rig, gains=tmp_path / "gains.toml", calibration=cal)
    if controller == "apc":
        assert ctrl.adaptation == {"b0": True, "deadband": False, "theta": True}
        assert ctrl.deadband(1) == (0.6, 0.4, 0.02) and load_calibration(cal).valve2.d_n == ctrl.deadband(2)[0]
        assert ctrl.gains.k == 3.0 and ctrl.settings.theta_leakage == 0.2
    n = 300
    u = np.empty((n, 2))
    for j in range(n):
        u[j] = ctrl.step(logged.t[j], logged["x_meas"][j], logged["p1_meas"][j], logged["p2_meas"][j],
                         logged["x_d"][j], logged["v_d"][j], logged["a_d"][j])
    assert np.array_equal(u[:, 0], logged["u1_cmd"][:n]) and np.array_equal(u[:, 1], logged["u2_cmd"][:n])
    assert np.ptp(u[:, 0]) > 0.1  # the commands moved: the comparison compares something


def test_controller_from_files_refuses_what_does_not_fit(tmp_path):
    from pneuservo.control import GainsFile, save_calibration, save_gains
    from pneuservo.rt import controller_from_files

    with pytest.raises(ParameterError, match="mode = 'speed': allowed values are position, force_chamber, force_net"):
        controller_from_files(mode="speed")
    paper = controller_from_files()
    cal = save_calibration(paper.calibration(), tmp_path / "paper.toml")
    with pytest.raises(ParameterError, match="does not match this controller's cylinder"):
        controller_from_files(rig=EXAMPLES / "rigs" / "bore16_stroke30.toml", calibration=cal)
    save_gains(GainsFile.from_gains("smc", {}), tmp_path / "smc.toml")
    with pytest.raises(ParameterError, match="uses no deadband calibration"):
        controller_from_files(gains=tmp_path / "smc.toml", calibration=cal)
    assert math.isfinite(controller_from_files(gains=tmp_path / "smc.toml").step(0.0, 0.02, 3e5, 3e5, 0.02, 0, 0)[0])
    from pneuservo.control import MODE_NET_FORCE

    assert controller_from_files(mode="force_net").mode == MODE_NET_FORCE


def test_a_prediction_of_one_rig_has_no_range_and_equal_up_to_rounding_is_inside():
    from pneuservo.rt.prediction import prediction_comparison

    doc = prediction_doc(rms_error_mm={"fitted": 0.33, "low": 0.33, "high": 0.33})
    pred = {"path": "p.json", "controller": "apc", "rigs": 1, "scenarios": doc["scenarios"], "shipped_scenarios": {}}
    sc = short_position()
    out = prediction_comparison(pred, sc.replace(name="position_adaptive"), {"unit": "m", "rms_error": 0.33e-3})
    assert out["verdict"] == "inside" and "the predicted 0.33 mm (one rig, no range" in out["line"]
    out = prediction_comparison(pred, sc.replace(name="position_adaptive"), {"unit": "m", "rms_error": 0.34e-3})
    assert out["verdict"] == "above"


def test_a_prediction_for_another_start_of_the_mass_estimate_says_so_on_the_comparison_line(tmp_path, tuned):
    """prediction.json's ``mass_estimate_start_kg`` (where the predicting runs started m̂: a model study of a loaded
    scenario starts it at the fitted rig's bare mass) against where this run starts it (a set-up whose rig file states
    its payload starts it at mass plus payload): more than 1 % apart is said on the line and kept in the summary."""
    from pneuservo.rt.prediction import prediction_comparison

    res = run_with_prediction(tmp_path, tuned, prediction_doc(mass_estimate_start_kg=2.5))
    assert res.exit_code == 0, res.output
    p = json.loads((tmp_path / "out" / "position_adaptive_summary.json").read_text())["prediction"]
    assert p["mass_estimate_start_kg"] == {"predicted": 2.5, "run": 0.1}  # the paper's rig: m̂ starts at 0.1 kg
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("measured "))
    assert line == p["line"] and ("predicted with the mass estimate starting at 2.5 kg, this run starts it at 0.1 kg"
                                  in line), line
    pred = {"path": "p.json", "controller": "apc", "rigs": 3, "shipped_scenarios": {},
            "scenarios": prediction_doc(name="position_adaptive", mass_estimate_start_kg=0.4)["scenarios"]}
    metrics = {"unit": "m", "rms_error": 1e-3}
    sc = short_position().replace(name="position_adaptive")
    for m_init, said in ((0.4, False), (0.403, False), (2.61, True)):  # within 1 %: the same start
        out = prediction_comparison(pred, sc.replace(apc={"settings": {"m_init": m_init}}), metrics)
        assert ("mass estimate" in out["line"]) == said and ("mass_estimate_start_kg" in out) == said, out
    above = prediction_comparison(pred, sc.replace(apc={"settings": {"m_init": 2.61}}), {"unit": "m", "rms_error": 1.0})
    assert above["verdict"] == "above" and "the range is for other runs" in above["line"]
    assert "the model of the rig misses something" not in above["line"]  # the other start, not the model, may be why
    old = {**pred, "scenarios": {"position_adaptive": {k: v for k, v in pred["scenarios"]["position_adaptive"].items()
                                                       if k != "mass_estimate_start_kg"}}}
    assert "mass estimate" not in prediction_comparison(old, sc, metrics)["line"]  # a file written before: no start
    from pneuservo.sim.scenario import ControllerKind

    pid = sc.replace(controller=ControllerKind("pid"), apc={})
    assert "mass estimate" not in prediction_comparison(pred, pid, metrics)["line"]  # a baseline has no mass estimate


@pytest.mark.slow
def test_tune_writes_the_prediction_run_reads(tmp_path):
    """The two sides of prediction.json: a simulated study's file, read by `run --gains` beside it; the run on the
    sim backend is the study's comparison run of the tuned gains, so it lies inside."""
    short = tmp_path / "short.toml"
    short.write_text('name = "short_sine"\nmode = "position"\nduration = 1.0\nmetrics_start = 0.5\n'
                     'calibration = "learn"\n[reference]\nkind = "sine"\namplitude = 0.01\noffset = 0.0254\n'
                     'frequency = 2.0\n')
    res = run_cli(["tune", "--scenario", short, "--trials", "2", "--population", "2", "--workers", "1",
                   "--out", tmp_path / "tune"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "tune" / "prediction.json").exists()
    res = run_cli(["run", short, "--io", EXAMPLES / "io_sim.toml", "--gains", tmp_path / "tune" / "gains.toml",
                   "--out", tmp_path / "out", "--no-status"])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "out" / "short_sine_summary.json").read_text())
    assert summary["prediction"]["found"] and summary["prediction"]["verdict"] == "inside", summary["prediction"]
    assert summary["prediction"]["line"] in res.stdout
    written = json.loads((tmp_path / "tune" / "prediction.json").read_text())["scenarios"]["short_sine"]
    assert written["mass_estimate_start_kg"] == pytest.approx(0.1)  # the paper's rig: m̂ starts at its 0.1 kg ...
    assert "mass_estimate_start_kg" not in summary["prediction"]  # ... as the run's does
    # a study that searches m_init: each gain set's predicting runs start m̂ at that set's value, and the gains file's
    # run starts it at the tuned one: the same start
    res = run_cli(["tune", "--scenario", short, "--trials", "2", "--population", "2", "--workers", "1",
                   "--param", "m_init=0.05:1", "--out", tmp_path / "tune_m"])
    assert res.exit_code == 0, res.output
    import tomllib

    tuned_m = tomllib.loads((tmp_path / "tune_m" / "gains.toml").read_text())["settings"]["m_init"]
    pred = json.loads((tmp_path / "tune_m" / "prediction.json").read_text())
    assert pred["scenarios"]["short_sine"]["mass_estimate_start_kg"] == pytest.approx(tuned_m, rel=1e-12)
    assert pred["shipped_scenarios"]["short_sine"]["mass_estimate_start_kg"] == pytest.approx(0.1)
    res = run_cli(["run", short, "--io", EXAMPLES / "io_sim.toml", "--gains", tmp_path / "tune_m" / "gains.toml",
                   "--out", tmp_path / "out_m", "--no-status"])
    assert res.exit_code == 0, res.output
    assert "mass estimate" not in json.loads((tmp_path / "out_m" / "short_sine_summary.json").read_text())[
        "prediction"]["line"]
