"""The exported controller FMU closed around the exported rig FMU (fmpy) equals `pneuservo simulate`, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fmpy", reason="the FMI tests need fmpy (pip install 'pneuservo[fmi]')")
pytest.importorskip("pythonfmu", reason="the FMI tests need pythonfmu (pip install 'pneuservo[fmi]')")

from cli_runner import run_cli  # noqa: E402
from pneuservo.fmi.cosim import cosimulate  # noqa: E402
from pneuservo.runs import run  # noqa: E402
from pneuservo.sim.plan import prepare, prepare_learning  # noqa: E402
from pneuservo.sim.scenario import Calibration, ControllerKind, builtin_scenario  # noqa: E402

from .helpers import one_line, write_scenario  # noqa: E402

DURATION = 1.5
LEARNED = ("valve1.d_n", "valve1.d_p", "valve1.b0", "valve2.d_n", "valve2.d_p", "valve2.b0", "theta.m", "theta.c",
           "theta.k", "theta.eta")
RECORDED = ("d_n1", "d_p1", "b0_1", "d_n2", "d_p2", "b0_2", "theta_m", "theta_c", "theta_k", "theta_eta")


def short(name: str = "position_adaptive"):
    return builtin_scenario(name).replace(duration=DURATION, metrics_start=DURATION / 2, calibration=Calibration.NONE)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A learned deadband of the paper's rig, as `pneuservo calibrate` writes it."""
    from pneuservo.control import save_calibration
    folder = tmp_path_factory.mktemp("fmi")
    cal = run(prepare_learning()).final.calibration
    return folder, save_calibration(cal, folder / "deadband.toml"), cal


def assert_same_run(cosim: dict, result, learned: bool) -> None:
    """The master loop's record equals the simulator's, sample for sample, to the last bit."""
    for ours, theirs in (("x_meas", "x_meas"), ("p1_meas", "p1_meas"), ("p2_meas", "p2_meas"), ("true.x", "x"),
                         ("true.p1", "p1"), ("true.z1", "z1"), ("true.z2", "z2")):
        np.testing.assert_array_equal(cosim[ours], np.asarray(result[theirs]), err_msg=ours)
    # what the valves got over period k (after the DAC) is the rig's output at k + 1
    for ours, theirs in (("valve.u1", "u1"), ("valve.u2", "u2")):
        np.testing.assert_array_equal(cosim[ours][1:], np.asarray(result[theirs])[:-1], err_msg=ours)
    if learned:
        for ours, theirs in zip(LEARNED, RECORDED):
            np.testing.assert_array_equal(cosim[ours], np.asarray(result[theirs]), err_msg=ours)


def test_controller_fmu_around_rig_fmu_equals_simulate_bit_for_bit(calibrated):
    folder, cal_file, cal = calibrated
    sc = short()
    scenario = write_scenario(folder / "short.toml", sc)
    apc, rig = folder / "apc.fmu", folder / "rig.fmu"
    res = run_cli(["fmu", "export", "controller", "--calibration", cal_file, "--scenario", scenario, "--out", apc])
    assert res.exit_code == 0, res.output
    res = run_cli(["fmu", "export", "rig", "--scenario", scenario, "--out", rig])
    assert res.exit_code == 0, res.output
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(apc)) == [] and validate_fmu(str(rig)) == []
    got = cosimulate(apc, rig, DURATION, plant_outputs=("true.x", "true.p1", "true.z1", "true.z2", "valve.u1",
                                                        "valve.u2"), controller_outputs=LEARNED)
    want = run(prepare(sc, calibration=cal))
    assert len(got["t"]) == len(want.t)
    assert_same_run(got, want, learned=True)
    # the learned deadband stayed frozen at the calibration's (d_n, d_p), b0 and Θ adapted
    assert got["valve1.d_n"][-1] == got["valve1.d_n"][0] and got["theta.m"][-1] != got["theta.m"][0]
    # a Jacobi master (every output read before any input is set) applies each command one period late, as the
    # simulator's computation_delay; not to the bit: the first period's held 5 V goes through the rig FMU's DAC
    # (5.0012 V) where the simulator's command history starts at exactly 5 V, and the loop carries that on
    # (measured: the positions stay within 2 ADC steps over 1.5 s; 4 are allowed)
    late = cosimulate(apc, rig, DURATION, order="jacobi", plant_outputs=("valve.u1",))
    delayed = run(prepare(sc.replace(computation_delay=True), calibration=cal))
    assert late["valve.u1"][1] != delayed["u1"][0] == 5.0
    lsb = 0.0508 / 4096
    assert np.max(np.abs(late["x_meas"] - np.asarray(delayed["x_meas"]))) <= 4 * lsb
    assert not np.array_equal(late["x_meas"], got["x_meas"])
    # an existing FMU is kept without --force, in one line
    res = run_cli(["fmu", "export", "rig", "--scenario", scenario, "--out", rig])
    assert res.exit_code == 2 and "already exists" in one_line(res.stderr)
    assert run_cli(["fmu", "export", "rig", "--scenario", scenario, "--out", rig, "--force"]).exit_code == 0


def test_a_baseline_on_another_rig_through_the_fmus_equals_simulate(tmp_path):
    """A PID gains file on the 40 mm rig: both FMUs from the catalogue scenario moved to the rig, as simulate moves it."""
    from pathlib import Path

    from pneuservo.control import GainsFile, save_gains
    from pneuservo.plant import load_rig
    from pneuservo.sim.own_loop import scenario_on_rig

    rig_file = Path(__file__).resolve().parents[2] / "examples" / "rigs" / "bore40_stroke100.toml"
    gains = save_gains(GainsFile.from_gains("pid", {"kp": 150.0}), tmp_path / "gains.toml")
    common = ["--rig", rig_file, "--gains", gains, "--scenario", "position_sine_5hz"]
    assert run_cli(["fmu", "export", "controller", *common, "--out", tmp_path / "pid.fmu"]).exit_code == 0
    assert run_cli(["fmu", "export", "rig", *common, "--out", tmp_path / "rig.fmu"]).exit_code == 0
    rig = load_rig(rig_file)
    from pneuservo.control import load_gains

    sc = scenario_on_rig(builtin_scenario("position_sine_5hz").replace(calibration=Calibration.NONE,
                                                                      controller=ControllerKind.PID), rig, load_gains(gains))
    want = run(prepare(sc, rig=rig, rig_defaults=False))
    got = cosimulate(tmp_path / "pid.fmu", tmp_path / "rig.fmu", sc.duration,
                     plant_outputs=("true.x", "true.p1", "true.z1", "true.z2", "valve.u1", "valve.u2"))
    assert_same_run(got, want, learned=False)


def test_the_fmus_controller_is_controller_from_files(calibrated):
    """Exported without a scenario, the FMU's controller is the own-loop controller: same parameters and state."""
    from pneuservo.fmi.bundle import read_bundle
    from pneuservo.fmi.controller_slave import build_fmu_controller
    from pneuservo.fmi.export import export_controller
    from pneuservo.rt import controller_from_files

    folder, cal_file, _ = calibrated
    path = export_controller(folder / "own.fmu", calibration=cal_file)
    import zipfile

    unpacked = folder / "own"
    with zipfile.ZipFile(path) as z:
        z.extractall(unpacked)
    bundle = read_bundle(unpacked / "resources", "controller")
    assert bundle.reference is None and bundle.period == 1e-3
    ours, theirs = build_fmu_controller(bundle), controller_from_files(calibration=cal_file)
    np.testing.assert_array_equal(ours.params, theirs.params)
    np.testing.assert_array_equal(ours.state, theirs.state)


def test_gains_are_parameters_and_changing_one_changes_the_controller(calibrated):
    """The FMU's gain parameters start at the exported gains; a changed one rebuilds the controller with it."""
    from fmpy import read_model_description

    from pneuservo.control import ApcGains, GainsFile
    from pneuservo.fmi.bundle import read_bundle
    from pneuservo.fmi.controller_slave import build_fmu_controller
    from pneuservo.fmi.export import export_controller

    folder, _, _ = calibrated
    path = export_controller(folder / "k.fmu", overwrite=True)
    md = read_model_description(str(path))
    by_name = {v.name: v for v in md.modelVariables}
    assert float(by_name["gains.k"].start) == ApcGains().k and by_name["gains.k"].causality == "parameter"
    assert {"x", "p1", "p2", "x_d", "v_d", "a_d"} <= {v.name for v in md.modelVariables if v.causality == "input"}
    assert {"u1", "u2", *LEARNED, "fault"} <= {v.name for v in md.modelVariables if v.causality == "output"}
    assert by_name["x"].unit == "m" and by_name["p1"].unit == "Pa" and by_name["u1"].unit == "V"
    assert float(md.defaultExperiment.stepSize) == 1e-3
    import zipfile

    with zipfile.ZipFile(path) as z:
        z.extractall(folder / "k")
    bundle = read_bundle(folder / "k" / "resources", "controller")
    changed = build_fmu_controller(bundle, {"k": 7.5})
    assert changed.gains.k == 7.5
    assert GainsFile.from_gains("apc", {"k": 7.5}).gains == {"k": 7.5}


@pytest.mark.parametrize("args, words", [
    (["controller", "--mode", "sideways"], "mode = 'sideways': allowed values are position"),
    (["controller", "--rig", "missing.toml"], "no such rig file"),
    (["controller", "--scenario", "no_such_scenario"], "no built-in scenario 'no_such_scenario'"),
    (["rig", "--scenario", "no_such_scenario"], "no built-in scenario 'no_such_scenario'"),
    # --mode beside --scenario was ignored (the FMU ran the scenario's mode), a .zip was written as asked
    (["controller", "--mode", "force_net", "--scenario", "position_adaptive"], "with a scenario the controller runs"),
    (["controller", "--out", "c.zip"], "an FMU file is named *.fmu (CLI: --out)"),
    (["rig", "--out", "r.txt"], "an FMU file is named *.fmu (CLI: --out)"),
])
def test_bad_export_inputs_are_one_line_and_write_nothing(tmp_path, args, words):
    out = tmp_path / "x.fmu"
    if "--out" in args:
        out = tmp_path / args[args.index("--out") + 1]
    res = run_cli(["fmu", "export", *args, *(["--out", out] if "--out" not in args else [])], cwd=tmp_path)
    assert res.exit_code == 2 and words in one_line(res.stderr)
    assert not out.exists()


def test_a_baseline_takes_no_calibration(tmp_path, calibrated):
    from pneuservo.control import GainsFile, save_gains

    _, cal_file, _ = calibrated
    gains = save_gains(GainsFile.from_gains("smc", {}), tmp_path / "smc.toml")
    res = run_cli(["fmu", "export", "controller", "--gains", gains, "--calibration", cal_file, "--out",
                   tmp_path / "smc.fmu"])
    assert res.exit_code == 2 and "uses no deadband calibration" in one_line(res.stderr)


def test_a_force_mode_controller_tracks_its_reference_inputs_and_refuses_another_step(tmp_path):
    """A chamber-force controller FMU takes f1_d, f2_d from its inputs; a doStep of another size than the period
    is an error status."""
    from fmpy.fmi1 import FMICallException
    from fmpy.validation import validate_fmu

    from pneuservo.fmi.export import export_controller
    from pneuservo.rt.backends.fmu import FmuSlave

    path = export_controller(tmp_path / "force.fmu", mode="force_chamber")
    assert validate_fmu(str(path)) == []
    s = FmuSlave(path, ["x", "p1", "p2", "f1_d", "f2_d"], ["u1", "u2"])
    try:
        s.start(0.0, None)
        commands = []
        for f1 in (120.0, 200.0):  # more base-chamber force asked: valve 1 opens further to fill
            s.inputs[0], s.inputs[1], s.inputs[2], s.inputs[3], s.inputs[4] = 0.0254, 3.0e5, 3.0e5, f1, 110.0
            s.set_inputs()
            commands.append(list(s.get_outputs()))
            s.do_step(len(commands) * 1e-3 - 1e-3, 1e-3)
        assert commands[1][0] > commands[0][0]
        with pytest.raises(FMICallException):
            s.do_step(2e-3, 2e-3)
    finally:
        s.close()
