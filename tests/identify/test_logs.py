"""Logs: Parquet and CSV (with a column map) read alike; bad input gives one clear message naming the problem."""

import copy
import dataclasses

import numpy as np
import pytest

from cli_runner import run_cli
from identify.rigs import log_of
from pneuservo.identify.logs import ColumnMap, load_column_map, read_log
from pneuservo.params import ParameterError
from pneuservo.plant import default_rig
from pneuservo.sim.open_loop import simulate_open_loop
from pneuservo.sim.result import SimResult

RIG = default_rig()


def read(path, cmap=None):
    return read_log(path, RIG.control_period, RIG.sensors.position_range, RIG.supply.pressure, cmap)


def commands(n=1500):
    """Centre, extend, centre, retract, centre: moves the free rod both ways."""
    u1 = np.full(n, 5.0)
    u1[200:600], u1[900:1300] = 6.0, 4.0
    return u1, 10.0 - u1


@pytest.fixture(scope="module")
def result():
    u1, u2 = commands()
    return simulate_open_loop(RIG, u1, u2, 1.5, seed=3)


def with_signals(res: SimResult, **changes) -> SimResult:
    """A copy of ``res`` with signals replaced (value: array) or removed (value: None)."""
    signals = {k: v.copy() for k, v in res.signals.items()}
    units = dict(res.units)
    for name, value in changes.items():
        if value is None:
            signals.pop(name)
        else:
            signals[name] = np.asarray(value, dtype=np.float64)
    return SimResult(res.t.copy(), signals, units, copy.deepcopy(res.metadata))


def with_time(res: SimResult, t: np.ndarray) -> SimResult:
    return SimResult(t, {k: v.copy() for k, v in res.signals.items()}, dict(res.units), copy.deepcopy(res.metadata))


def test_parquet_and_csv_logs_read_the_same(result, tmp_path):
    pq = result.save(tmp_path / "run.parquet")
    csv = result.to_csv(tmp_path / "run.csv")
    a, b = read(pq), read(csv)
    assert a.name == "run" and not a.blocked and a.n == len(result.t)
    for sig in ("u1", "u2", "x", "p1", "p2"):
        np.testing.assert_allclose(getattr(a, sig), getattr(b, sig), rtol=1e-8, atol=0)
    np.testing.assert_array_equal(a.p_supply, result["p_supply"])
    assert not any("excluded" in note for note in a.notes)


def _stream(res: SimResult, path, drop=()):
    """``res``'s loop columns as a runtime log stream (the log writer's schema), rows ``drop`` left out."""
    import json

    import pyarrow as pa
    import pyarrow.ipc as ipc

    from pneuservo.sim.logs import META_KEY

    keep = np.setdiff1d(np.arange(len(res.t)), np.asarray(drop, dtype=np.int64))
    names = ["k", "u1", "u2", "x_meas", "p1_meas", "p2_meas"]
    cols = [keep.astype(np.float64)] + [np.asarray(res[n])[keep] for n in names[1:]]
    units = {"k": "-", **{n: res.units[n] for n in names[1:]}}
    meta = {META_KEY: json.dumps({"units": units, "metadata": {"period": RIG.control_period}}).encode()}
    schema = pa.schema([pa.field(n, pa.float64()) for n in names], metadata=meta)
    with open(path, "wb") as fh, ipc.new_stream(fh, schema) as writer:
        half = len(keep) // 2
        for part in (slice(0, half), slice(half, None)):  # two batches, as the writer drains them
            writer.write_batch(pa.record_batch([pa.array(c[part]) for c in cols], schema=schema))
    return path


def test_a_runtime_log_stream_reads_as_its_parquet_result(result, tmp_path):
    a = read(result.save(tmp_path / "run.parquet"))
    b = read(_stream(result, tmp_path / "run.arrows"))
    assert b.name == "run" and b.n == a.n and b.p_supply is None and not b.blocked
    for sig in ("u1", "u2", "x", "p1", "p2"):
        np.testing.assert_array_equal(getattr(a, sig), getattr(b, sig))
    # skipped periods (no row for k = 700…704): the held command, no measurement, as for any log
    c = read(_stream(result, tmp_path / "gaps.arrows", drop=range(700, 705)))
    assert c.n == a.n and np.isnan(c.x[700:705]).all() and np.array_equal(c.u1[700:705], np.repeat(a.u1[699], 5))
    assert any("5 missing control periods" in note for note in c.notes)


def test_a_stream_cut_inside_its_first_batch_says_it_is_cut_short(result, tmp_path):
    whole = _stream(result, tmp_path / "run.arrows").read_bytes()
    cut = tmp_path / "cut.arrows"
    cut.write_bytes(whole[: len(whole) // 3])  # inside the first of the two batches: none of them whole
    with pytest.raises(ParameterError, match=r"cut\.arrows: the log stream is cut short: 0 whole samples before its "
                                             r"damaged end; a log needs at least 1000 \(1 s\)$"):
        read(cut)


def test_csv_with_a_column_map_converts_the_declared_units(result, tmp_path):
    header = "time_ms,cmd_a,cmd_b,pos [mm],pa [kPa],pb [bar]"
    data = np.column_stack([result.t * 1e3, result["u1"], result["u2"], result["x_meas"] * 1e3,
                            result["p1_meas"] / 1e3, result["p2_meas"] / 1e5])
    path = tmp_path / "bench.csv"
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.12g}" for v in row) for row in data) + "\n")
    map_file = tmp_path / "map.toml"
    map_file.write_text('[columns]\nt = "time_ms"\nu1 = "cmd_a"\nu2 = "cmd_b"\nx_meas = "pos [mm]"\n'
                        'p1_meas = "pa [kPa]"\np2_meas = "pb [bar]"\n[units]\nt = "ms"\n[log]\nblocked = false\n')
    log = read(path, load_column_map(map_file))
    np.testing.assert_allclose(log.x, result["x_meas"], rtol=1e-9)
    np.testing.assert_allclose(log.p2, result["p2_meas"], rtol=1e-9)
    assert log.p_supply is None and any("p_supply not logged" in n for n in log.notes)


@pytest.mark.parametrize("removed", ["x_meas", "p2_meas", "u1"])
def test_a_missing_column_is_named(result, tmp_path, removed):
    pq = with_signals(result, **{removed: None}).save(tmp_path / "a.parquet")
    with pytest.raises(ParameterError, match=f"no column '{removed}'"):
        read(pq)
    csv = with_signals(result, **{removed: None}).to_csv(tmp_path / "a.csv")
    with pytest.raises(ParameterError, match=f"no column for '{removed}'"):
        read(csv)


def test_a_parquet_column_in_other_units_is_named(result, tmp_path):
    res = with_signals(result)
    res.units["x_meas"] = "mm"
    with pytest.raises(ParameterError, match="'x_meas' is in 'mm'"):
        read(res.save(tmp_path / "mm.parquet"))


@pytest.mark.parametrize("signal,scale,offset,needle", [
    ("x_meas", 1e3, 0.0, "in mm"),            # millimetres labelled metres
    ("p1_meas", 1e-5, 0.0, "kPa or bar"),     # bar labelled Pa
    ("p2_meas", 1.0, -101325.0, "gauge"),     # gauge labelled absolute
    ("u1", 1.0, -5.0, "centred commands"),    # commands about 0 instead of 5 V
    ("u2", 10.0, 0.0, "percent"),
])
def test_values_that_cannot_be_in_the_stated_unit(result, tmp_path, signal, scale, offset, needle):
    res = with_signals(result, **{signal: result[signal] * scale + offset})
    with pytest.raises(ParameterError, match=needle) as info:
        read(res.to_csv(tmp_path / "bad.csv"))
    assert signal in str(info.value) and "\n" not in str(info.value)


def test_time_in_milliseconds_is_named(result, tmp_path):
    res = with_time(result, result.t * 1e3)
    with pytest.raises(ParameterError, match=r"t in ms\?"):
        read(res.save(tmp_path / "ms.parquet"))


def test_nan_stretches_in_measurements_are_excluded_and_reported(result, tmp_path):
    p1 = result["p1_meas"].copy()
    p1[400:520] = np.nan
    log = read(with_signals(result, p1_meas=p1).save(tmp_path / "nan.parquet"))
    assert np.isnan(log.p1[400:520]).all() and np.isfinite(log.p1[:400]).all()
    assert any("p1_meas: 120 NaN samples excluded" in n and "t = 0.400–0.519 s" in n for n in log.notes)


@pytest.mark.parametrize("signal, value", [("p2_meas", np.inf), ("x_meas", -np.inf)])
def test_an_infinite_measurement_is_an_error_not_a_missing_sample(result, tmp_path, signal, value):
    v = result[signal].copy()
    v[100:201] = value
    with pytest.raises(ParameterError, match=rf"{signal} is infinite at t = 0\.100–0\.200 s"):
        read(with_signals(result, **{signal: v}).save(tmp_path / "inf.parquet"))


def test_nan_in_a_command_is_an_error_naming_where(result, tmp_path):
    u1 = result["u1"].copy()
    u1[700:705] = np.nan
    with pytest.raises(ParameterError, match=r"u1 is NaN or infinite at t = 0\.700–0\.704 s"):
        read(with_signals(result, u1=u1).save(tmp_path / "nanu.parquet"))


def test_non_uniform_time_base_is_an_error(result, tmp_path):
    t = result.t.copy()
    t[800:] += 0.00037  # a step of 1.37 ms
    with pytest.raises(ParameterError, match="non-uniform time base.*whole multiple of the 0.001 s"):
        read(with_time(result, t).save(tmp_path / "jitter.parquet"))


def test_missing_periods_are_filled_with_the_held_command(result, tmp_path):
    keep = np.ones(len(result.t), dtype=bool)
    keep[300:303] = False  # three periods the real-time loop skipped
    res = SimResult(result.t[keep], {k: v[keep] for k, v in result.signals.items()}, dict(result.units),
                    copy.deepcopy(result.metadata))
    log = read(res.save(tmp_path / "gap.parquet"))
    assert log.n == len(result.t) and np.isnan(log.x[300:303]).all()
    assert log.u1[300:303].tolist() == [result["u1"][299]] * 3
    assert any("3 missing control periods" in n for n in log.notes)
    long_gap = np.ones(len(result.t), dtype=bool)
    long_gap[300:500] = False
    res = SimResult(result.t[long_gap], {k: v[long_gap] for k, v in result.signals.items()}, dict(result.units), {})
    with pytest.raises(ParameterError, match="a gap of 0.201 s"):
        read(res.save(tmp_path / "longgap.parquet"))


def test_commands_that_never_move_the_rod(tmp_path):
    # a rod that does not move although its log says it is free (stuck, clamped, or no air)
    u1, u2 = commands()
    stuck = dataclasses.replace(RIG, mechanics=dataclasses.replace(RIG.mechanics, blocked=True))
    res = simulate_open_loop(stuck, u1, u2, 1.5, seed=1)
    res.metadata["rig"]["mechanics"]["blocked"] = False
    with pytest.raises(ParameterError, match="the command channels never move the rod") as info:
        read(res.save(tmp_path / "still.parquet"))
    assert "u1 4.000…6.0" in str(info.value) and "mark the log blocked" in str(info.value)
    res = simulate_open_loop(RIG, 5.0, 5.0, 1.5, seed=1)
    with pytest.raises(ParameterError, match="neither u1 nor u2 ever changes"):
        read(res.save(tmp_path / "const.parquet"))


def test_short_logs_and_other_files_are_refused(result, tmp_path):
    with pytest.raises(ParameterError, match="at least 1000"):
        read(result.window(0.0, 0.5).save(tmp_path / "short.parquet"))
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ParameterError, match="must be a .parquet result or a .csv"):
        read(tmp_path / "notes.txt")
    (tmp_path / "broken.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(ParameterError, match="broken.parquet"):
        read(tmp_path / "broken.parquet")
    with pytest.raises(ParameterError, match="no such log file"):
        read(tmp_path / "missing.parquet")


def test_column_map_errors_name_the_key(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text('[columns]\nposition = "x"\n')
    with pytest.raises(ParameterError, match="unknown signal 'position'"):
        load_column_map(f)
    f.write_text('[units]\nx_meas = "inch"\n')
    with pytest.raises(ParameterError, match="allowed units for it: m, cm, mm"):
        load_column_map(f)
    f.write_text('[units]\np1_meas = "kPa g"\n')
    with pytest.raises(ParameterError, match="gauge pressure"):
        load_column_map(f)
    with pytest.raises(ParameterError, match="blocked"):
        ColumnMap(blocked="yes")


def test_the_blocked_flag_of_a_log_is_checked_against_its_position(result, tmp_path):
    res = with_signals(result)
    res.metadata["rig"]["mechanics"]["blocked"] = True
    with pytest.raises(ParameterError, match="clamped rod but x_meas moves"):
        read(res.save(tmp_path / "liar.parquet"))


def test_cli_bad_logs_exit_2_with_one_line_and_write_nothing(result, tmp_path):
    import pneuservo.cli.identify  # noqa: F401 - registers the command

    u1 = result["u1"].copy()
    u1[10] = np.nan
    bad = with_signals(result, u1=u1).save(tmp_path / "bad.parquet")
    out = tmp_path / "fit" / "rig.toml"
    r = run_cli(["identify", bad, "--out", out])
    assert r.exit_code == 2 and "u1 is NaN" in r.stderr and "Traceback" not in r.output
    assert r.stderr.count("\n") == 1 and not out.parent.exists()
    good = result.save(tmp_path / "good.parquet")
    r = run_cli(["identify", good, "--out", out, "--fit", "valve_base.overlap"])
    assert r.exit_code == 2 and "not a numeric rig field" in r.stderr and not out.parent.exists()
    r = run_cli(["identify", good, "--out", tmp_path / "rig.txt"])
    assert r.exit_code == 2 and "TOML" in r.stderr


def test_a_valve_that_never_acts_cannot_be_fitted(tmp_path):
    from pneuservo.identify import identify

    n = 1500
    u1 = np.full(n, 5.0)
    u1[200:700] = 7.0
    res = simulate_open_loop(dataclasses.replace(RIG, mechanics=dataclasses.replace(RIG.mechanics, blocked=True)),
                             u1, 5.0, 1.5, seed=2)
    log = log_of(res, "one_valve", blocked=True)
    with pytest.raises(ParameterError, match=r"u2 never moves the rod or changes p2 in any log.*valve_rod"):
        identify([log], RIG)
