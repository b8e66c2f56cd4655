"""CLI end to end: rig show, openloop, no silent overwrite, user errors exit 2."""

import subprocess
import sys

import numpy as np
import pytest

from cli_runner import run_cli
from pneuservo import __version__
from pneuservo.plant import default_rig, load_rig, save_rig


def test_version_and_help():
    r = run_cli(["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    r = run_cli(["--help"])
    assert r.exit_code == 0 and "openloop" in r.output and "rig" in r.output


def test_help_does_not_import_heavy_modules():
    code = "import sys; from pneuservo.cli import app; print(any(m in sys.modules for m in ('numba', 'matplotlib', 'scipy')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_rig_show_default_and_file(tmp_path):
    r = run_cli(["rig", "show"], env={"COLUMNS": "160"})
    assert r.exit_code == 0, r.output
    assert "valve_rod.overlap_positive" in r.output and "m³/(s·Pa)" in r.output and "620000" in r.output
    f = tmp_path / "rig.toml"
    f.write_text("[supply]\npressure = 550e3\n")
    r = run_cli(["rig", "show", str(f)], env={"COLUMNS": "160"})
    assert r.exit_code == 0 and "550000" in r.output


def test_a_rig_file_saved_with_a_byte_order_mark_reads_as_without(tmp_path):
    # Windows editors may begin UTF-8 files with U+FEFF; tomllib alone reads it as "invalid TOML at line 1"
    f = tmp_path / "rig.toml"
    f.write_bytes("\ufeff[supply]\npressure = 550e3\n".encode("utf-8"))
    r = run_cli(["rig", "show", str(f)], env={"COLUMNS": "160"})
    assert r.exit_code == 0 and "550000" in r.output, r.output


@pytest.mark.parametrize(
    "text,needle",
    [("[valve_base]\ncritical_ratio = 1.5\n", "critical_ratio"), ("not = [toml\n", "invalid TOML")],
)
def test_rig_show_bad_file_is_one_red_line(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    r = run_cli(["rig", "show", str(f)])
    assert r.exit_code == 2
    assert needle in r.output and "Traceback" not in r.output
    assert r.stdout == "" and r.stderr.count("\n") == 1  # one red line


def test_openloop_writes_files_and_never_silently_overwrites(tmp_path):
    out = tmp_path / "ol"
    args = ["openloop", "--u1", "7", "--u2", "3", "--duration", "0.05", "--out", str(out)]
    r = run_cli(args)
    assert r.exit_code == 0, r.output
    csv, png = out / "openloop.csv", out / "openloop.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = csv.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t [s]", "x [m]", "v [m/s]"]  # the closed loop's CSV convention: name [unit]
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (51, len(header))
    assert data[-1, 1] > data[0, 1]  # u1 > 5, u2 < 5: the rod extends
    from pneuservo.sim.logs import open_log

    res = open_log(out / "openloop.parquet")
    np.testing.assert_allclose(res["x"], data[:, 1], rtol=1e-8)  # CSV keeps 9 significant digits
    stamp = csv.read_bytes()
    r = run_cli(args[:-2] + ["--u1", "9", "--out", str(out)])
    assert r.exit_code == 2 and "already exists" in r.output
    assert csv.read_bytes() == stamp
    r = run_cli(args + ["--force"])
    assert r.exit_code == 0


def test_openloop_with_rig_file(tmp_path):
    rig_file = save_rig(default_rig(), tmp_path / "rig.toml")
    assert load_rig(rig_file) == default_rig()
    r = run_cli(["openloop", "--duration", "0.01", "--rig", str(rig_file), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output


def test_openloop_rejects_out_of_range_command(tmp_path):
    r = run_cli(["openloop", "--u1", "11", "--out", str(tmp_path)])
    assert r.exit_code == 2


@pytest.mark.parametrize("duration", ["1e-9", "0.0005"])
def test_openloop_refuses_a_duration_under_one_control_period(tmp_path, duration):
    # it ran one whole 1 ms period (two rows): rounded up without a word
    r = run_cli(["openloop", "--duration", duration, "--out", str(tmp_path / "ol")])
    assert r.exit_code == 2 and "at least one control period (0.001 s of the rig)" in r.stderr, r.output
    assert not (tmp_path / "ol").exists()
