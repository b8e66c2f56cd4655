"""``pneuservo calibrate`` (simulated and ``--io``) refuses a deadband learning that ran away.

A runaway is made cheaply on pneuservo's own rig: a gains file with a force-loop gain g_f = 3
(20 × the shipped 0.15) drives every boundary to d_max and b0 to −b0_max within the programme,
as long lines did on the long-line plant (docs/controller.md §9). A slow spool (20 Hz) with
g_f = 0.6 runs away too, and calibrates with the shipped g_f: the remedy the message names.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from cli_runner import run_cli
from pneuservo.control import load_calibration
from pneuservo.control.calibration import EXIT_UNCONVERGED, rejected_path

pytestmark = pytest.mark.untimed  # no wall-clock waits: the first pass (tests/conftest.py)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _gains(folder: Path, name: str, controller: str = "apc", **gains) -> Path:
    table = "[gains]\n" + "".join(f"{k} = {v}\n" for k, v in gains.items()) if controller == "apc" else "[baseline]\n"
    path = folder / name
    path.write_text(f'schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "{controller}"\n{table}')
    return path


def _slow_spool_rig(folder: Path) -> Path:
    path = folder / "slow_spool.toml"
    hz20 = 2 * 3.141592653589793 * 20.0  # rad/s
    path.write_text(f"[valve_base]\nnatural_frequency = {hz20}\n[valve_rod]\nnatural_frequency = {hz20}\n")
    return path


def _error_lines(res) -> list[str]:
    return [line for line in res.stderr.splitlines() if line.strip()]


def test_a_runaway_learning_writes_no_calibration_and_exits_4(tmp_path):
    hot = _gains(tmp_path, "hot.toml", g_f=3.0)
    res = run_cli(["calibrate", "--out", "cal/deadband.toml", "--gains", hot, "--plot", "learning.png"], cwd=tmp_path)
    assert res.exit_code == EXIT_UNCONVERGED == 4, res.output
    assert not (tmp_path / "cal" / "deadband.toml").exists()
    lines = _error_lines(res)
    assert len(lines) == 1, res.stderr
    for words in ("did not converge", "valve1 (base chamber) d_n = 2.000 V", "d_max = 2 V", "g_f", "--gains",
                  "long lines", "deadband.toml was not written"):
        assert words in lines[0]
    rejected = load_calibration(rejected_path(tmp_path / "cal" / "deadband.toml"))  # a readable file, not for use
    assert rejected.valve1.d_n == pytest.approx(2.0) and rejected.gains["g_f"] == 3.0
    assert "REJECTED" in rejected.note and "d_max" in rejected.note
    assert (tmp_path / "learning.png").exists()  # the figure that shows the runaway
    # the rejected file is a file like any other: not replaced without --force
    again = run_cli(["calibrate", "--out", "cal/deadband.toml", "--gains", hot], cwd=tmp_path)
    assert again.exit_code == 2 and "deadband.rejected.toml already exists" in again.stderr


def test_accept_unconverged_writes_it_with_a_warning(tmp_path):
    hot = _gains(tmp_path, "hot.toml", g_f=3.0)
    res = run_cli(["calibrate", "--out", "deadband.toml", "--gains", hot, "--accept-unconverged"], cwd=tmp_path)
    assert res.exit_code == 0, res.output
    assert "warning:" in res.stderr and "--accept-unconverged" in res.stderr
    cal = load_calibration(tmp_path / "deadband.toml")
    assert cal.valve2.d_p == pytest.approx(2.0) and "--accept-unconverged" in cal.note
    assert not rejected_path(tmp_path / "deadband.toml").exists()


@pytest.mark.parametrize("rig", [None, "bore16_stroke30.toml", "bore40_stroke100.toml"])
def test_a_normal_calibration_is_not_flagged(tmp_path, rig):
    args = ["calibrate", "--out", "deadband.toml"] + (["--rig", EXAMPLES / "rigs" / rig] if rig else [])
    res = run_cli(args, cwd=tmp_path)
    assert res.exit_code == 0, res.output
    assert res.stderr.strip() == "" and not rejected_path(tmp_path / "deadband.toml").exists()
    cal = load_calibration(tmp_path / "deadband.toml")
    for v in (cal.valve1, cal.valve2):  # well inside the box, not just inside the tolerance
        assert 0.2 < v.d_n < 1.5 and 0.2 < v.d_p < 1.5 and abs(v.b0) < 0.8


def test_the_learning_runs_with_the_gains_file_and_a_lower_g_f_cures_a_slow_spool(tmp_path):
    rig = _slow_spool_rig(tmp_path)
    res = run_cli(["calibrate", "--rig", rig, "--out", "hot.toml", "--gains", _gains(tmp_path, "g06.toml", g_f=0.6)],
                  cwd=tmp_path)
    assert res.exit_code == EXIT_UNCONVERGED, res.output
    res = run_cli(["calibrate", "--rig", rig, "--out", "cool.toml", "--gains", _gains(tmp_path, "g015.toml", g_f=0.15,
                                                                                        gpsi_dn=4e-3)], cwd=tmp_path)
    assert res.exit_code == 0, res.output
    cal = load_calibration(tmp_path / "cool.toml")
    assert cal.gains["g_f"] == 0.15 and cal.gains["gpsi_dn"] == 4e-3  # learned under the file's gains


def test_a_gains_file_of_a_baseline_is_one_line_and_exit_2(tmp_path):
    pid = _gains(tmp_path, "pid.toml", controller="pid")
    for extra in ([], ["--io", EXAMPLES / "io_sim.toml"]):
        res = run_cli(["calibrate", "--out", "deadband.toml", "--gains", pid, *extra], cwd=tmp_path)
        assert res.exit_code == 2, res.output
        lines = _error_lines(res)
        assert len(lines) == 1 and "--gains" in lines[0] and "'pid'" in lines[0] and "'apc'" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pid.toml"]  # nothing written


def test_calibrate_io_refuses_a_runaway_and_keeps_the_log(tmp_path):
    hot = _gains(tmp_path, "hot.toml", g_f=3.0)
    res = run_cli(["calibrate", "--io", EXAMPLES / "io_sim.toml", "--out", "rig/deadband.toml", "--gains", hot],
                  cwd=tmp_path)
    assert res.exit_code == EXIT_UNCONVERGED, res.output
    assert not (tmp_path / "rig" / "deadband.toml").exists()
    assert (tmp_path / "rig" / "deadband_learning.parquet").exists()  # the learning run's log is kept
    rejected = tomllib.loads((tmp_path / "rig" / "deadband.rejected.toml").read_text())
    assert rejected["valve1"]["d_n"] == pytest.approx(2.0) and rejected["gains"]["g_f"] == 3.0
    assert "did not converge" in _error_lines(res)[-1] and "g_f" in _error_lines(res)[-1]


def test_calibrate_io_checks_the_rejected_file_before_the_learning(tmp_path):
    (tmp_path / "deadband.rejected.toml").write_text("a user's file")
    res = run_cli(["calibrate", "--io", EXAMPLES / "io_sim.toml", "--out", "deadband.toml"], cwd=tmp_path)
    assert res.exit_code == 2 and "deadband.rejected.toml already exists" in res.stderr
    assert not (tmp_path / "deadband_learning.parquet").exists()  # nothing ran
    res = run_cli(["calibrate", "--io", EXAMPLES / "io_sim.toml", "--out", "deadband.toml", "--accept-unconverged"],
                  cwd=tmp_path)
    assert res.exit_code == 0, res.output  # with --accept-unconverged no rejected file is written: not in the way
    assert (tmp_path / "deadband.rejected.toml").read_text() == "a user's file"
    load_calibration(tmp_path / "deadband.toml")


def test_run_deadband_learning_io_refuses_a_runaway_too(tmp_path):
    hot = _gains(tmp_path, "hot.toml", g_f=3.0)
    res = run_cli(["run", "deadband_learning", "--io", EXAMPLES / "io_sim.toml", "--out", "out", "--gains", hot,
                   "--no-status"], cwd=tmp_path)
    assert res.exit_code == EXIT_UNCONVERGED, res.output
    assert not (tmp_path / "out" / "deadband_learning_calibration.toml").exists()
    assert (tmp_path / "out" / "deadband_learning_calibration.rejected.toml").exists()
