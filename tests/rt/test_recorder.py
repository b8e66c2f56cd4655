"""The log writer process: rows arrive in the stream in order; the stream survives a killed loop process."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from pneuservo.rt.io import TRUTH_NAMES
from pneuservo.rt.recorder import FIXED_COLUMNS, N_FIXED, MemoryRecorder, StreamRecorder, log_columns
from pneuservo.sim.logs import read_stream_table

RECORD = (("fault", "-", 3), ("b0_1", "V", 1))
COLUMNS = log_columns(RECORD)


def rows(n: int):
    """``n`` distinct rows: (row, truth, cstate) with the sample index in column k."""
    cstate = np.arange(5, dtype=float)
    for k in range(n):
        row = np.full(N_FIXED, float(k))
        truth = np.full(len(TRUTH_NAMES), -float(k))
        cstate[3] = k * 0.5
        yield row, truth, cstate


def test_stream_holds_every_row_in_order(tmp_path):
    rec = StreamRecorder(COLUMNS, np.array([3, 1]), tmp_path / "log.arrows", {"run": "test"}, interval=0.02)
    rec.start()
    for row, truth, cstate in rows(5000):
        rec.commit(row, truth, cstate)
    info = rec.close()
    assert info["complete"] and info["rows"] == 5000 and info["lost"] == 0
    names, units, meta, table, complete = read_stream_table(tmp_path / "log.arrows")
    assert complete and meta == {"run": "test"}
    assert names == [n for n, _ in COLUMNS] and units["b0_1"] == "V" and units["true_x"] == "m"
    k = np.arange(5000.0)
    assert np.array_equal(table[:, 0], k)
    assert np.array_equal(table[:, N_FIXED], -k)  # the truth block
    assert np.array_equal(table[:, names.index("fault")], k * 0.5) and np.all(table[:, names.index("b0_1")] == 1.0)
    assert np.array_equal(rec.rows(), table)


def test_existing_stream_is_not_overwritten(tmp_path):
    from pneuservo.files import OutputExistsError

    path = tmp_path / "log.arrows"
    path.write_bytes(b"precious")
    with pytest.raises(OutputExistsError):
        StreamRecorder(COLUMNS, np.array([3, 1]), path, {}).start()
    assert path.read_bytes() == b"precious"


def test_memory_recorder_counts_what_did_not_fit():
    rec = MemoryRecorder(COLUMNS, np.array([3, 1]), capacity=10)
    for row, truth, cstate in rows(12):
        rec.commit(row, truth, cstate)
    assert rec.close() == {"rows": 10, "lost": 2, "complete": True}
    assert np.array_equal(rec.rows()[:, 0], np.arange(10.0))


def test_stream_is_complete_after_the_loop_process_is_killed(tmp_path):
    """SIGKILL to the process that logs: its writer notices, drains what it has and closes the stream."""
    path = tmp_path / "log.arrows"
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from pneuservo.rt.recorder import StreamRecorder, log_columns, N_FIXED
        rec = StreamRecorder(log_columns({RECORD!r}), np.array([3, 1]), {str(path)!r}, {{}}, interval=0.02)
        rec.start()
        row, truth, cstate = np.zeros(N_FIXED), np.zeros(8), np.zeros(5)
        k = 0
        while True:
            row[0] = k
            rec.commit(row, truth, cstate)
            k += 1
            if k == 2000:
                print("committed", flush=True)
            time.sleep(0.0001)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "committed"
    time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:  # the writer finishes on its own
        try:
            names, units, meta, table, complete = read_stream_table(path)
            if complete and table.shape[0] >= 2000:
                break
        except ValueError:
            pass
        time.sleep(0.1)
    names, units, meta, table, complete = read_stream_table(path)
    assert complete and table.shape[0] >= 2000
    assert np.array_equal(table[:, 0], np.arange(table.shape[0], dtype=float))  # no gap, no duplicate


def test_truncated_stream_gives_its_whole_batches(tmp_path):
    rec = StreamRecorder(COLUMNS, np.array([3, 1]), tmp_path / "log.arrows", {}, interval=0.01)
    rec.start()
    for i, (row, truth, cstate) in enumerate(rows(3000)):
        rec.commit(row, truth, cstate)
        if i % 500 == 0:
            time.sleep(0.05)  # several batches
    rec.close()
    data = (tmp_path / "log.arrows").read_bytes()
    cut = tmp_path / "cut.arrows"
    cut.write_bytes(data[: len(data) * 2 // 3])  # a crash in the middle of a write
    names, units, meta, table, complete = read_stream_table(cut)
    assert not complete and 0 < table.shape[0] < 3000
    assert np.array_equal(table[:, 0], np.arange(table.shape[0], dtype=float))


def test_not_a_stream_is_a_clear_error(tmp_path):
    p = tmp_path / "x.arrows"
    p.write_bytes(b"not arrow")
    with pytest.raises(ValueError, match="not a readable runtime log stream"):
        read_stream_table(p)


def test_fixed_columns_have_units():
    assert len(FIXED_COLUMNS) == N_FIXED and all(u for _, u in FIXED_COLUMNS)
