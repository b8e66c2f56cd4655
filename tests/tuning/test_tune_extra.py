"""Optuna and cmaes are the optional ``tune`` extra: without them ``pneuservo tune`` says so in one line (exit 2)."""

from __future__ import annotations

import sys

import pytest

from cli_runner import run_cli

MESSAGE = "pneuservo tune needs the tune extra: pip install 'pneuservo[tune]'"


@pytest.mark.parametrize("missing, args", [("optuna", []), ("cmaes", ["--sampler", "cmaes"])])
def test_tune_without_the_extra_is_one_line_and_exit_2(tmp_path, monkeypatch, missing, args):
    monkeypatch.setitem(sys.modules, missing, None)  # as if not installed: import and find_spec both fail
    res = run_cli(["tune", "--out", tmp_path / "out", "--trials", "1", *args])
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and MESSAGE in lines[0] and missing in lines[0]
    assert "Traceback" not in res.output and not (tmp_path / "out").exists()


def test_the_check_passes_where_the_extra_is_installed():
    from pneuservo.cli.tune import check_tune_extra

    pytest.importorskip("optuna")
    pytest.importorskip("cmaes")
    check_tune_extra("tpe")
    check_tune_extra("cmaes")


def test_cmaes_is_needed_only_by_its_sampler(monkeypatch):
    from pneuservo.cli.tune import check_tune_extra

    pytest.importorskip("optuna")
    monkeypatch.setitem(sys.modules, "cmaes", None)
    check_tune_extra("tpe")


def test_the_tuning_benchmark_says_why_it_did_not_run(monkeypatch):
    from pneuservo.bench import run_group_benchmarks

    monkeypatch.setitem(sys.modules, "optuna", None)
    (m,) = run_group_benchmarks(["tuning"], quick=True).measurements
    assert m.name == "tuning_trials_per_minute" and m.value != m.value and "pneuservo[tune]" in m.description
