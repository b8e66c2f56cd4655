"""CLI smoke: bench --quick and robustness with a tiny N; no silent overwrite; user errors exit 2."""

import json

import pytest

from cli_runner import run_cli


@pytest.mark.slow
def test_bench_quick_writes_json_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "bench.json"
    res = run_cli(["bench", "--quick", "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    names = {m["name"] for m in data["measurements"]}
    assert {"plant_substep", "closed_loop_rtf_kernel", "batch_2_cores", "help", "warm_start", "rt_loop_overhead",
            "tuning_trials_per_minute", "tuning_overhead_journal"} <= names
    import math
    import shutil

    # speeds and times are positive; counts (missed periods, lost packets) may be 0
    assert all(m["value"] is not None and math.isfinite(m["value"]) and m["value"] >= 0 for m in data["measurements"])
    assert all(m["value"] > 0 for m in data["measurements"] if m["unit"] in ("ns", "µs", "s", "× real time"))
    if shutil.which("gcc"):  # the C references and the ratios to them, measured in the same run
        assert {"c_single_rtf", "ratio_closed_loop_kernel_to_c_single", "ratio_batch_2_cores_to_c_simd"} <= names
    assert data["machine"]["load_before"] is not None
    res = run_cli(["bench", "--quick", "--out", str(out)])
    assert res.exit_code == 2 and "already exists" in res.output


def test_a_measured_zero_meets_an_upper_target_and_misses_a_lower_one():
    from pneuservo.bench.report import Measurement

    assert Measurement("lost", 0.0, "per 10k", "", 1.0, "<=").met is True
    assert Measurement("speed", 0.0, "×", "", 1.0, ">=").met is False
    assert Measurement("speed", 2.0, "×", "", 1.0, ">=").margin == 2.0
    assert Measurement("time", -1.0, "s", "", 1.0, "<=").margin is None  # not a measurement


def test_robustness_tiny_n(tmp_path):
    res = run_cli(["robustness", "--n", "1", "--seed", "2", "--workers", "1", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for name in ("robustness_runs.csv", "robustness_summary.csv", "robustness.json", "robustness.md",
                 "robustness_boxplot.png"):
        assert (tmp_path / name).exists()
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert len(data["runs"]) == 5 and data["calibrated"] is True  # every controller label once
    res = run_cli(["robustness", "--n", "1", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "already exists" in res.output


def test_robustness_user_errors_exit_2(tmp_path):
    for args in (["--backend", "spark"], ["--backend", "dask"], ["--scheduler", "tcp://x:1"]):
        res = run_cli(["robustness", "--n", "1", "--out", str(tmp_path), *args])
        assert res.exit_code == 2, (args, res.output)
        assert "error:" in res.output
