"""Logs that would be read wrongly or count twice: refused with one line naming the file, exit code 2, before any fit."""

import csv
import dataclasses

import numpy as np
import pytest

import pneuservo.cli.identify  # noqa: F401 - registers the command
from cli_runner import run_cli
from pneuservo.identify.logs import load_column_map, read_log
from pneuservo.identify.replay import LogReplay
from pneuservo.params import ParameterError
from pneuservo.plant import default_rig, save_rig
from pneuservo.sim.open_loop import simulate_open_loop

RIG = default_rig()


def read(path, cmap=None):
    return read_log(path, RIG.control_period, RIG.sensors.position_range, RIG.supply.pressure, cmap)


@pytest.fixture(scope="module")
def result():
    n = 1500
    u1 = np.full(n, 5.0)
    u1[200:600], u1[900:1300] = 6.0, 4.0
    return simulate_open_loop(RIG, u1, 10.0 - u1, 1.5, seed=3)


def csv_rows(result, tmp_path):
    """pneuservo's own CSV of ``result`` as rows (header first)."""
    with open(result.to_csv(tmp_path / "own.csv"), newline="", encoding="utf-8") as f:
        return list(csv.reader(f))


def write_rows(path, rows, encoding="utf-8"):
    with open(path, "w", newline="", encoding=encoding) as f:
        csv.writer(f).writerows(rows)
    return path


def with_column(rows, header, values):
    return [rows[0] + [header]] + [row + [v] for row, v in zip(rows[1:], values)]


def assert_one_line_exit_2(r, *needles):
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and r.stderr.count("\n") == 1, r.output
    for needle in needles:
        assert needle in r.stderr, r.stderr


def test_a_header_that_is_not_utf8_names_the_file(result, tmp_path):
    rows = with_column(csv_rows(result, tmp_path), "Kraft [N] ä", ["0"] * (len(result.t)))
    path = write_rows(tmp_path / "latin.csv", rows, encoding="latin-1")
    with pytest.raises(ParameterError, match=r"latin\.csv: not UTF-8 .*must be UTF-8"):
        read(path)
    out = tmp_path / "o" / "rig.toml"
    assert_one_line_exit_2(run_cli(["identify", path, "--out", out]), "latin.csv", "UTF-8")
    assert not out.parent.exists()


def test_the_same_header_twice_is_refused(result, tmp_path):
    rows = csv_rows(result, tmp_path)
    i = rows[0].index("x_meas [m]")
    path = write_rows(tmp_path / "twice.csv", with_column(rows, "x_meas [m]", [r[i] for r in rows[1:]]))
    with pytest.raises(ParameterError, match=r"twice\.csv: column 'x_meas \[m\]' \(x_meas\) appears 2 times"):
        read(path)
    assert_one_line_exit_2(run_cli(["identify", path, "--out", tmp_path / "o" / "rig.toml"]), "appears 2 times")


def test_one_signal_in_two_units_is_not_guessed(result, tmp_path):
    rows = csv_rows(result, tmp_path)
    i = rows[0].index("x_meas [m]")
    path = write_rows(tmp_path / "mm.csv", with_column(rows, "x_meas [mm]", [repr(1e3 * float(r[i])) for r in rows[1:]]))
    with pytest.raises(ParameterError, match=r"mm\.csv: 2 columns could be x_meas \('x_meas \[m\]', 'x_meas \[mm\]'\)"):
        read(path)
    # choosing one in a column map settles it
    map_file = tmp_path / "map.toml"
    map_file.write_text('[columns]\nx_meas = "x_meas [mm]"\n')
    np.testing.assert_allclose(read(path, load_column_map(map_file)).x, result["x_meas"], rtol=1e-7)


def test_two_signals_from_one_column_are_refused(result, tmp_path):
    path = result.to_csv(tmp_path / "log.csv")
    map_file = tmp_path / "map.toml"
    map_file.write_text('[columns]\np2_meas = "p1_meas [Pa]"\n')
    with pytest.raises(ParameterError, match=r"p1_meas and p2_meas would both be read from column 'p1_meas \[Pa\]'"):
        read(path, load_column_map(map_file))
    r = run_cli(["identify", path, "--columns", map_file, "--out", tmp_path / "o" / "rig.toml"])
    assert_one_line_exit_2(r, "log.csv", "own column")
    map_file.write_text('[columns]\np1_meas = "p"\np2_meas = "p"\n')
    with pytest.raises(ParameterError, match=r"map\.toml: .*p1_meas and p2_meas both name column 'p'"):
        load_column_map(map_file)


def test_a_supply_ripple_without_a_logged_supply_is_refused_before_the_fit(result, tmp_path):
    rippled = dataclasses.replace(RIG, supply=dataclasses.replace(RIG.supply, ripple_amplitude=1000.0,
                                                                  ripple_frequency=5.0))
    rows = csv_rows(result, tmp_path)
    j = rows[0].index("p_supply [Pa]")
    path = write_rows(tmp_path / "nosupply.csv", [row[:j] + row[j + 1:] for row in rows])
    log = read(path)
    assert log.p_supply is None
    with pytest.raises(ParameterError, match=r"nosupply\.csv: no supply pressure logged .*ripple_amplitude = 1000 Pa"):
        LogReplay(log, rippled)
    LogReplay(read(result.to_csv(tmp_path / "with_supply.csv")), rippled)  # a logged supply carries its own ripple
    start = save_rig(rippled, tmp_path / "start.toml")
    out = tmp_path / "o" / "rig.toml"
    # a complete rig file as --start is a starting point; one field keeps the test's fit small
    r = run_cli(["identify", path, "--start", start, "--out", out, "--starts", "0", "--fit", "valve_base.overlap_positive"])
    assert_one_line_exit_2(r, "nosupply.csv", "ripple")
    assert "all logs:" not in r.stdout and not out.exists()  # no fit stage ran


def test_the_same_log_given_twice_is_refused(result, tmp_path):
    log = result.save(tmp_path / "run.parquet")
    (tmp_path / "sub").mkdir()
    out = tmp_path / "o" / "rig.toml"
    for again in (log, tmp_path / "sub" / ".." / "run.parquet"):
        r = run_cli(["identify", log, again, "--out", out])
        assert_one_line_exit_2(r, "given twice", "run.parquet")
    assert not out.parent.exists()
    # two different files with the same stem are still two logs (named run, run_2)
    other = tmp_path / "sub" / "run.parquet"
    result.save(other)
    assert pneuservo.cli.identify._log_names([log, other]) == ["run", "run_2"]
    pneuservo.cli.identify._check_distinct([log, other])


def test_damaged_parquet_metadata_or_columns_are_one_line(result, tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    good = result.save(tmp_path / "good.parquet")
    table = pq.read_table(good)
    meta = dict(table.schema.metadata)
    key = next(k for k in meta if b"pneuservo" in k)
    doc = json.loads(meta[key])
    doc["metadata"]["rig"] = "abc"  # not a table: whether the rod was clamped is then not known
    pq.write_table(table.replace_schema_metadata({**meta, key: json.dumps(doc).encode()}), tmp_path / "rig.parquet")
    assert read(tmp_path / "rig.parquet").blocked is False  # read as for a CSV: the rod moves, so free
    listed = table.set_column(table.column_names.index("p1_meas"), "p1_meas",
                              pa.array([[v] for v in table.column("p1_meas").to_pylist()]))
    pq.write_table(listed.replace_schema_metadata(meta), tmp_path / "list.parquet")
    with pytest.raises(ParameterError, match=r"list.parquet: column 'p1_meas' does not hold one number per sample"):
        read(tmp_path / "list.parquet")


def test_a_stuck_pressure_sensor_is_refused(result, tmp_path):
    # the rod sweeps millimetres, p1 never changes: a stuck sensor the fit would explain away
    rows = csv_rows(result, tmp_path)
    col = next(i for i, h in enumerate(rows[0]) if h.startswith("p1_meas"))
    for r in rows[1:]:
        r[col] = rows[1][col]
    write_rows(tmp_path / "stuck.csv", rows)
    with pytest.raises(ParameterError, match=r"stuck.csv: p1_meas stays within 0 kPa while the rod moves .* stuck"):
        read(tmp_path / "stuck.csv")
    read(result.to_csv(tmp_path / "fine.csv"))  # the same log as measured is accepted


def _replaced(table, name, pa_type, values):
    import pyarrow as pa

    i = table.column_names.index(name)
    field = pa.field(name, pa_type, metadata=table.schema.field(name).metadata)
    return table.set_column(i, field, pa.array(values, type=pa_type)).replace_schema_metadata(table.schema.metadata)


@pytest.mark.parametrize("column", ["u1", "t"])
@pytest.mark.parametrize("kind", ["text", "true/false values"])
def test_a_parquet_column_that_is_not_numbers_is_refused(result, tmp_path, kind, column):
    """Text that reads as numbers ("5.0") would convert; it is still not a logged signal (the time base neither)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(result.save(tmp_path / "good.parquet"))
    values = table.column(column).to_pylist()
    if kind == "text":
        bad = _replaced(table, column, pa.string(), [repr(v) for v in values])
    else:
        bad = _replaced(table, column, pa.bool_(), [v > 0.5 for v in values])
    pq.write_table(bad, tmp_path / "bad.parquet")
    r = run_cli(["identify", tmp_path / "bad.parquet", "--out", tmp_path / "o" / "rig.toml"])
    assert_one_line_exit_2(r, "bad.parquet", f"column '{column}'", f"holds {kind}, not numbers")
    assert not (tmp_path / "o").exists()


def test_a_time_column_with_one_cell_of_text_is_refused(result, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(result.save(tmp_path / "good.parquet"))
    values = [str(v) for v in table.column("t").to_pylist()]
    values[7] = "abc"
    pq.write_table(_replaced(table, "t", pa.string(), values), tmp_path / "bad.parquet")
    r = run_cli(["identify", tmp_path / "bad.parquet", "--out", tmp_path / "o" / "rig.toml"])
    assert_one_line_exit_2(r, "bad.parquet", "column 't'", "not numbers")


def test_a_parquet_file_named_csv_is_refused_not_read_past_the_checks(result, tmp_path):
    """Read as a CSV it would skip the Parquet checks (units, the clamp in its metadata)."""
    path = result.save(tmp_path / "log.parquet").rename(tmp_path / "log.csv")
    r = run_cli(["identify", path, "--out", tmp_path / "o" / "rig.toml"])
    assert_one_line_exit_2(r, "log.csv", "a Parquet file named .csv", "name it .parquet")


@pytest.mark.parametrize("force", [1e30, -2e5])
def test_an_external_force_beyond_any_load_is_refused(result, tmp_path, force):
    from pneuservo.sim.result import SimResult

    signals = {k: v.copy() for k, v in result.signals.items()}
    signals["f_ext"] = np.full(len(result.t), force)
    res = SimResult(result.t.copy(), signals, {**result.units, "f_ext": "N"}, dict(result.metadata))
    r = run_cli(["identify", res.save(tmp_path / "f.parquet"), "--out", tmp_path / "o" / "rig.toml"])
    assert_one_line_exit_2(r, "f.parquet", "f_ext ranges", "[-100000, 100000] N")


def test_a_unit_for_a_signal_that_is_not_read_is_refused(result, tmp_path):
    rows = csv_rows(result, tmp_path)
    keep = [i for i, h in enumerate(rows[0]) if not h.startswith("f_ext")]
    write_rows(tmp_path / "log.csv", [[row[i] for i in keep] for row in rows])
    cmap = tmp_path / "map.toml"
    cmap.write_text('[units]\nf_ext = "kN"\n')
    r = run_cli(["identify", tmp_path / "log.csv", "--columns", cmap, "--out", tmp_path / "o" / "rig.toml"])
    assert_one_line_exit_2(r, "log.csv", "[units] gives f_ext in 'kN'", "no column for f_ext")
    assert not (tmp_path / "o").exists()
    read(tmp_path / "log.csv")  # without the map the log reads (f_ext not logged)


def test_a_fifo_or_device_given_as_a_log_is_refused_without_opening_it(tmp_path):
    import os

    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)  # opening it for reading would block until a writer came
    for path in (fifo, "/dev/zero", "/dev/null"):
        r = run_cli(["identify", path, "--out", tmp_path / "o" / "rig.toml"])
        assert_one_line_exit_2(r, str(path), "not a regular file")
    assert not (tmp_path / "o").exists()


def test_logs_longer_than_the_fit_takes_are_refused_with_the_limit(tmp_path):
    from pneuservo.identify.fit import MAX_FIT_SECONDS, identify
    from pneuservo.identify.logs import MeasuredLog

    n = int(MAX_FIT_SECONDS / RIG.control_period) + 2  # one period over the limit
    zeros = np.zeros(n)
    log = MeasuredLog("long", "long.csv", RIG.control_period, np.arange(n) * RIG.control_period, zeros + 5.0,
                      zeros + 5.0, zeros, None, zeros, zeros + 1e5, zeros + 1e5, False)
    lines = []
    with pytest.raises(ParameterError) as info:
        identify([log], RIG, progress=lines.append)
    message = str(info.value)
    assert f"at most {MAX_FIT_SECONDS:g} s of logs" in message and "long 600 s" in message and "\n" not in message
    assert not lines  # refused before any stage
