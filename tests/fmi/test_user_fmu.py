"""A plant FMU not written by pneuservo (tests/fmi/cylinder_plant.py, built with pythonfmu) behind the runtime's fmu
backend: run --io, tune --io and a clamped-rod programme; and pneuservo's own rig FMU there equals simulate."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("fmpy", reason="the FMI tests need fmpy (pip install 'pneuservo[fmi]')")
pytest.importorskip("pythonfmu", reason="the FMI tests need pythonfmu (pip install 'pneuservo[fmi]')")

from cli_runner import run_cli  # noqa: E402
from pneuservo.sim.logs import open_log  # noqa: E402

from .helpers import CYLINDER_MAP, build_cylinder_fmu, one_line, write_io, write_scenario  # noqa: E402

SHORT = ["--set", "duration=0.6", "--set", "metrics_start=0.3"]


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    """The test plant's FMU, an io file mapping its variables (mm, kPa), and a calibration of the paper's rig."""
    from pneuservo.control import save_calibration
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare_learning

    folder = tmp_path_factory.mktemp("user_fmu")
    fmu = build_cylinder_fmu(folder / "build")
    io = write_io(folder, fmu)
    cal = run(prepare_learning()).final.calibration
    return folder, fmu, io, save_calibration(cal, folder / "deadband.toml")


def test_run_io_drives_a_plant_fmu_in_its_own_units(plant, tmp_path):
    folder, fmu, io, cal = plant
    res = run_cli(["run", "position_adaptive", "--io", io, "--calibration", cal, "--out", tmp_path, "--no-status",
                   *SHORT])
    assert res.exit_code == 0, res.output
    assert "position_adaptive on fmu: 600 samples" in res.stdout and "RMS error" in res.stdout
    log = open_log(tmp_path / "position_adaptive.parquet")
    x = np.asarray(log["x_meas"])
    # the FMU reports millimetres: in metres the rod stays inside the 50.8 mm stroke and tracks the 1 Hz sine
    assert 0.0 < x.min() and x.max() < 0.0508 and np.ptp(x) > 5e-3
    p1 = np.asarray(log["p1_meas"])
    assert 1.0e5 < p1.min() and p1.max() < 6.3e5  # kPa read as Pa absolute
    summary = json.loads((tmp_path / "position_adaptive_summary.json").read_text())
    assert summary["backend"] == "fmu" and summary["completed"]


def test_tune_io_runs_its_trials_on_the_plant_fmu(plant, tmp_path):
    from pneuservo.control import load_gains
    from pneuservo.sim.scenario import builtin_scenario

    folder, fmu, io, cal = plant
    short = builtin_scenario("position_adaptive").replace(name="short_sine", duration=0.6, metrics_start=0.3)
    scenario = write_scenario(tmp_path / "short.toml", short)
    res = run_cli(["tune", "--io", io, "--calibration", cal, "--scenario", scenario, "--trials", "2", "--rest", "0",
                   "--out", tmp_path / "tune"])
    assert res.exit_code == 0, res.output
    load_gains(tmp_path / "tune" / "gains.toml")
    assert "best cost 10 " not in res.output  # the trials ran on the plant and were judged, not failed
    summary = json.loads((tmp_path / "tune" / "tune_summary.json").read_text())
    assert summary


def test_a_clamped_programme_clamps_the_fmus_rod_and_calibrate_needs_a_clamp(plant, tmp_path):
    from pneuservo.sim.programme import Programme, Segment

    folder, fmu, io, cal = plant
    prog = Programme("clamped_steps", "steps", True, (Segment("hold", 0.2, u1=6.0, u2=4.0),)).save(
        tmp_path / "clamped_steps.toml")
    res = run_cli(["run", prog, "--io", io, "--out", tmp_path / "prog", "--no-status"])
    assert res.exit_code == 0, res.output
    x = np.asarray(open_log(tmp_path / "prog" / "clamped_steps.parquet")["x_meas"])
    assert np.ptp(x) < 1e-9  # the FMU's clamp parameter held the rod
    no_clamp = write_io(folder, fmu, CYLINDER_MAP.replace('clamp = "clamped"\n', ""), name="io_free.toml")
    res = run_cli(["calibrate", "--io", no_clamp, "--out", tmp_path / "cal.toml"])
    assert res.exit_code == 2 and "names no clamp variable" in one_line(res.stderr)
    assert not (tmp_path / "cal.toml").exists()


def test_pneuservos_rig_fmu_behind_the_fmu_backend_equals_simulate(tmp_path):
    """The exported rig FMU as the plant of run --io (the runtime's own controller) gives the simulator's run."""
    from pneuservo.fmi.export import export_rig
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare
    from pneuservo.sim.scenario import Calibration, builtin_scenario

    sc = builtin_scenario("position_adaptive").replace(duration=0.6, metrics_start=0.3, calibration=Calibration.NONE)
    scenario = write_scenario(tmp_path / "short.toml", sc)
    fmu = export_rig(tmp_path / "rig.fmu", scenario=sc)
    io = write_io(tmp_path, fmu, map_text=None)  # its variables carry pneuservo's names and SI units
    res = run_cli(["run", scenario, "--io", io, "--out", tmp_path / "run", "--no-status"])
    assert res.exit_code == 0, res.output
    got = open_log(tmp_path / "run" / f"{sc.name}.parquet")
    want = run(prepare(sc))
    # every measurement to the last bit (the runtime's u1, u2 columns are the commands written: the FMU's DAC is
    # inside it, the simulator's record has the converted volts)
    for name in ("x_meas", "p1_meas", "p2_meas"):
        np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(want[name]), err_msg=name)


def test_plant_shorthand_on_simulate_and_tune(plant, tmp_path):
    """``--plant FMU --plant-map MAP``: simulate and tune run on the FMU as with --io and backend = 'fmu'."""
    from pneuservo.control import load_gains
    from pneuservo.sim.scenario import builtin_scenario

    folder, fmu, io, cal = plant
    plant_map = folder / "io_map.toml"
    res = run_cli(["simulate", "position_adaptive", "--plant", fmu, "--plant-map", plant_map, "--calibration", cal,
                   *SHORT, "--out", tmp_path / "sim"])
    assert res.exit_code == 0, res.output
    assert "position_adaptive on fmu: 600 samples" in res.stdout
    assert (tmp_path / "sim" / "position_adaptive.parquet").is_file()
    assert 'backend = "fmu"' in (tmp_path / "sim" / "plant_io.toml").read_text()
    short = builtin_scenario("position_adaptive").replace(name="short_sine", duration=0.6, metrics_start=0.3)
    scenario = write_scenario(tmp_path / "short.toml", short)
    res = run_cli(["tune", "--plant", fmu, "--plant-map", plant_map, "--calibration", cal, "--scenario", scenario,
                   "--trials", "2", "--rest", "0", "--out", tmp_path / "tune"])
    assert res.exit_code == 0, res.output
    load_gains(tmp_path / "tune" / "gains.toml")
    for args, words in ((["simulate", "position_adaptive", "--plant-map", plant_map], "--plant-map: give the FMU"),
                        (["tune", "--plant", fmu, "--io", io, "--calibration", cal], "--plant is a shorthand for --io"),
                        (["simulate", "position_adaptive", "--plant", folder / "none.fmu"], "no such FMU file")):
        res = run_cli([*args, "--out", tmp_path / "bad"])
        assert res.exit_code == 2 and words in one_line(res.stderr)
    # refused after --plant wrote OUT/plant_io.toml: the record goes again, with the folders made for it, and the
    # messages name --plant (the option given), not --io
    missing = tmp_path / "missing.toml"
    from pneuservo.plant import default_rig, save_rig

    rig_file = save_rig(default_rig(), tmp_path / "rig.toml")
    column_map = tmp_path / "columns.toml"
    column_map.write_text("[log]\nblocked = true\n")
    for args, words in ((["tune", "--weight", "1"], "with --plant each trial"),
                        (["tune", "--scenario", scenario], "tune --plant: the paper's controller needs --calibration"),
                        (["tune", "--scenario", scenario], f"`pneuservo calibrate --plant {fmu} --plant-map"),
                        (["run", "position_adaptive", "--gains", missing], "missing.toml"),
                        (["simulate", "position_adaptive", "--calibration", missing], "missing.toml"),
                        (["tune", "--scenario", scenario, "--rig", rig_file], f"--plant-map {plant_map} --rig {rig_file}`"),
                        (["tune", "--robust", "2"], "--robust samples simulated rigs; with --plant each trial"),
                        (["tune", "--plausible", missing], "--plausible draws simulated rigs from a fit; with --plant"),
                        (["calibrate", "--gains", missing], "missing.toml"),
                        (["identify", "--columns", column_map], "--plant records Parquet logs")):
        out = tmp_path / "refused" / "deeper"
        res = run_cli([*args, "--plant", fmu, "--plant-map", plant_map,
                       "--out", out / "x.toml" if args[0] in ("calibrate", "identify") else out])
        assert res.exit_code == 2 and words in one_line(res.stderr), res.output
        assert not (tmp_path / "refused").exists(), list((tmp_path / "refused").rglob("*"))
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "notes.txt").write_text("the user's\n")
    res = run_cli(["run", "position_adaptive", "--gains", missing, "--plant", fmu, "--out", tmp_path / "kept"])
    assert res.exit_code == 2 and sorted(p.name for p in (tmp_path / "kept").iterdir()) == ["notes.txt"]


@pytest.mark.slow
def test_calibrate_plant_on_pneuservos_rig_fmu_clamps_it_with_its_clamp_parameter(tmp_path):
    """The rig FMU's clamp parameter, set by the fmu backend for the deadband learning: ``calibrate --plant`` (the
    shorthand for --io with backend = 'fmu') converges."""
    from pneuservo.control import load_calibration
    from pneuservo.fmi.export import export_rig

    fmu = export_rig(tmp_path / "rig.fmu")
    res = run_cli(["calibrate", "--plant", fmu, "--out", tmp_path / "cal" / "deadband.toml"])
    assert res.exit_code == 0, res.output  # 4 if the learning had run away
    assert 'backend = "fmu"' in (tmp_path / "cal" / "plant_io.toml").read_text()
    load_calibration(tmp_path / "cal" / "deadband.toml")
    x = np.asarray(open_log(tmp_path / "cal" / "deadband_learning.parquet")["x_meas"])
    # clamped at mid-stroke: only the sensor's noise and quantisation move the reading (a free rod would travel mm)
    assert np.max(np.abs(x - 0.0254)) < 1e-4


@pytest.mark.slow
def test_the_identification_chain_records_its_logs_on_a_plant_fmu(plant, tmp_path):
    """identify --plant FMU: the excitation programmes for the --start rig played on a plant that is not
    pneuservo's through the runtime, then fitted (docs/identify.md's chain with the FMU as the rig); and
    ``run PROGRAMME --plant`` plays one programme as identify does."""
    from pneuservo.plant import load_rig

    folder, fmu, io, cal = plant
    plant_map = folder / "io_map.toml"
    res = run_cli(["identify", "--plant", fmu, "--plant-map", plant_map, "--short", "--out", tmp_path / "fit" / "rig.toml",
                   "--starts", "0", "--structure", "basic"])  # recording is tested here; the structure: tests/identify
    assert res.exit_code == 0, res.output
    assert "verdict:" in res.stdout
    load_rig(tmp_path / "fit" / "rig.toml")
    programmes = sorted((tmp_path / "fit" / "excitation").glob("*.toml"))
    assert [p.stem for p in programmes] == ["identify_blocked", "identify_free", "plant_io"]
    logs = {p.stem: open_log(tmp_path / "fit" / "excitation" / f"{p.stem}.parquet") for p in programmes[:2]}
    assert np.ptp(np.asarray(logs["identify_blocked"]["x_meas"])) < 1e-9  # the FMU's clamp held the rod
    assert np.ptp(np.asarray(logs["identify_free"]["x_meas"])) > 0.04     # driven into both end stops
    res = run_cli(["run", programmes[0], "--plant", fmu, "--plant-map", plant_map, "--out", tmp_path / "one",
                   "--no-status"])
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(np.asarray(open_log(tmp_path / "one" / "identify_blocked.parquet")["p1_meas"]),
                                  np.asarray(logs["identify_blocked"]["p1_meas"]))
    for args, words in ((["run", programmes[0], "--io", io, "--rig", folder / "rig.toml"], "--rig goes with --plant"),
                        (["run", programmes[0]], "--io: give the rig's I/O configuration file"),
                        (["calibrate", "--plant", fmu, "--io", io], "--plant is a shorthand for --io"),
                        (["identify", programmes[0], "--plant", fmu], "give LOG files or --plant"),
                        (["identify", "--short"], "--short: the excitation's length is for --plant"),
                        (["identify"], "LOG: give the logs to fit"),
                        # refused before the plant is driven: nothing played, no log written
                        (["identify", "--plant", fmu, "--plant-map", plant_map, "--holdout", "5"], "--holdout"),
                        (["identify", "--plant", fmu, "--plant-map", plant_map, "--structure", "fancy"], "--structure"),
                        (["identify", "--plant", fmu, "--plant-map", plant_map, "--fit", "x.y"], "--fit x.y")):
        res = run_cli([*args, "--out", tmp_path / "bad" / "rig.toml"])
        assert res.exit_code == 2 and words in one_line(res.stderr), res.output
        assert "valve programme" not in res.output and not list(tmp_path.glob("bad/**/*.parquet")), res.output
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "rig.toml").write_text("# the user's\n")
    res = run_cli(["identify", "--plant", fmu, "--plant-map", plant_map, "--out", tmp_path / "taken" / "rig.toml"])
    assert res.exit_code == 2 and "already exists" in one_line(res.stderr), res.output
    assert "valve programme" not in res.output and not list(tmp_path.glob("taken/**/*.parquet"))
    assert (tmp_path / "taken" / "rig.toml").read_text() == "# the user's\n"
