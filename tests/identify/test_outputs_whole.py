"""``identify``'s files are whole or absent: a run that fails while writing its report leaves no rig
file that looks like a finished fit."""

import errno

import numpy as np
import pytest

import pneuservo.cli.identify  # noqa: F401 - registers the command
from cli_runner import run_cli
from pneuservo.plant import default_rig
from pneuservo.sim.open_loop import simulate_open_loop

RIG = default_rig()


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    n = 1500
    u1 = np.full(n, 5.0)
    u1[200:600], u1[900:1300] = 6.0, 4.0
    result = simulate_open_loop(RIG, u1, 10.0 - u1, 1.5, seed=3)
    return result.save(tmp_path_factory.mktemp("log") / "run.parquet")


def test_a_fit_that_fails_at_its_figures_writes_no_rig_file(log, tmp_path, monkeypatch):
    import pneuservo.identify.report as report

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "rig.run.png")

    monkeypatch.setattr(report, "overlay_figure", full_disk)  # after rig.toml and the reports are written
    out = tmp_path / "fit" / "rig.toml"
    res = run_cli(["identify", log, "--out", out, "--starts", "0", "--structure", "basic", "--holdout", "0"])
    assert res.exit_code == 1 and "No space left" in res.stderr and "Traceback" not in res.output, res.output
    assert not out.parent.exists()  # no rig.toml and reports without their figure
    monkeypatch.undo()
    res = run_cli(["identify", log, "--out", out, "--starts", "0", "--structure", "basic", "--holdout", "0"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.parent.iterdir()) == ["rig.report.json", "rig.report.md", "rig.run.png",
                                                             "rig.toml"]
