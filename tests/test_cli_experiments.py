"""CLI end to end: scenarios, simulate, calibrate, reproduce --only; no silent overwrite."""

import json

import pytest

from cli_runner import run_cli
from pneuservo.control.calibration import load_calibration
from pneuservo.sim.result import load_result


def test_scenarios_lists_the_catalogue():
    res = run_cli(["scenarios"])
    assert res.exit_code == 0
    assert "deadband_learning" in res.output and "position_step_load" in res.output


def test_simulate_writes_its_files_and_refuses_to_overwrite(tmp_path):
    args = ["simulate", "position_adaptive", "--set", "calibration='none'", "--set", "duration=1.5",
            "--set", "metrics_start=0.5", "--out", str(tmp_path)]
    res = run_cli(args)
    assert res.exit_code == 0, res.output
    for suffix in ("parquet", "csv", "png", "metrics.json"):
        assert (tmp_path / f"position_adaptive.{suffix}").exists()
    result = load_result(tmp_path / "position_adaptive.parquet")
    assert result.metadata["scenario"]["duration"] == 1.5
    metrics = json.loads((tmp_path / "position_adaptive.metrics.json").read_text())
    assert metrics["rms_error"] > 0
    before = (tmp_path / "position_adaptive.csv").read_bytes()
    again = run_cli(args)
    assert again.exit_code == 2 and "already exists" in again.output
    assert (tmp_path / "position_adaptive.csv").read_bytes() == before


@pytest.mark.parametrize("args, message", [
    (["simulate", "no_such_scenario"], "no built-in scenario"),
    (["simulate", "position_adaptive", "--set", "reference.freq=2"], "reference.freq"),
    (["simulate", "position_adaptive", "--set", "duration=-3"], "duration"),
    (["reproduce", "--only", "fig99"], "fig99"),
])
def test_user_errors_are_one_line_and_exit_2(args, message, tmp_path):
    res = run_cli([*args, "--out", str(tmp_path)] if args[0] != "simulate" or len(args) > 2 else args)
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert "Traceback" not in res.output


def test_calibrate_writes_a_loadable_file(tmp_path):
    out = tmp_path / "deadband.toml"
    res = run_cli(["calibrate", "--out", str(out), "--plot", str(tmp_path / "fig4.png")])
    assert res.exit_code == 0, res.output
    cal = load_calibration(out)
    assert cal.valve1.d_n > 0 and cal.valve2.d_p > 0
    assert (tmp_path / "fig4.png").exists()
    res = run_cli(["calibrate", "--out", str(out)])
    assert res.exit_code == 2 and "already exists" in res.output
    # the calibration file is what `simulate --calibration` loads
    res = run_cli(["simulate", "force_sine_1hz", "--calibration", str(out), "--set", "duration=3.5",
                              "--out", str(tmp_path / "sim")])
    assert res.exit_code == 0, res.output


def test_reproduce_only_one_experiment(tmp_path):
    res = run_cli(["reproduce", "--only", "force_sine_1hz", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for name in ("fig04_deadband_learning.png", "fig05_force_sine_1hz.png", "report.md", "metrics.json"):
        assert (tmp_path / name).exists(), name
    report = (tmp_path / "report.md").read_text()
    assert "Accurate phase at 1 Hz" in report
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert {r["scenario"] for r in data["runs"]} == {"deadband_learning", "force_sine_1hz"}
    again = run_cli(["reproduce", "--only", "force_sine_1hz", "--out", str(tmp_path)])
    assert again.exit_code == 2 and "already exists" in again.output


def test_missing_input_file_is_a_user_error(tmp_path):
    res = run_cli(["simulate", "force_sine_1hz", "--calibration", str(tmp_path / "none.toml"),
                              "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "none.toml: no such calibration file" in res.output and "Traceback" not in res.output


def test_simulate_measures_what_it_can_and_says_what_it_could_not(tmp_path):
    # 0.5 s after metrics_start is shorter than one 1 Hz period: no phase fit possible
    res = run_cli(["simulate", "position_adaptive", "--set", "calibration='none'", "--set", "duration=1.5",
                   "--set", "metrics_start=1.0", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "shorter than one period" in res.output
    metrics = json.loads((tmp_path / "position_adaptive.metrics.json").read_text())
    assert "phase_lag_deg" not in metrics and metrics["rms_error"] > 0
    assert "shorter than one period" in metrics["notes"]
    assert (tmp_path / "position_adaptive.parquet").exists()
    assert (tmp_path / "position_adaptive.png").exists()


@pytest.mark.parametrize("batch", [False, True])
def test_a_bar_says_that_a_first_run_compiles(monkeypatch, batch):
    # the bars stand still while a first run compiles: their label says so until they move
    from pneuservo.cli._common import COMPILING, starting_label
    from pneuservo.sim import block, closed_loop
    from pneuservo.sim.closed_loop import KernelController

    module = block if batch else closed_loop
    asked = []
    monkeypatch.setattr(module, "kernels_compiled", lambda kinds=None: asked.append(kinds) or False)
    assert starting_label("runs", {"pid_deadband", "smc"}, batch=batch) == f"runs · {COMPILING}"
    assert asked == [{KernelController.PID, KernelController.SMC}]  # the kernels of the controllers named
    monkeypatch.setattr(module, "kernels_compiled", lambda kinds=None: True)
    assert starting_label("runs", batch=batch) == "runs"


def test_the_compile_check_tells_one_controller_s_kernels_from_another_s(tmp_path):
    # after a first run with a PID, the paper's controller still compiles (its own loop
    # kernel): the check must say so, while the PID's kernels are ready
    import os
    import subprocess
    import sys

    code = """
from pneuservo.cli._common import COMPILING, starting_label
from pneuservo.sim import block, closed_loop
from pneuservo.sim.closed_loop import KernelController as K
from pneuservo.sim.run import run_scenario
from pneuservo.sim.scenario import Calibration, builtin_scenario
before = closed_loop.kernels_compiled([K.PID])
sc = builtin_scenario("position_adaptive").replace(controller="pid", calibration=Calibration.NONE, duration=0.05,
                                                   metrics_start=0.01)
run_scenario(sc)
print("RESULT", before, closed_loop.kernels_compiled([K.PID]), closed_loop.kernels_compiled([K.APC]),
      closed_loop.kernels_compiled(), block.kernels_compiled([K.PID]), COMPILING in starting_label("x", ["apc"]),
      COMPILING in starting_label("x", ["pid"]))
"""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("RESULT")[1].split() == ["False", "True", "False", "False", "False", "True", "False"]


def test_the_compile_check_sees_the_kernels_this_process_loaded():
    from pneuservo.sim import closed_loop
    from pneuservo.sim.run import run_scenario
    from pneuservo.sim.scenario import Calibration, builtin_scenario

    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.2, metrics_start=0.1)
    run_scenario(sc)  # the paper's controller's kernels are now compiled or loaded in this process
    assert closed_loop.kernels_compiled([closed_loop.KernelController.APC])


def test_a_full_disk_is_one_line_not_a_traceback(capsys):
    import errno

    import typer

    from pneuservo.cli._common import EXIT_FAILURE, user_errors

    with pytest.raises(typer.Exit) as stop:
        with user_errors():
            raise OSError(errno.ENOSPC, "No space left on device", "out/run.parquet")
    assert stop.value.exit_code == EXIT_FAILURE
    err = capsys.readouterr().err
    assert err.strip() == "error: out/run.parquet: No space left on device"
    with pytest.raises(OSError):  # other OS errors are not dressed up as this one
        with user_errors():
            raise OSError(errno.EBADF, "Bad file descriptor")


def test_simulate_on_another_rig_runs_a_set_reference_as_given(tmp_path):
    """`--rig` moves a catalogue scenario to the rig (19.7 mm amplitude on the 100 mm stroke of the 40 mm
    example); a `--set reference.amplitude` is the user's own figure and stays as given (10 mm)."""
    from pathlib import Path

    rig = Path(__file__).resolve().parents[1] / "examples" / "rigs" / "bore40_stroke100.toml"
    for label, extra in (("moved", []), ("set", ["--set", "reference.amplitude=0.01"])):
        out = tmp_path / label
        res = run_cli(["simulate", "position_adaptive", "--rig", str(rig), "--set", "duration=1.5",
                       "--set", "metrics_start=0.5", "--set", "calibration=none", *extra, "--out", str(out)])
        assert res.exit_code == 0, res.output
        x_d = load_result(out / "position_adaptive.parquet")["x_d"]
        assert 0.5 * (x_d.max() + x_d.min()) == pytest.approx(0.05, abs=1e-4)  # the rig's mid-stroke either way
        assert 0.5 * (x_d.max() - x_d.min()) == pytest.approx(0.01 if label == "set" else 0.019 * 100 / 50.8,
                                                              rel=1e-3)
