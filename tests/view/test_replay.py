"""Replay: logs are read as their files hold them; files that are not pneuservo logs are refused with one clear line."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pneuservo.sim.logs import open_log
from pneuservo.view.replay import LogError, list_logs, load_log, load_log_bytes, resolve_in
from pneuservo.view.signals import CHARTS, layout_for

pytestmark = pytest.mark.untimed  # no wall-clock waits: the first pass (tests/conftest.py)


def _same(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)


@pytest.mark.parametrize("relative", ["sim/position_short.parquet", "rt/position_short.parquet"])
def test_a_parquet_log_is_shown_with_the_values_of_its_file(logs, relative):
    path = logs / relative
    result = open_log(path)
    data = load_log(path)
    s = data.series
    assert _same(s["t"], result.t)
    for key in ("x", "x_d", "p1", "p2", "f1", "f2", "d_n1", "d_p1", "b0_1", "d_n2", "theta_m", "theta_eta"):
        assert _same(s[key], result[key]), key
    command = "u1_cmd" if "u1_cmd" in result.signals else "u1"
    assert _same(s["u1"], result[command])
    assert _same(s["error"], result["x_meas"] - result["x_d"])
    # what the page decodes: float64 blocks in the order of `keys`
    blocks = np.frombuffer(data.payload(), dtype="<f8").reshape(len(data.keys), -1)
    for j, key in enumerate(data.keys):
        assert _same(blocks[j], s[key]), key
    charts = {c["id"] for c in data.describe()["charts"]}
    assert {"position", "error", "pressure", "force", "valves", "deadband1", "deadband2", "theta_m"} <= charts
    assert ("timing" in charts) == relative.startswith("rt/")  # a simulation has no loop timing


def test_the_log_stream_shows_the_same_signals_as_the_result_of_the_same_run(logs):
    stream = load_log(logs / "rt" / "position_short.arrows").series
    result = load_log(logs / "rt" / "position_short.parquet").series
    for key in ("t", "x", "x_d", "p1", "p2", "f1", "f2", "u1", "u2", "d_n1", "theta_k", "error", "late", "F"):
        assert _same(stream[key], result[key]), key


def test_an_upload_is_read_from_memory_like_the_file(logs, tmp_path):
    path = logs / "sim" / "position_short.parquet"
    before = set(tmp_path.iterdir())
    data = load_log_bytes(path.read_bytes(), "mine.parquet")
    assert _same(data.series["x"], open_log(path)["x"]) and data.name == "mine.parquet"
    assert set(tmp_path.iterdir()) == before


def _plain_parquet(path):
    pq.write_table(pa.table({"t": [0.0, 1.0], "x": [1.0, 2.0]}), path)
    return path


@pytest.mark.parametrize("make, why", [
    (lambda p: p.write_bytes(b"hello, not a log\n") and p, "not a pneuservo log"),
    (lambda p: _plain_parquet(p), "no pneuservo metadata"),
    (lambda p: p.write_bytes(b"PAR1" + bytes(100)) and p, "not a readable Parquet"),
    (lambda p: p.write_bytes(b"\xff\xff\xff\xff" + bytes(64)) and p, "not a pneuservo log"),
])
@pytest.mark.parametrize("suffix", [".parquet", ".arrows", ".txt"])
def test_a_file_that_is_not_a_pneuservo_log_gets_one_line_naming_it(tmp_path, make, why, suffix):
    path = make(tmp_path / f"thing{suffix}")
    with pytest.raises(LogError) as err:
        load_log(path)
    text = str(err.value)
    assert text.startswith(f"thing{suffix}: ") and "\n" not in text and "not a pneuservo log" in text
    with pytest.raises(LogError, match="not a pneuservo log"):
        load_log_bytes(path.read_bytes(), path.name)


def test_missing_empty_and_outside_files_are_refused(logs, tmp_path):
    with pytest.raises(LogError, match="no such file"):
        load_log(tmp_path / "nothing.parquet")
    with pytest.raises(LogError, match="empty"):
        load_log_bytes(b"", "empty.parquet")
    with pytest.raises(LogError, match="outside the logs folder"):
        resolve_in(logs / "sim", "../rt/position_short.parquet")
    with pytest.raises(LogError, match="not a log file"):
        resolve_in(logs, "sim")
    assert resolve_in(logs, "sim/position_short.parquet") == (logs / "sim" / "position_short.parquet").resolve()
    listed = {item["path"] for item in list_logs(logs)}
    assert {"sim/position_short.parquet", "rt/position_short.parquet", "rt/position_short.arrows"} <= listed


def test_layout_keeps_only_the_charts_a_source_has():
    pid_like = layout_for({"t", "x", "x_d", "p1", "p2", "u1", "u2", "error"}, "position")
    assert [c["id"] for c in pid_like] == ["position", "error", "pressure", "valves"]
    force = {c["id"]: c for c in layout_for({"t", "f1", "f2", "f1_ref", "error"}, "force_chamber")}
    assert force["error"]["unit"] == "N" and math.isclose(force["error"]["scale"], 1.0)
    assert len(CHARTS) == len({c.id for c in CHARTS})


@pytest.mark.parametrize("damage", ["[1]", '{"units": {}, "metadata": "x"}'])
@pytest.mark.parametrize("relative", ["sim/position_short.parquet", "rt/position_short.arrows"])
def test_metadata_that_is_json_but_not_pneuservo_s_is_one_line(logs, tmp_path, damage, relative):
    # valid JSON of the wrong shape in the file's own metadata: refused like any other damage
    import pyarrow.ipc as ipc

    source = logs / relative
    if source.suffix == ".parquet":
        table = pq.read_table(source)
    else:
        with open(source, "rb") as f:
            table = ipc.open_stream(f).read_all()
    key = next(k for k in table.schema.metadata if b"pneuservo" in k)
    table = table.replace_schema_metadata({**table.schema.metadata, key: damage.encode()})
    path = tmp_path / f"damaged{source.suffix}"
    if source.suffix == ".parquet":
        pq.write_table(table, path)
    else:
        with open(path, "wb") as f, ipc.new_stream(f, table.schema) as writer:
            writer.write_table(table)
    with pytest.raises(LogError) as err:
        load_log(path)
    assert str(err.value).startswith(f"{path.name}: not a pneuservo log") and "\n" not in str(err.value)


@pytest.mark.parametrize("relative", ["rt/position_short.parquet", "rt/position_short.arrows"])
def test_a_runtime_log_names_the_safety_limits_its_run_had(logs, relative):
    from pneuservo.rt.config import SafetyConfig

    limits = load_log(logs / relative).info["limits"]
    safety = SafetyConfig()
    assert limits == {"x": [safety.x_min, safety.x_max], "p": [safety.p_min, safety.p_max]}
    assert load_log(logs / "sim" / "position_short.parquet").info["limits"] is None  # a simulation has none
