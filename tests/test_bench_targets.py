"""The one table of benchmark targets, and ``pneuservo bench --only``'s option checks (no benchmark runs here)."""

from __future__ import annotations

import pytest

from cli_runner import run_cli
from pneuservo.bench.report import TARGETS, measurement, target_of


@pytest.mark.parametrize("name, expected", [
    ("rt_loop_overhead", (10.0, "µs", "<=")),
    ("view_lateness_p99_ratio_rt_pinned", (1.10, "-", "<=")),
    ("identify_wall_60s", (120.0, "s", "<=")),
    ("identify_wall_quick", None),  # a smoke run's wall time is not a figure to hold to a target
    ("identify_recovery_error_quick", (10.0, "%", "<=")),
    ("tuning_sine40_bore16_stroke30", (1.0, "% p-p", "<=")),
    ("tuning_overhead_journal", None),
    ("transfer_rig_a_1hz_rms_pct_tuned", (0.5, "% p-p", "<=")),
    ("transfer_rig_a_sine_5hz_rms_ratio_commissioned", (1.10, "×", "<=")),
    ("transfer_rig_a_chatter_ratio_tuned", (1.0, "×", "<=")),
    ("transfer_rig_a_prediction_width_ratio", (3.0, "×", "<=")),
    ("transfer_rig_a_chain_wall", None),
])
def test_every_figure_finds_its_target_in_the_one_table(name, expected):
    assert target_of(name) == expected
    m = measurement(name, 1.0, "-", "a figure")
    assert (m.target, m.direction) == ((None, "") if expected is None else (expected[0], expected[2]))


def test_the_table_is_well_formed():
    for name, (value, unit, direction) in TARGETS.items():
        assert value > 0 and unit and direction in (">=", "<="), name


@pytest.mark.parametrize("args, words", [
    (["--only", "nothing"], "--only 'nothing': allowed values are 'realtime', 'view', 'identify', 'tuning', 'fmi'"),
    (["--only", "realtime", "--tuning"], "--tuning: with --only, it needs --only tuning"),
    (["--only", "view", "--transfer", "."], "--only: not with --transfer"),
])
def test_bench_only_refuses_what_it_cannot_do_in_one_line(tmp_path, args, words):
    res = run_cli(["bench", "--out", tmp_path / "bench.json", *args])
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and words in lines[0], res.output
    assert not (tmp_path / "bench.json").exists()
