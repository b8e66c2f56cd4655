"""``pneuservo identify`` options: --start fields held, --fit, --fix, --blocked/--free, --structure; the printed verdict."""

import json

import pytest
import tomli_w

import pneuservo.cli.identify  # noqa: F401 - registers the command
from cli_runner import run_cli
from identify.rigs import drawn_rig
from pneuservo.identify.excitation import recommended_programmes, simulate_programme
from pneuservo.params import to_dict
from pneuservo.plant import load_rig

FITTED = ("valve_base.overlap_positive", "valve_rod.overlap_negative")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The short programmes played on a drawn rig: Parquet and pneuservo-CSV files, and the true rig."""
    folder = tmp_path_factory.mktemp("logs")
    truth, start, seed = drawn_rig(42, 3)
    files = {}
    for k, pr in enumerate(recommended_programmes(start, short=True)):
        res = simulate_programme(truth, pr, seed=seed + k)
        files[pr.name] = (res.save(folder / f"{pr.name}.parquet"), res.to_csv(folder / f"{pr.name}.csv"))
    return truth, files


def start_file(path, truth, mass):
    """A partial rig file: the true rig less the two fields to fit, with the moving mass given as ``mass``."""
    data = to_dict(truth)
    for name in FITTED:
        section, key = name.split(".")
        del data[section][key]
    data["mechanics"]["moving_mass"] = mass
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.slow
def test_start_file_fields_stay_fixed_unless_fit_names_them(logs, tmp_path):
    truth, files = logs
    given = 1.3 * truth.mechanics.moving_mass
    start = start_file(tmp_path / "known.toml", truth, given)
    parquet = [files[n][0] for n in ("identify_blocked", "identify_free")]
    out = tmp_path / "a" / "rig.toml"
    r = run_cli(["identify", *parquet, "--start", start, "--out", out, "--starts", "2", "--structure", "basic"])
    assert r.exit_code == 0, r.output
    assert "mechanics.moving_mass (given in --start)" in r.stdout and "verdict: " in r.stdout
    fitted = load_rig(out)
    assert fitted.mechanics.moving_mass == given  # exactly what the user said
    report = json.loads((out.parent / "rig.report.json").read_text())
    assert [row["field"] for row in report["fields"]] == list(FITTED)  # the defaults the file does not set
    held = {row["field"]: row for row in report["held_fixed"]}
    assert held["mechanics.moving_mass"] == {"field": "mechanics.moving_mass", "value": given, "reason": "given in --start"}
    assert report["structure"]["chosen"] == "basic" and report["verdict"]["level"] in ("good", "usable", "not good enough")
    assert "given in --start" in (out.parent / "rig.report.md").read_text()
    # named by --fit, the mass is fitted after all
    out2 = tmp_path / "b" / "rig.toml"
    r = run_cli(["identify", *parquet, "--start", start, "--out", out2, "--starts", "2", "--structure", "basic",
                 "--fit", ",".join(FITTED), "--fit", "mechanics.moving_mass"])
    assert r.exit_code == 0, r.output
    mass = load_rig(out2).mechanics.moving_mass
    assert mass != given and abs(mass / truth.mechanics.moving_mass - 1) < abs(given / truth.mechanics.moving_mass - 1)


@pytest.mark.slow
def test_fix_holds_a_default_field(logs, tmp_path):
    truth, files = logs
    start = start_file(tmp_path / "known.toml", truth, truth.mechanics.moving_mass)
    out = tmp_path / "rig.toml"
    r = run_cli(["identify", files["identify_blocked"][0], "--start", start, "--out", out, "--starts", "0",
                 "--fix", "valve_rod.overlap_negative", "--structure", "basic"])
    assert r.exit_code == 0, r.output
    assert "valve_rod.overlap_negative (--fix)" in r.stdout
    report = json.loads((tmp_path / "rig.report.json").read_text())
    assert [row["field"] for row in report["fields"]] == ["valve_base.overlap_positive"]
    # not in the start file and fixed: the value the start rig has without it
    assert load_rig(out).valve_rod.overlap_negative == load_rig(start).valve_rod.overlap_negative


def _column_map(folder):
    path = folder / "map.toml"
    path.write_text("[log]\nblocked = true\n")
    return path


def test_bad_field_options_are_one_line_errors(logs, tmp_path):
    _, files = logs
    log = files["identify_blocked"][0]
    for extra, needle in ((["--fix", "valve_base.overlap"], "--fix valve_base.overlap: not a rig field"),
                          (["--fit", "valve_base.overlap"], "--fit valve_base.overlap: not a numeric rig field"),
                          (["--fit", "lines.length"], "--fit lines.length: not fitted"),
                          (["--fit", "mechanics.moving_mass", "--fix", "mechanics.moving_mass"], "also named by --fit"),
                          (["--structure", "fancy"], "--structure fancy: allowed: auto, basic, extended"),
                          (["--blocked", tmp_path / "other.parquet"], "not one of the logs given"),
                          (["--blocked", log, "--free", log], "a log is either clamped or free"),
                          (["--free", log], "metadata says the rod was clamped"),
                          (["--columns", _column_map(tmp_path)], "the column map is for CSV logs; no log given is a .csv")):
        r = run_cli(["identify", log, "--out", tmp_path / "rig.toml", *extra])
        assert r.exit_code == 2 and needle in r.stderr and r.stderr.count("\n") == 1, (extra, r.output)
        assert "s, rod " not in r.output, (extra, r.output)  # refused before the logs' lines
    assert not (tmp_path / "rig.toml").exists()


@pytest.mark.slow
def test_one_column_map_with_a_clamped_and_a_free_csv(logs, tmp_path):
    truth, files = logs
    blocked_csv, free_csv = files["identify_blocked"][1], files["identify_free"][1]
    cmap = tmp_path / "map.toml"
    cmap.write_text("[log]\nblocked = false\n")  # every CSV log free, unless told otherwise
    start = start_file(tmp_path / "known.toml", truth, truth.mechanics.moving_mass)
    out = tmp_path / "rig.toml"
    args = ["identify", blocked_csv, free_csv, "--columns", cmap, "--start", start, "--out", out, "--starts", "0",
            "--structure", "basic"]
    r = run_cli(args)  # the clamped log read as free: its rod never moves
    assert r.exit_code == 2 and "mark the log blocked" in r.stderr, r.output
    r = run_cli(args + ["--blocked", blocked_csv])
    assert r.exit_code == 0, r.output
    assert "identify_blocked: " in r.stdout and "rod clamped" in r.stdout and "rod free" in r.stdout
    report = json.loads((tmp_path / "rig.report.json").read_text())
    assert [log["blocked"] for log in report["logs"]] == [True, False]
    # --free says the same as the map for the free log
    r = run_cli(args + ["--blocked", blocked_csv, "--free", free_csv, "--force"])
    assert r.exit_code == 0, r.output
