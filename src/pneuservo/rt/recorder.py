"""The loop's side of logging: one row per period into a preallocated ring, nothing else.

:class:`LogColumn` is the layout of a row: the loop's own columns (sample index, timing,
misses, safe state, measurements, commands), then the plant truth of simulated backends
(:data:`~pneuservo.rt.io.TRUTH_NAMES`), then the controller's recorded state signals.
Committing a row is one call of the compiled :func:`_commit_row` (≈ 0.5 µs: copying 40
values from Python costs several µs) and one counter update.

* :class:`StreamRecorder`: the ring lives in shared memory and the writer process of
  :mod:`pneuservo.rt.drain` streams it to an Arrow IPC file while the run goes on;
* :class:`MemoryRecorder`: an in-process array (tests, benchmarks, runs without files).

Every recorder has a :attr:`Recorder.stop_word`, a one-integer memoryview the loop reads
once per period (≈ 30 ns): non-zero asks for the safe state. The stream recorder's lives in
the shared-memory header, where the writer process sets it when ``pneuservo view`` asks
for a stop (:mod:`pneuservo.rt.feed`).
"""

from __future__ import annotations

import json
import math
import os
import time
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np

from .._jit import kernel
from ..sim.logs import read_stream_table
from . import drain
from .io import TRUTH_NAMES

__all__ = ["LogColumn", "N_FIXED", "FIXED_COLUMNS", "log_columns", "Recorder", "MemoryRecorder", "StreamRecorder"]


class LogColumn(IntEnum):
    """The loop's own columns of a log row."""

    K = 0           #: sample index
    T_HOST = 1      #: host time of the read's end since the loop started, s
    LATE = 2        #: wake-up lateness after the deadline, s (device-paced: after the device's schedule)
    READ = 3        #: time in read(), s
    STEP = 4        #: time in the controller and the safety checks, s
    WRITE = 5       #: time in write(), s
    MISSED = 6      #: missed periods so far
    SAFE = 7        #: 1 once the safe state latched
    TRIP = 8        #: TripReason code (0: none)
    IO_STATUS = 9   #: the backend's StatusFlag bits of the sample
    ANOMALIES = 10  #: discarded packets so far
    X_MEAS = 11     #: measured position, m
    P1_MEAS = 12    #: measured base-chamber pressure, Pa
    P2_MEAS = 13    #: measured rod-chamber pressure, Pa
    REF = 14        #: the mode's tracked reference (x_d m, f1_d N or F_d N)
    U1_CMD = 15     #: command written for valve 1, V
    U2_CMD = 16     #: command written for valve 2, V
    U1 = 17         #: voltage valve 1 got (after the DAC) as far as known, V (NaN: unknown)
    U2 = 18         #: voltage valve 2 got, V


N_FIXED = len(LogColumn)

#: name, unit of each of the loop's own columns
FIXED_COLUMNS: tuple[tuple[str, str], ...] = (
    ("k", "-"), ("t_host", "s"), ("late", "s"), ("read_time", "s"), ("step_time", "s"), ("write_time", "s"),
    ("missed", "-"), ("safe", "-"), ("trip", "-"), ("io_status", "-"), ("anomalies", "-"),
    ("x_meas", "m"), ("p1_meas", "Pa"), ("p2_meas", "Pa"), ("ref", "-"), ("u1_cmd", "V"), ("u2_cmd", "V"),
    ("u1", "V"), ("u2", "V"),
)


def log_columns(controller_record) -> list[tuple[str, str]]:
    """Every column of a log row: the loop's, ``true_*`` plant truth, the controller's ``(name, unit, index)`` signals."""
    return [*FIXED_COLUMNS, *((f"true_{n}", u) for n, u in TRUTH_NAMES), *((n, u) for n, u, _ in controller_record)]


@kernel
def _commit_row(ring, slot, row, truth, cstate, rec_idx):
    """Copy the loop's columns, the truth and the recorded controller state into ``ring[slot]``."""
    n0 = row.shape[0]
    n1 = n0 + truth.shape[0]
    for j in range(n0):
        ring[slot, j] = row[j]
    for j in range(truth.shape[0]):
        ring[slot, n0 + j] = truth[j]
    for j in range(rec_idx.shape[0]):
        ring[slot, n1 + j] = cstate[rec_idx[j]]


class Recorder:
    """Base class: ``start()``, ``commit(row, truth, cstate)`` once per period, ``close()``, then ``rows()``."""

    def __init__(self, columns: list[tuple[str, str]], rec_idx: np.ndarray):
        self.names = [n for n, _ in columns]
        self.units = {n: u for n, u in columns}
        self.rec_idx = np.ascontiguousarray(rec_idx, dtype=np.int64)
        self.n_columns = len(columns)
        self.committed = 0
        self.stop_word = memoryview(bytearray(8)).cast("q")
        # compile (or load) the row kernel now, not on the first period of the run
        scratch = np.empty((1, self.n_columns))
        n_fixed = N_FIXED
        _commit_row(scratch, 0, np.zeros(n_fixed), np.zeros(self.n_columns - n_fixed - len(self.rec_idx)),
                    np.zeros(max(1, int(self.rec_idx.max()) + 1 if len(self.rec_idx) else 1)), self.rec_idx)

    def start(self) -> None:
        """Get ready (idempotent)."""

    def request_stop(self) -> None:
        """Ask the loop for the safe state (what a view's Stop does through the writer process)."""
        self.stop_word[0] = 1

    def commit(self, row: np.ndarray, truth: np.ndarray, cstate: np.ndarray) -> None:  # pragma: no cover
        raise NotImplementedError

    def close(self) -> dict[str, Any]:
        """Finish; returns ``{"rows", "lost", "complete", ...}``. Idempotent."""
        return {"rows": self.committed, "lost": 0, "complete": True}

    def rows(self) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


class MemoryRecorder(Recorder):
    """Rows in an in-process array of ``capacity`` rows (later rows are counted as lost)."""

    def __init__(self, columns, rec_idx, capacity: int):
        super().__init__(columns, rec_idx)
        self.capacity = int(capacity)
        self.table = np.full((self.capacity, self.n_columns), np.nan)
        self.lost = 0

    def commit(self, row, truth, cstate) -> None:
        if self.committed >= self.capacity:
            self.lost += 1
            return
        _commit_row(self.table, self.committed, row, truth, cstate, self.rec_idx)
        self.committed += 1

    def close(self) -> dict[str, Any]:
        return {"rows": self.committed, "lost": self.lost, "complete": True}

    def rows(self) -> np.ndarray:
        return self.table[: self.committed]


class StreamRecorder(Recorder):
    """Ring in shared memory, drained by a separate process into an Arrow IPC stream at ``path``.

    Parameters
    ----------
    columns : list of (name, unit)
        The row layout (:func:`log_columns`).
    rec_idx : ndarray of int
        Controller-state indices of the recorded controller signals.
    path : path
        The stream file (created; an existing file is replaced only with ``overwrite``).
    metadata : dict
        JSON-serialisable run metadata kept in the stream's schema.
    capacity : int
        Ring rows (a power of two is used: ≥ 8 s at 1 kHz between drains is plenty).
    interval : float
        How often the writer drains the ring, s.
    status : dict, optional
        Live status-line settings for the writer process (:class:`pneuservo.rt.status.LiveStatus`).
    feed : dict, optional
        The live feed the writer process sends (``host``, ``port``, ``nonce``, ``decimation``,
        ``hello``: :class:`pneuservo.rt.feed.FeedPublisher`).
    """

    def __init__(self, columns, rec_idx, path, metadata: dict[str, Any], overwrite: bool = False,
                 capacity: int = 1 << 14, interval: float = 0.1, status: dict[str, Any] | None = None,
                 feed: dict[str, Any] | None = None):
        super().__init__(columns, rec_idx)
        self.path = Path(path)
        self.metadata = metadata
        self.overwrite = overwrite
        self.capacity = 1 << max(4, int(math.ceil(math.log2(max(16, capacity)))))
        self._mask = self.capacity - 1
        self.interval = interval
        self.status = status
        self.feed = feed
        self._proc = None
        self._result_r: int | None = None  # read end of the writer's result pipe
        self._stop_view = None
        self._shm = None
        self._closed_info: dict[str, Any] | None = None
        self._leftover = np.empty((0, self.n_columns))

    def start(self, timeout: float = 60.0) -> None:
        if self._proc is not None:
            return
        import subprocess
        import sys
        from multiprocessing import shared_memory

        if self.path.exists() and not self.overwrite:
            from ..files import REPLACE_HINT, OutputExistsError

            raise OutputExistsError(f"{self.path} already exists; {REPLACE_HINT}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        size = drain.HEADER_BYTES + self.capacity * self.n_columns * 8
        self._shm = shared_memory.SharedMemory(create=True, size=size)
        self._header = np.ndarray((drain.HEADER,), dtype=np.int64, buffer=self._shm.buf, offset=0)
        self._header[:] = 0
        self._ring = np.ndarray((self.capacity, self.n_columns), dtype=np.float64, buffer=self._shm.buf,
                                offset=drain.HEADER_BYTES)
        self._stop_view = self._shm.buf[drain.STOP * 8:(drain.STOP + 1) * 8]
        self.stop_word = self._stop_view.cast("q")
        args = {"shm_name": self._shm.name, "capacity": self.capacity, "names": self.names, "units": self.units,
                "path": str(self.path), "metadata": json.dumps(self.metadata, default=_json_default),
                "overwrite": self.overwrite, "parent_pid": os.getpid(), "interval": self.interval, "status": self.status,
                "feed": self.feed}
        # a fresh interpreter started now, before any real-time setting: it inherits no SCHED_FIFO, no pinning,
        # no locks of this process; in its own session a terminal's Ctrl-C reaches only the loop, which handles it
        # a pipe the writer closes with what only it knows (who asked for a stop from the view): drain._send_result
        self._result_r, result_w = os.pipe()
        args["result_fd"] = result_w
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "pneuservo.rt.drain"], stdin=subprocess.PIPE,
                                          start_new_session=True, pass_fds=(result_w,))
        finally:
            os.close(result_w)
        self._proc.stdin.write((json.dumps(args) + "\n").encode())
        self._proc.stdin.close()
        end = time.monotonic() + timeout
        while not self._header[drain.READY]:
            if self._proc.poll() is not None:
                code = self._proc.returncode
                self._release()
                raise RuntimeError(f"the log writer process failed to start (exit code {code}); no run was started")
            if time.monotonic() > end:
                self._proc.kill()
                self._proc.wait()
                self._release()
                raise RuntimeError(f"the log writer process did not start within {timeout:g} s; no run was started")
            time.sleep(0.005)
        self._head = 0

    def commit(self, row, truth, cstate) -> None:
        head = self._head
        _commit_row(self._ring, head & self._mask, row, truth, cstate, self.rec_idx)
        self._head = head + 1
        self._header[drain.HEAD] = head + 1  # after the row: the writer reads rows below HEAD only
        self.committed = head + 1

    def close(self, timeout: float = 30.0) -> dict[str, Any]:
        if self._closed_info is not None:
            return self._closed_info
        if self._proc is None or self._shm is None:
            self._closed_info = {"rows": 0, "lost": 0, "complete": False, "path": str(self.path)}
            return self._closed_info
        import subprocess

        h = self._header
        h[drain.DONE] = 1
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:  # pragma: no cover - a writer stuck on a dead disk
            self._proc.kill()
            self._proc.wait()
        written = int(h[drain.TAIL])
        head = int(h[drain.HEAD])
        if written < head and head - written <= self.capacity:
            # the writer died before draining everything: keep the rest in memory for the result file
            idx = np.arange(written, head) % self.capacity
            self._leftover = self._ring[idx].copy()
        self._closed_info = {"rows": head, "written_to_stream": written, "lost": int(h[drain.LOST]),
                             "complete": bool(h[drain.CLOSED]) and written == head, "path": str(self.path),
                             "batches": int(h[drain.BATCHES]), "max_block_write_s": int(h[drain.MAX_WRITE_NS]) * 1e-9,
                             "writer_exit_code": self._proc.returncode, "stop_requests": self._writer_result()}
        self._release()
        return self._closed_info

    def _writer_result(self) -> list[dict]:
        """The stop requests the writer (now exited) returned through its pipe; [] when it returned none."""
        fd, self._result_r = self._result_r, None
        if fd is None:
            return []
        try:
            chunks = []
            while chunk := os.read(fd, 65536):  # the writer has exited: EOF ends the loop
                chunks.append(chunk)
        finally:
            os.close(fd)
        try:
            got = json.loads(b"".join(chunks) or b"{}")
        except ValueError:
            return []
        requests = got.get("stop_requests") if isinstance(got, dict) else None
        return [r for r in requests if isinstance(r, dict)] if isinstance(requests, list) else []

    def _release(self) -> None:
        if self._result_r is not None:  # a writer that never ran to its end returns nothing
            os.close(self._result_r)
            self._result_r = None
        if self._shm is not None:
            self._header = self._ring = None
            if self._stop_view is not None:  # exported views of the segment must go before it closes
                stopped = self.stop_word[0]
                self.stop_word.release()
                self._stop_view.release()
                self._stop_view = None
                self.stop_word = memoryview(bytearray(8)).cast("q")
                self.stop_word[0] = stopped
            self._shm.close()
            try:
                self._shm.unlink()
            except FileNotFoundError:  # pragma: no cover
                pass
            self._shm = None

    def rows(self) -> np.ndarray:
        """Every row: those in the stream file, then any the writer had not drained."""
        table = np.empty((0, self.n_columns))
        if self.path.exists():
            try:
                names, _, _, table, _ = read_stream_table(self.path)
            except ValueError:
                table = np.empty((0, self.n_columns))
        return np.vstack([table, self._leftover]) if len(self._leftover) else table


def _json_default(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "value"):
        return obj.value
    return repr(obj)
