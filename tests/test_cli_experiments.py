"""CLI end to end: scenarios, simulate, calibrate, reproduce --only; no silent overwrite."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pneuservo.control.calibration import load_calibration
from pneuservo.sim.logs import open_log

ROOT = Path(__file__).resolve().parents[1]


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
    result = open_log(tmp_path / "position_adaptive.parquet")
    assert result.metadata["scenario"]["duration"] == 1.5
    metrics = json.loads((tmp_path / "position_adaptive.metrics.json").read_text())
    assert metrics["rms_error"] > 0
    before = (tmp_path / "position_adaptive.csv").read_bytes()
    again = run_cli(args)
    assert again.exit_code == 2 and "already exists; give --force to replace it" in again.stderr, again.output
    assert (tmp_path / "position_adaptive.csv").read_bytes() == before
    from pneuservo.files import OutputExistsError, write_text

    with pytest.raises(OutputExistsError, match="already exists; pass overwrite=True to replace it"):  # the library's
        write_text(tmp_path / "position_adaptive.csv", "x")


@pytest.mark.parametrize("args, message", [
    (["simulate", "no_such_scenario"], "no built-in scenario"),
    (["simulate", "position_adaptive", "--set", "reference.freq=2"], "reference.freq"),
    (["simulate", "position_adaptive", "--set", "duration=-3"], "duration"),
    (["reproduce", "--only", "fig99"], "fig99"),
    (["reproduce", "--readme", str(ROOT / "tests")], f"--readme {ROOT / 'tests'}: a folder, not a Markdown file"),
    (["reproduce", "--readme", str(ROOT / "pyproject.toml")],
     f"--readme {ROOT / 'pyproject.toml'}: needs exactly one <!-- reproduce:claims:"),
])
def test_user_errors_are_one_line_and_exit_2(args, message, tmp_path):
    res = run_cli([*args, "--out", str(tmp_path)] if args[0] != "simulate" or len(args) > 2 else args)
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert "Traceback" not in res.output


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
@pytest.mark.parametrize("command", [["simulate", "position_adaptive"], ["tune", "--trials", "2"],
                                     ["openloop"], ["excitation"], ["calibrate", "--out", "/proc/pneuservo-nope/x/c.toml"],
                                     ["bench", "--quick", "--out", "/proc/pneuservo-nope/x/bench.json"]])
def test_an_out_folder_that_cannot_be_made_is_refused_before_anything_runs(command):
    # /proc passes os.access(W_OK) for root but takes no folder: refused before the simulation, not after it
    res = run_cli(command if "--out" in command else [*command, "--out", "/proc/pneuservo-nope/x"])
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == ("error: --out /proc/pneuservo-nope/x: cannot write files there "
                                  "(/proc/pneuservo-nope: No such file or directory)"), res.output
    assert "100%" not in res.output


@pytest.mark.parametrize("text, message", [
    ("", "the scenario file is empty"),
    ('kind = "valve_programme"\nname = "steps"\nblocked = false\n',
     "a valve-command programme, not a scenario: play it open loop with `pneuservo run"),
])
def test_a_scenario_file_that_is_empty_or_a_programme_is_refused(tmp_path, text, message):
    path = tmp_path / "file.toml"
    path.write_text(text)
    res = run_cli(["simulate", str(path), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and message in res.stderr, res.output
    assert not (tmp_path / "out").exists()


def test_calibrate_writes_a_loadable_file(tmp_path):
    out = tmp_path / "deadband.toml"
    res = run_cli(["calibrate", "--out", str(out), "--plot", str(tmp_path / "fig4.png")])
    assert res.exit_code == 0, res.output
    cal = load_calibration(out)
    assert cal.valve1.d_n > 0 and cal.valve2.d_p > 0
    assert (tmp_path / "fig4.png").exists()
    res = run_cli(["calibrate", "--out", str(out)])
    assert res.exit_code == 2 and "already exists" in res.output
    for name in ("deadband.txt", "deadband"):  # refused before the learning: nothing written
        res = run_cli(["calibrate", "--out", str(tmp_path / "other" / name)])
        assert res.exit_code == 2 and "the calibration is a TOML file (name it *.toml)" in res.stderr, res.output
    # the figure written over the calibration file (--plot = --out) or as a PNG named otherwise
    for plot in (tmp_path / "other" / "cal.toml", tmp_path / "other" / "fig.jpg"):
        res = run_cli(["calibrate", "--out", str(tmp_path / "other" / "cal.toml"), "--plot", str(plot)])
        assert res.exit_code == 2 and "the figure is a PNG file (name it *.png)" in res.stderr, res.output
        assert res.stdout == ""  # before the learning's progress
    assert not (tmp_path / "other").exists()
    # the calibration file is what `simulate --calibration` loads
    res = run_cli(["simulate", "force_sine_1hz", "--calibration", str(out), "--set", "duration=3.5",
                              "--out", str(tmp_path / "sim")])
    assert res.exit_code == 0, res.output
    # ... on its own rig only: on another cylinder it is refused before the run shows its progress
    from pathlib import Path

    other = Path(__file__).resolve().parents[1] / "examples" / "rigs" / "bore16_stroke30.toml"
    res = run_cli(["simulate", "position_adaptive", "--rig", str(other), "--calibration", str(out),
                   "--out", str(tmp_path / "other_rig")])
    assert res.exit_code == 2 and "the deadband was learned on another cylinder" in res.stderr, res.output
    assert res.stdout == "" and not (tmp_path / "other_rig").exists()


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
from pneuservo import prepare, run
from pneuservo.sim.scenario import Calibration, builtin_scenario
before = closed_loop.kernels_compiled([K.PID])
sc = builtin_scenario("position_adaptive").replace(controller="pid", calibration=Calibration.NONE, duration=0.05,
                                                   metrics_start=0.01)
run(prepare(sc))
print("RESULT", before, closed_loop.kernels_compiled([K.PID]), closed_loop.kernels_compiled([K.APC]),
      closed_loop.kernels_compiled(), block.kernels_compiled([K.PID]), COMPILING in starting_label("x", ["apc"]),
      COMPILING in starting_label("x", ["pid"]))
"""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("RESULT")[1].split() == ["False", "True", "False", "False", "False", "True", "False"]


def test_the_compile_check_sees_the_kernels_this_process_loaded():
    from pneuservo import prepare, run
    from pneuservo.sim import closed_loop
    from pneuservo.sim.scenario import Calibration, builtin_scenario

    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.2, metrics_start=0.1)
    run(prepare(sc))  # the paper's controller's kernels are now compiled or loaded in this process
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


def test_a_record_of_the_options_goes_with_a_refusal_and_stays_once_the_plant_ran(tmp_path, capsys):
    """``--plant``'s OUT/plant_io.toml: removed (with the folders made for it) when the command is refused, kept
    once the plant was driven (keep_written_records), whatever comes after; a command that ends well keeps it."""
    import typer

    from pneuservo.cli._common import keep_written_records, record_written, user_errors
    from pneuservo.params import ParameterError

    def written(name):
        folder = tmp_path / name / "deeper"
        folder.mkdir(parents=True)
        (folder / "plant_io.toml").write_text("[io]\n")
        record_written(folder / "plant_io.toml", [folder, folder.parent])
        return folder / "plant_io.toml"

    with pytest.raises(typer.Exit):
        with user_errors():
            written("refused")
            raise ParameterError("--gains: no such file")
    assert not (tmp_path / "refused").exists()
    with pytest.raises(typer.Exit):
        with user_errors():
            kept = written("driven")
            keep_written_records()  # the plant ran
            raise ParameterError("refused afterwards")
    assert kept.is_file()
    with user_errors():
        done = written("done")
    with pytest.raises(typer.Exit):  # a later command's refusal in the same process leaves the first one's record
        with user_errors():
            raise ParameterError("another command")
    assert done.is_file()
    capsys.readouterr()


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
        x_d = open_log(out / "position_adaptive.parquet")["x_d"]
        assert 0.5 * (x_d.max() + x_d.min()) == pytest.approx(0.05, abs=1e-4)  # the rig's mid-stroke either way
        assert 0.5 * (x_d.max() - x_d.min()) == pytest.approx(0.01 if label == "set" else 0.019 * 100 / 50.8,
                                                              rel=1e-3)


def _same_result(a, b):
    assert a.signals.keys() == b.signals.keys()
    assert np.array_equal(a.t, b.t)
    for name in a.signals:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


@pytest.mark.slow
def test_simulate_runs_what_prepare_assembles_bit_for_bit(tmp_path):
    """`simulate NAME --rig R` is `run(prepare(NAME, rig=R))` to the bit, and with `--calibration C` too. With
    calibration = "learn" and a rig, both learn on the scenario's built rig (R with the scenario's rig changes,
    blocked) with R's calibration programme (rig_defaults.calibration_scenario(R)), as `run --io` learns
    (docs/architecture.md), not with the built-in programme."""
    from pathlib import Path

    from pneuservo import prepare, prepare_learning, run
    from pneuservo.control.calibration import save_calibration
    from pneuservo.plant.rig_params import load_rig
    from pneuservo.sim.rig_defaults import calibration_scenario
    from pneuservo.sim.run import build_rig

    rig_file = Path(__file__).resolve().parents[1] / "examples" / "rigs" / "bore40_stroke100.toml"
    rig = load_rig(rig_file)
    sets = ["duration=1.5", "metrics_start=0.5"]
    options = [a for s in sets for a in ("--set", s)]
    res = run_cli(["simulate", "position_adaptive", "--rig", rig_file, *options, "--out", tmp_path / "learn"])
    assert res.exit_code == 0, res.output
    on_cli = open_log(tmp_path / "learn" / "position_adaptive.parquet")
    plan = prepare("position_adaptive", rig=rig_file, overrides=sets)
    assert plan.learning is not None
    learned = run(plan)
    _same_result(on_cli, learned)
    # what it learned on: the scenario's rig with R's own programme ...
    cal = run(prepare_learning(build_rig(plan.scenario, rig), calibration_scenario(rig))).final.calibration
    _same_result(on_cli, run(prepare("position_adaptive", rig=rig, calibration=cal, overrides=sets)))
    # ... which is not the built-in programme on the scenario's rig (the comparison can tell them apart)
    other = run(prepare_learning(build_rig(plan.scenario, rig))).final.calibration
    assert (other.valve1, other.valve2) != (cal.valve1, cal.valve2)
    # --calibration C: the given deadband, nothing learned
    cal_file = save_calibration(other, tmp_path / "deadband.toml")
    res = run_cli(["simulate", "position_adaptive", "--rig", rig_file, "--calibration", cal_file, *options,
                   "--out", tmp_path / "given"])
    assert res.exit_code == 0, res.output
    given = prepare("position_adaptive", rig=rig, calibration=cal_file, overrides=sets)
    assert given.learning is None
    on_cli = open_log(tmp_path / "given" / "position_adaptive.parquet")
    _same_result(on_cli, run(given))
    assert not np.array_equal(on_cli["x"], learned["x"])  # another deadband, another run


@pytest.mark.parametrize("command", [["simulate", "position_adaptive"],
                                     ["run", "position_adaptive", "--io", str(ROOT / "examples" / "io_sim.toml")]])
def test_a_calibration_for_a_controller_that_reads_none_is_refused(tmp_path, command):
    """The baselines learn no deadband: a --calibration with one of them was ignored without a word."""
    from pneuservo.control.calibration import calibration_from_controller, save_calibration
    from pneuservo.sim.run import build_controller, build_rig
    from pneuservo.sim.scenario import builtin_scenario

    sc = builtin_scenario("position_adaptive")
    cal = tmp_path / "cal.toml"
    save_calibration(calibration_from_controller(build_controller(sc, build_rig(sc)).obj, note="test"), cal)
    out = tmp_path / "out"
    res = run_cli([*command, "--set", "controller=smc", "--calibration", str(cal), "--out", str(out)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.output
    assert "the smc controller reads no deadband calibration" in res.stderr and not out.exists()
