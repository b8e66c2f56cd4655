"""Helpers of the runtime tests: short scenarios, a HIL plant server in another process, log checks."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from pneuservo.rt.config import BackendName, IoConfig, SafetyConfig, TimingConfig, TimingStrategy, UdpIo
from pneuservo.sim.scenario import Calibration, builtin_scenario


def short_position(duration: float = 1.0):
    """The paper's 1 Hz adaptive position run, cut short, with the controller's initial deadband."""
    return builtin_scenario("position_adaptive").replace(duration=duration, metrics_start=duration / 2,
                                                         calibration=Calibration.NONE)


def short_learning(periods: float, frequencies: tuple[float, ...] | None = None):
    """The built-in deadband-learning scenario with ``periods`` periods per segment (and other frequencies)."""
    learn = builtin_scenario("deadband_learning")
    ref = dataclasses.replace(learn.reference, lengths=(float(periods),),
                              frequencies=frequencies or learn.reference.frequencies)
    return learn.replace(reference=ref, duration=ref.segments()[-1].end, metrics_start=0.0)


def play_scenario(sc, io: IoConfig, calibration=None, **out):
    """``sc`` exactly as written (nothing moved) on the rig of ``io`` through the runtime, with ``calibration``;
    ``out``: the :class:`~pneuservo.rt.session.RunOutput` fields."""
    from pneuservo.rt.session import RunOutput, play
    from pneuservo.sim.plan import prepare

    plan = prepare(sc, rig=io.rig or None, calibration=calibration, io=io, rig_defaults=False)
    return play(plan, RunOutput(**out))


def play_learning(io: IoConfig, learn=None, rig_scenario=None, **out):
    """The deadband-learning ``learn`` (default: the built-in one) through the runtime on the rig of ``io``, or on
    ``rig_scenario``'s rig built on it (:func:`pneuservo.rt.session.learning_first`)."""
    from pneuservo.rt.session import RunOutput, learning_first, play
    from pneuservo.sim.plan import prepare, prepare_learning

    if rig_scenario is not None:
        plan = learning_first(prepare(rig_scenario, rig=io.rig or None, io=io, rig_defaults=False), learn)
    else:
        plan = prepare_learning(io.rig or None, learn).replace(io=io)
    return play(plan, RunOutput(**out))


def play_programme_on(programme, io: IoConfig, seed: int = 0, **out):
    """The valve-command ``programme`` open loop on the rig of ``io`` through the runtime (sensor-noise ``seed``)."""
    from pneuservo.rt.session import RunOutput, play
    from pneuservo.sim.plan import prepare_programme

    return play(prepare_programme(programme, io.rig or None, seed=seed).replace(io=io), RunOutput(**out))


def pneuservo(args: list[str]) -> int:
    """``pneuservo ARGS`` in this process (:func:`pneuservo.cli.main`); its exit code. What it prints goes to this
    process's stdout and stderr (pytest's ``capsys`` reads it)."""
    from pneuservo.cli import main

    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return 0


def start_server(*args: str, log_dir: Path | None = None) -> tuple[subprocess.Popen, int]:
    """``python -m pneuservo hil serve --port 0 ARGS`` in another process; returns it and its port."""
    extra = ["--log-dir", str(log_dir)] if log_dir is not None else []
    proc = subprocess.Popen([sys.executable, "-m", "pneuservo", "hil", "serve", "--port", "0", *args, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "udp://" not in line:
        proc.kill()
        raise RuntimeError(f"HIL server did not start: {line!r} {proc.stderr.read()}")
    return proc, int(line.split("udp://", 1)[1].split()[0].rsplit(":", 1)[1])


def stop_server(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for stream in (proc.stdout, proc.stderr):
        if stream:
            stream.close()


def udp_io(port: int, faults: tuple[str, ...] = (), timeout: float = 0.05, **safety) -> IoConfig:
    """A udp-backend configuration, as fast as the server answers (no pacing: the tests are about logic)."""
    return IoConfig(backend=BackendName.UDP, udp=UdpIo(port=port, timeout=timeout, faults=faults),
                    timing=TimingConfig(strategy=TimingStrategy.FREE), safety=SafetyConfig(**safety))


def last_session(log_dir: Path) -> dict:
    """The JSON summary of the server's most recent session."""
    files = sorted(log_dir.glob("session-*.json"), key=lambda p: p.stat().st_mtime)
    assert files, "the server wrote no session summary"
    return json.loads(files[-1].read_text())


def check_log(report, safe_after: int | None = None) -> None:
    """The run's files are complete and readable, and every row from ``safe_after`` on commands 5 V."""
    from pneuservo.sim.logs import open_log, read_stream_table

    paths = {p.suffix: p for p in report.files}
    result = open_log(paths[".parquet"])
    names, units, meta, table, complete = read_stream_table(paths[".arrows"])
    assert complete
    assert len(result.t) == table.shape[0] == report.outcome.samples
    assert units["x_meas"] == "m" and result.units["p1"] == "Pa"
    assert result.metadata["rt"]["trip"] == (report.outcome.trip.to_dict() if report.outcome.trip else None)
    if safe_after is not None:
        k = np.round(result.t / result.metadata["rt"]["period"])
        after = k >= safe_after
        assert after.any(), "no row after the trip: the log does not show the valves at 5 V"
        assert np.all(result["u1_cmd"][after] == 5.0) and np.all(result["u2_cmd"][after] == 5.0)
        assert np.all(result["safe"][after] == 1.0)
