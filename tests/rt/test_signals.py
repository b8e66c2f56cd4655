"""SIGINT and SIGTERM to a run in another process: safe state, a clear message, the signal's exit code, a full log.

Two runs start together in one fixture (separate processes, so they need not wait for one
another): one gets SIGINT; the other gets SIGTERM and, during the 5 s of logging at 5 V that
follows it, a second signal (SIGINT), which must stop it at once.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pneuservo.sim.logs import open_log, read_stream_table

IO = """
[io]
backend = "sim"
[io.sim]
realtime = true
[io.safety]
post_fault_time = {post_fault}
max_consecutive_misses = 1000
max_miss_fraction = 1.0
"""


def launch(folder: Path, post_fault: float) -> subprocess.Popen:
    folder.mkdir(parents=True)
    io = folder / "io.toml"
    io.write_text(IO.format(post_fault=post_fault))
    return subprocess.Popen([sys.executable, "-m", "pneuservo", "run", "position_adaptive", "--io", str(io),
                             "--out", str(folder / "out"), "--no-status", "--set", "duration=30",
                             "--set", "calibration=none"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def running(folder: Path, proc: subprocess.Popen) -> bool:
    """True once the loop runs (rows are in the stream); raises if the process ended first."""
    stream = folder / "out" / "position_adaptive.arrows"
    if proc.poll() is not None:
        raise AssertionError(f"the run ended before it was signalled: {proc.communicate()}")
    try:
        return stream.exists() and read_stream_table(stream)[3].shape[0] >= 100
    except ValueError:  # the writer has not finished the schema yet
        return False


@pytest.fixture(scope="module")
def signalled(tmp_path_factory):
    """``{case: (returncode, stderr, out folder)}`` of the two runs stopped by signals."""
    root = tmp_path_factory.mktemp("signals")
    cases = {"SIGINT": (signal.SIGINT,), "SIGTERM": (signal.SIGTERM, signal.SIGINT)}
    procs = {name: launch(root / name, 5.0 if name == "SIGTERM" else 0.05) for name in cases}
    pending = dict(procs)
    deadline = time.monotonic() + 90
    try:
        while pending and time.monotonic() < deadline:
            for name in list(pending):
                if running(root / name, pending[name]):
                    for i, sig in enumerate(cases[name]):
                        if i:
                            time.sleep(0.3)  # the first signal's post-fault logging (5 s) is under way
                        pending[name].send_signal(sig)
                    del pending[name]
            time.sleep(0.05)
        assert not pending, f"runs that never started: {list(pending)}"
        results = {}
        for name, proc in procs.items():
            _, stderr = proc.communicate(timeout=90)
            results[name] = (proc.returncode, stderr, root / name / "out")
        return results
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def logged(out: Path):
    result = open_log(out / "position_adaptive.parquet")
    names, units, meta, table, complete = read_stream_table(out / "position_adaptive.arrows")
    assert complete and table.shape[0] == len(result.t)
    trip = result.metadata["rt"]["trip"]
    after = np.round(result.t / 1e-3) >= trip["index"]
    return result, trip, after


def test_sigint_sends_the_rig_to_5V_and_keeps_the_log(signalled):
    rc, stderr, out = signalled["SIGINT"]
    assert rc == 130, stderr
    assert "SIGINT received" in stderr and "both valves at 5 V" in stderr
    result, trip, after = logged(out)
    assert trip["reason"] == "sigint"
    # the trip period and the 50 ms after it (post_fault_time) all command 5 V
    assert after.sum() == 51
    assert np.all(result["u1_cmd"][after] == 5.0) and np.all(result["u2_cmd"][after] == 5.0)
    assert np.all(result["safe"][~after] == 0.0)
    assert result.t[-1] < 29.0  # stopped long before the end of the 30 s run


def test_sigterm_then_a_second_signal_stops_at_once(signalled):
    rc, stderr, out = signalled["SIGTERM"]
    assert rc == 143, stderr  # the first signal decides the exit code
    assert "SIGTERM received" in stderr and "second signal: stopped at once" in stderr
    result, trip, after = logged(out)
    assert trip["reason"] == "sigterm"
    assert 0 < after.sum() < 5000  # it did not wait for the 5 s of post-fault logging
    assert np.all(result["u1_cmd"][after] == 5.0) and np.all(result["u2_cmd"][after] == 5.0)


def test_sigint_while_waiting_for_a_hil_server_stops_at_once(tmp_path):
    # before the loop runs there is nothing to wind down: the client stops waiting for its
    # server (up to connect_timeout) at the first Ctrl-C, with SIGINT's exit code
    import socket

    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # bound, never answers
    silent.bind(("127.0.0.1", 0))
    try:
        io = tmp_path / "io.toml"
        io.write_text(f'[io]\nbackend = "udp"\n[io.udp]\nhost = "127.0.0.1"\nport = {silent.getsockname()[1]}\n'
                      'mode = "lockstep"\nconnect_timeout = 60\n')
        proc = subprocess.Popen([sys.executable, "-m", "pneuservo", "run", "position_adaptive", "--io", str(io),
                                 "--out", str(tmp_path / "out"), "--no-status", "--set", "calibration=none"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        silent.settimeout(60)
        silent.recv(4096)  # the client's first RESET: it waits for an answer now
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, (out, err)
        assert time.monotonic() - sent < 10  # not the 60 s connect_timeout
        assert "Traceback" not in err
    finally:
        silent.close()
