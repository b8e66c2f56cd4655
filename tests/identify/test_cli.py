"""``pneuservo excitation`` and ``pneuservo identify`` end to end, as a user runs them."""

import dataclasses
import json

import pytest

import pneuservo.cli.identify  # noqa: F401 - registers the commands (cli/__init__.py imports it once wired)
from cli_runner import run_cli
from identify.rigs import drawn_rig, relative_errors
from pneuservo.identify.excitation import load_programme
from pneuservo.plant import default_rig, load_rig, save_rig


def test_excitation_then_identify_writes_a_rig_and_its_report(tmp_path):
    """The whole path a user takes; the fit is of three fields (the recovery of all of them is
    test_recovery.py's): the start is the true rig with those three at the paper's values."""
    truth, _, _ = drawn_rig(42, 3)  # a 20.6 mm bore, 45.7 mm stroke
    d = default_rig()
    start = dataclasses.replace(
        truth, valve_base=dataclasses.replace(truth.valve_base, overlap_positive=d.valve_base.overlap_positive),
        valve_rod=dataclasses.replace(truth.valve_rod, overlap_negative=d.valve_rod.overlap_negative),
        mechanics=dataclasses.replace(truth.mechanics, moving_mass=d.mechanics.moving_mass))
    truth_file = save_rig(truth, tmp_path / "truth.toml")
    start_file = save_rig(start, tmp_path / "start.toml")
    exc = tmp_path / "exc"
    r = run_cli(["excitation", "--out", exc, "--rig", truth_file, "--simulate", "--short", "--seed", "5"])
    assert r.exit_code == 0, r.output
    assert "end-stop contacts, fastest at" in r.stdout
    for name in ("identify_blocked", "identify_free"):
        assert load_programme(exc / f"{name}.toml").name == name
        assert (exc / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    out = tmp_path / "fit" / "rig.toml"
    fields = "valve_base.overlap_positive,valve_rod.overlap_negative,mechanics.moving_mass"
    args = ["identify", exc / "identify_blocked.parquet", exc / "identify_free.parquet", "--out", out,
            "--start", start_file, "--starts", "2", "--fit", fields]
    r = run_cli(args)
    assert r.exit_code == 0, r.output
    assert "identify_blocked: " in r.stdout and "final fit" in r.stdout and "unexplained error" in r.stdout
    files = sorted(p.name for p in out.parent.iterdir())
    assert files == ["rig.identify_blocked.png", "rig.identify_free.png", "rig.report.json", "rig.report.md", "rig.toml"]
    fitted = load_rig(out)  # loadable by every command
    assert run_cli(["rig", "show", out]).exit_code == 0
    report = json.loads((out.parent / "rig.report.json").read_text())
    errors = relative_errors(truth, {row["field"]: row["value"] for row in report["fields"]})
    assert [row["status"] for row in report["fields"]] == ["determined"] * 3
    assert max(abs(e) for e in errors.values()) < 0.02, errors
    assert report["nrmse_worst"]["held"] < 0.02 and report["unexplained"] < 10
    # what was not fitted is kept from the start
    assert (fitted.cylinder, fitted.supply, fitted.valve_base.sonic_conductance) == (
        start.cylinder, start.supply, start.valve_base.sonic_conductance)
    markdown = (out.parent / "rig.report.md").read_text()
    assert "NRMSE held back" in markdown and "95 % interval" in markdown
    # nothing is replaced without --force, and the files stay as they were
    before = out.read_bytes()
    r = run_cli(args)
    assert r.exit_code == 2 and "already exists" in r.stderr and r.stderr.count("\n") == 1
    assert out.read_bytes() == before
    r = run_cli(["excitation", "--out", exc])
    assert r.exit_code == 2 and "already exists" in r.stderr
    r = run_cli(["excitation", "--out", tmp_path / "no_logs", "--seed", "5"])  # a seed with nothing to simulate
    assert r.exit_code == 2 and "--seed 5: the sensor-noise seed of the simulated logs; give --simulate" in r.stderr
    assert not (tmp_path / "no_logs").exists()
    assert run_cli(args + ["--force"]).exit_code == 0


def test_identify_reads_a_csv_through_a_column_map(tmp_path):
    truth, start, seed = drawn_rig(41, 1)
    from pneuservo.identify.excitation import blocked_programme, simulate_programme

    res = simulate_programme(truth, blocked_programme(start, short=True), seed=seed)
    rows = zip(res.t * 1e3, res["u1"], res["u2"], res["x_meas"] * 1e3, res["p1_meas"] / 1e3, res["p2_meas"] / 1e3)
    csv = tmp_path / "my rig (clamped).csv"
    csv.write_text("ms,a,b,pos,pa,pb\n" + "\n".join(",".join(f"{v:.10g}" for v in row) for row in rows) + "\n")
    cmap = tmp_path / "map.toml"
    cmap.write_text('[columns]\nt = "ms"\nu1 = "a"\nu2 = "b"\nx_meas = "pos"\np1_meas = "pa"\np2_meas = "pb"\n'
                    '[units]\nt = "ms"\nx_meas = "mm"\np1_meas = "kPa"\np2_meas = "kPa"\n[log]\nblocked = true\n')
    # only the overlaps are unknown here (fitting a few fields while others are wrong would bias them)
    d = default_rig()
    known = dataclasses.replace(truth, valve_base=dataclasses.replace(truth.valve_base, overlap_positive=d.valve_base.overlap_positive,
                                                                      overlap_negative=d.valve_base.overlap_negative),
                                valve_rod=dataclasses.replace(truth.valve_rod, overlap_positive=d.valve_rod.overlap_positive))
    start_file = save_rig(known, tmp_path / "start.toml")
    out = tmp_path / "rig.toml"
    r = run_cli(["identify", csv, "--columns", cmap, "--start", start_file, "--out", out, "--starts", "0",
                 "--fit", "valve_base.overlap_positive,valve_base.overlap_negative", "--fit", "valve_rod.overlap_positive"])
    assert r.exit_code == 0, r.output
    assert "rod clamped" in r.stdout and "p_supply not logged" in r.stdout
    assert (tmp_path / "rig.my_rig_clamped.png").exists()  # the log's name made safe for a file name
    fitted = load_rig(out)
    for valve, key in (("valve_base", "overlap_positive"), ("valve_base", "overlap_negative"),
                       ("valve_rod", "overlap_positive")):
        assert getattr(getattr(fitted, valve), key) == pytest.approx(getattr(getattr(truth, valve), key), rel=0.02)
