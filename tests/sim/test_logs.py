"""The one log reader: Parquet, runtime stream and CSV read to the same signals; refusals are one line naming the file."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pytest

from pneuservo.sim.logs import (
    META_KEY,
    ColumnMap,
    LogError,
    LogNotFound,
    LogTooLarge,
    is_log,
    log_kind,
    open_log,
    read_stream_table,
)
from pneuservo.sim.result import SimResult

PERIOD = 1e-3


@pytest.fixture
def result():
    rng = np.random.default_rng(4)
    n = 300
    t = np.arange(n) * PERIOD
    signals = {"u1": 5 + rng.standard_normal(n), "u2": 5 + rng.standard_normal(n),
               "x_meas": 0.02 + 1e-3 * rng.standard_normal(n), "p1_meas": 3e5 + 1e3 * rng.standard_normal(n),
               "p2_meas": 2e5 + 1e3 * rng.standard_normal(n)}
    units = {"u1": "V", "u2": "V", "x_meas": "m", "p1_meas": "Pa", "p2_meas": "Pa"}
    return SimResult(t, signals, units, {"title": "made here"})


def _stream(res, path, meta=None):
    names = ["k", *res.names]
    cols = [np.arange(len(res.t), dtype=np.float64), *(res[n] for n in res.names)]
    key = {META_KEY: json.dumps({"units": {"k": "-", **res.units},
                                 "metadata": {"period": PERIOD} if meta is None else meta}).encode()}
    schema = pa.schema([pa.field(n, pa.float64()) for n in names], metadata=key)
    with open(path, "wb") as fh, ipc.new_stream(fh, schema) as writer:
        writer.write_batch(pa.record_batch([pa.array(c) for c in cols], schema=schema))
    return path


def test_the_three_kinds_read_to_the_same_signals(result, tmp_path):
    pq, csv, stream = (result.save(tmp_path / "a.parquet"), result.to_csv(tmp_path / "a.csv"),
                       _stream(result, tmp_path / "a.arrows"))
    a, b, c = open_log(pq), open_log(csv), open_log(stream)
    assert a.metadata["title"] == "made here" and c.metadata == {"rt": {"period": PERIOD}, "complete": True}
    for sig in ("u1", "u2", "x_meas", "p1_meas", "p2_meas"):
        assert np.array_equal(a[sig], result[sig]) and np.array_equal(c[sig], result[sig])
        np.testing.assert_allclose(b[sig], result[sig], rtol=1e-8)  # the CSV's text precision
        assert a.units[sig] == b.units[sig] == c.units[sig]
    assert np.array_equal(c.t, np.arange(len(result.t)) * PERIOD)
    assert [log_kind(p) for p in (pq, csv, stream)] == ["parquet", "csv", "arrows"]
    assert is_log(pq) and is_log(stream) and not is_log(csv)
    # from memory: the kind from the first bytes, or from the name's suffix
    assert np.array_equal(open_log(pq.read_bytes(), name="upload")["u1"], result["u1"])
    assert np.array_equal(open_log(csv.read_bytes(), name="up.csv")["u2"], b["u2"])


def test_a_csv_with_a_column_map_is_converted_to_si(result, tmp_path):
    path = tmp_path / "bench.csv"
    rows = np.column_stack([result.t * 1e3, result["u1"], result["u2"], result["x_meas"] * 1e3,
                            result["p1_meas"] / 1e5, result["p2_meas"] / 1e3])
    path.write_text("ms,a,b,pos,pa,pb\n" + "\n".join(",".join(f"{v:.15g}" for v in r) for r in rows) + "\n")
    cmap = ColumnMap({"t": "ms", "u1": "a", "u2": "b", "x_meas": "pos", "p1_meas": "pa", "p2_meas": "pb"},
                     {"t": "ms", "x_meas": "mm", "p1_meas": "bar", "p2_meas": "kPa"})
    log = open_log(path, columns=cmap)
    np.testing.assert_allclose(log.t, result.t, rtol=1e-12, atol=1e-15)
    for sig in ("x_meas", "p1_meas", "p2_meas"):
        np.testing.assert_allclose(log[sig], result[sig], rtol=1e-12)
    with pytest.raises(LogError, match=r"bench\.csv: no column for 't'"):
        open_log(path)


def test_refusals_are_one_line_naming_the_file(result, tmp_path):
    with pytest.raises(LogNotFound, match="none.parquet: no such file") as err:
        open_log(tmp_path / "none.parquet")
    assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, ValueError)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(LogError, match="notes.txt: not a pneuservo log"):
        open_log(tmp_path / "notes.txt")
    with pytest.raises(LogError, match="is a folder"):
        open_log(tmp_path)
    with pytest.raises(LogError, match="the file is empty"):
        open_log(b"", name="x.parquet")
    damaged = _stream(result, tmp_path / "damaged.arrows", meta=[1])
    with pytest.raises(LogError, match="damaged.arrows: not a pneuservo log .its metadata is damaged"):
        open_log(damaged)
    assert read_stream_table(damaged)[0][0] == "k"  # the raw form leaves the run metadata to its reader
    big = result.save(tmp_path / "big.parquet")
    with pytest.raises(LogTooLarge, match="big.parquet: 300 rows"):
        open_log(big, max_bytes=1000)
    assert len(open_log(big, max_bytes=1 << 20).t) == 300
