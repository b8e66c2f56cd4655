"""The independent plants behind ``pneuservo run --io`` (backend ``plant``): the chain's front half.

The whole chain, shortened, is tests/transfer/test_whole_chain.py (full length: ``python
tests/transfer/chain.py A WORKDIR``, or ``pneuservo bench --transfer tests/transfer``); here each
plant records the short identification programmes through the runtime (what the recordings hold),
and rig A also calibrates and runs a position scenario, whose figures read from the log must agree
with the runtime's own summary.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cli_runner import run_cli
from transfer import chain, rig_a, rig_b, rig_c


def _setup(tmp_path, module, **extra):
    plant = module.make_plant(seed=2)
    known = chain.known_rig(plant)
    chain._write_toml(tmp_path / "known.toml", known)
    stroke = known["cylinder"]["stroke"]
    target = f"{Path(module.__file__).resolve()}:make_plant"
    chain._write_toml(tmp_path / "io.toml", {"io": {"backend": "plant", "rig": "known.toml",
                                                    "plant": {"target": target, "options": {"seed": 2, **extra}},
                                                    "safety": {"x_min": -0.002, "x_max": stroke + 0.002}}})
    return stroke


@pytest.mark.slow
@pytest.mark.parametrize("module", [rig_a, rig_b, rig_c], ids=["A", "B", "C"])
def test_a_plant_records_the_identification_programmes_through_the_runtime(tmp_path, module):
    stroke = _setup(tmp_path, module)
    assert run_cli(["excitation", "--out", "exc", "--rig", "known.toml", "--short"], cwd=tmp_path).exit_code == 0
    res = run_cli(["run", "exc/identify_blocked.toml", "--io", "io.toml", "--rod-clamped", "--out", "rec",
                   "--no-status"], cwd=tmp_path)
    assert res.exit_code == 0, res.output
    res = run_cli(["run", "exc/identify_free.toml", "--io", "io.toml", "--out", "rec", "--no-status"], cwd=tmp_path)
    assert res.exit_code == 0, res.output
    blocked = pd.read_parquet(tmp_path / "rec" / "identify_blocked.parquet")
    free = pd.read_parquet(tmp_path / "rec" / "identify_free.parquet")
    assert blocked["x_meas"].max() - blocked["x_meas"].min() < 0.005 * stroke  # clamped: sensor noise only
    assert blocked["p1_meas"].max() > 300e3 and blocked["p2_meas"].max() > 300e3
    assert free["x_meas"].min() < 0.05 * stroke and free["x_meas"].max() > 0.95 * stroke  # both end stops


@pytest.mark.slow
def test_the_chain_figures_of_a_run_agree_with_the_runtime_summary(tmp_path):
    _setup(tmp_path, rig_a)
    assert run_cli(["calibrate", "--io", "io.toml", "--out", "cal.toml"], cwd=tmp_path).exit_code == 0
    res = run_cli(["run", "position_adaptive", "--io", "io.toml", "--calibration", "cal.toml", "--out", "run",
                   "--no-status"], cwd=tmp_path)
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "run" / "position_adaptive_summary.json").read_text())
    figs = chain.log_figures(tmp_path / "run" / "position_adaptive.parquet", summary["metrics_start"])
    assert figs["rms_mm"] == pytest.approx(summary["metrics"]["rms_error"] * 1e3, rel=1e-6)
    assert figs["samples"] == 5000 and 0 < figs["chatter"] < 1.0
    assert figs["rms_mm"] < 0.2 * 2e3 * 0.019 / 0.0508 * 0.050  # tracks: well below 20 % of the peak-to-peak
    assert figs["pp_mm"] == pytest.approx(2e3 * 0.019 / 0.0508 * 0.050, rel=1e-3)  # the paper's share of the stroke
    assert figs["rms_pct_pp"] == pytest.approx(100.0 * figs["rms_mm"] / figs["pp_mm"])


def test_log_figures_read_the_window_after_metrics_start(tmp_path):
    t = np.arange(0.0, 4.0, 1e-3)
    x_d = 0.02 + 0.01 * np.sin(2 * np.pi * t)
    error = np.where(t >= 2.0, 1e-4 * np.sign(np.sin(2 * np.pi * 3 * t)), 5e-3)  # large before the window
    u = np.where(t >= 2.0, 5.0 + 0.5 * (np.arange(t.size) % 2), 10.0)  # saturated before it, 0.5 V steps in it
    pd.DataFrame({"t": t, "x_meas": x_d + error, "x_d": x_d, "u1": u, "u2": u}).to_parquet(tmp_path / "run.parquet")
    figs = chain.log_figures(tmp_path / "run.parquet", 2.0)
    assert figs["samples"] == 2000
    assert figs["rms_mm"] == pytest.approx(0.1, rel=1e-2)
    assert figs["pp_mm"] == pytest.approx(20.0, rel=1e-4)
    assert figs["rms_pct_pp"] == pytest.approx(0.5, rel=1e-2)
    assert figs["chatter"] == pytest.approx(0.5) and figs["saturation"] == 0.0


def test_load_options_carry_the_scenarios_loads_to_the_plant(tmp_path):
    chain._write_toml(tmp_path / "known.toml", chain.known_rig(rig_a.make_plant()))
    loaded = chain.load_options("position_loaded", tmp_path / "known.toml")
    assert loaded["vertical"] and loaded["rod_down"] and loaded["payload_mass"] > 1.0
    step = chain.load_options("position_step_load", tmp_path / "known.toml")
    assert step["step_load_time"] == 6.0 and step["step_load_force"] < -25.0  # scaled up: a larger cylinder
    assert chain.load_options("position_adaptive", tmp_path / "known.toml") == {}
