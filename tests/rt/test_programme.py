"""Valve-command programmes through the runtime (rt/programme.py): the log is the programme, every safety rule holds.

On the sim backend a programme's log is :func:`simulate_programme`'s simulation sample for
sample (the same clamped or free rod); on a (fake) hardware backend the commands written
are the programme's and the last write is 5 V; a limit breach, an unclamped rod or a
missing confirmation stop it.
"""

from __future__ import annotations

import json
import re
import sys
import time

import numpy as np
import pytest

from cli_runner import run_cli
from pneuservo.identify.excitation import simulate_programme
from pneuservo.identify.logs import read_log
from pneuservo.params import ParameterError
from pneuservo.plant import default_rig
from pneuservo.rt.config import BackendName, IoConfig, NidaqmxIo, SafetyConfig, TimingConfig, TimingStrategy
from pneuservo.rt.programme import CLAMP_TOLERANCE
from pneuservo.rt.safety import EXIT_SAFE_STATE, TripReason
from pneuservo.sim.logs import open_log
from pneuservo.sim.programme import Programme, Segment

from . import fakes
from .helpers import check_log, last_session, play_programme_on, udp_io
from .test_vendor import NI_CHANNELS

RIG = default_rig()
PERIOD = RIG.control_period

#: 1.3 s, rod clamped: each valve out of centre alone, then an antiphase chirp
BLOCKED = Programme("blocked_short", "test: rod clamped", True, (
    Segment("hold", 0.1), Segment("hold", 0.25, u1=8.0), Segment("hold", 0.15), Segment("hold", 0.25, u2=1.5),
    Segment("hold", 0.15), Segment("chirp", 0.3, amplitude1=1.2, amplitude2=-1.2, f0=1.0, f1=15.0),
    Segment("hold", 0.1)))
#: 1.4 s, rod free: across the stroke one way and back, a ramp through centre
FREE = Programme("free_short", "test: rod free", False, (
    Segment("hold", 0.1), Segment("hold", 0.4, u1=6.0, u2=4.0), Segment("hold", 0.15),
    Segment("hold", 0.4, u1=4.0, u2=6.0), Segment("ramp", 0.2, u1=4.5, u2=5.5, u1_end=5.5, u2_end=4.5),
    Segment("hold", 0.15)))


def commands(programme):
    return programme.commands(PERIOD)


@pytest.mark.parametrize("programme", [BLOCKED, FREE], ids=["blocked", "free"])
def test_sim_log_is_the_programme_and_its_simulation(programme):
    report = play_programme_on(programme, IoConfig(), install_signals=False)
    assert report.exit_code == 0 and report.outcome.completed and report.outcome.trip is None
    r = report.result
    u1, u2 = commands(programme)
    assert len(r.t) == len(u1)
    assert np.array_equal(r["u1_cmd"], u1) and np.array_equal(r["u2_cmd"], u2)  # the commands written
    # the plant the sim backend played it on is simulate_programme's (the same clamp, start, noise), bit for bit
    simulated = simulate_programme(RIG, programme, seed=0)
    n = len(r.t)
    for name in ("x", "v", "p1", "p2", "z1", "z2", "x_meas", "p1_meas", "p2_meas", "u1", "u2", "p_supply", "f_ext"):
        assert np.array_equal(r[name], simulated[name][:n]), name
    assert r.metadata["rig"]["mechanics"]["blocked"] is programme.blocked
    assert r.metadata["mode"] == "open_loop" and r.metadata["programme"]["name"] == programme.name
    assert "x_d" not in r and "e_x" not in r  # the carrier scenario's reference is not the programme's
    travel = np.ptp(r["x"])
    if programme.blocked:
        assert travel == 0.0
    else:
        assert travel > 0.5 * RIG.cylinder.stroke  # the free rod did cross the stroke: the test tests a free rod


def test_log_files_read_back_by_identify(tmp_path):
    report = play_programme_on(BLOCKED, IoConfig(), dir=tmp_path, install_signals=False)
    assert report.exit_code == 0
    check_log(report)
    path = tmp_path / f"{BLOCKED.name}.parquet"
    loaded = open_log(path)
    u1, u2 = commands(BLOCKED)
    assert np.array_equal(loaded["u1_cmd"], u1) and np.array_equal(loaded["u2_cmd"], u2)
    log = read_log(path, PERIOD, RIG.cylinder.stroke, RIG.supply.pressure)
    assert log.blocked and log.n == len(u1) and log.notes == []  # complete: nothing filled, nothing excluded
    assert np.array_equal(log.u1, loaded["u1"]) and np.array_equal(log.p1, loaded["p1_meas"])
    summary = json.loads((tmp_path / f"{BLOCKED.name}_summary.json").read_text())
    assert summary["completed"] and summary["programme"] == BLOCKED.name and summary["trip"] is None


def test_limit_breach_mid_programme_trips_the_safe_state():
    """A position limit inside the stroke: refused up front; played anyway, the first sample beyond it trips."""
    x_max = 0.035
    io = IoConfig(safety=SafetyConfig(x_max=x_max, post_fault_time=0.02))
    with pytest.raises(ParameterError, match=r"io\.safety\.x_max = 35 mm lies inside the stroke"):
        play_programme_on(FREE, io)
    first = int(np.argmax(simulate_programme(RIG, FREE, seed=0)["x_meas"] > x_max))
    assert first > 0, "the programme never crosses the limit: the test would test nothing"
    report = play_programme_on(FREE, io, check_limits=False, install_signals=False)
    trip = report.outcome.trip
    assert trip.reason is TripReason.POSITION_LIMIT and trip.index == first
    assert report.exit_code == EXIT_SAFE_STATE and "both valves at 5 V" in report.message
    r = report.result
    u1, _ = commands(FREE)
    assert np.array_equal(r["u1_cmd"][:first], u1[:first])
    after = np.arange(len(r.t)) >= first  # every row from the trip on: 5 V, safe
    assert np.all(r["u1_cmd"][after] == 5.0) and np.all(r["u2_cmd"][after] == 5.0) and np.all(r["safe"][after] == 1)
    assert np.any(u1[first:first + 20] != 5.0)  # the programme itself would not have been at 5 V there
    assert report.outcome.samples == first + 1 + 20  # post_fault_time of rows at 5 V, then the end


@pytest.mark.parametrize("safety, words", [
    ({"x_max": 0.09}, r"x_max = 90 mm lies more than 10% of the stroke beyond it"),
    ({"p_max": 500e3}, r"p_max = 500 kPa: the programme 'free_short' fills the chambers to the supply"),
])
def test_limits_that_do_not_suit_a_free_programme_are_refused(safety, words):
    with pytest.raises(ParameterError, match=words):
        play_programme_on(FREE, IoConfig(safety=SafetyConfig(**safety)))


# --------------------------------------------------------------------------- a real rig (fake NI-DAQmx)
def ni_io() -> IoConfig:
    return IoConfig(backend=BackendName.NIDAQMX, channels=NI_CHANNELS, nidaqmx=NidaqmxIo(watchdog_timeout=0.01),
                    timing=TimingConfig(strategy=TimingStrategy.AUTO))


def install(monkeypatch, modules) -> None:
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)


def test_hardware_writes_the_programme_then_5V(monkeypatch):
    n = len(commands(BLOCKED)[0])
    modules, calls = fakes.fake_nidaqmx(fakes.sensor_volts(n + 10))
    install(monkeypatch, modules)
    with pytest.raises(ParameterError, match="--rod-clamped"):
        play_programme_on(BLOCKED, ni_io(), install_signals=False)
    assert calls == []  # refused before anything was opened
    report = play_programme_on(BLOCKED, ni_io(), rod_clamped=True, install_signals=False)
    assert report.exit_code == 0 and report.outcome.completed
    writes = [c[2] for c in calls if c[1] == "write_one_sample"]
    u1, u2 = commands(BLOCKED)
    assert np.array_equal(np.array(writes[1:n + 1]), np.column_stack([u1, u2]))  # 1st: 5 V before the clock
    assert writes[-1] == [5.0, 5.0]  # safe() on the way out
    assert np.array_equal(report.result["u1_cmd"], u1)
    assert report.summary["rod_clamped_confirmed"] is True


def test_hardware_rod_that_moves_is_not_clamped(monkeypatch):
    """The rod of a clamped-rod programme moves 2 mm at sample 200: 5 V at once, the safe state 3 samples on."""
    n = len(commands(BLOCKED)[0])
    volts = fakes.sensor_volts(n + 10)
    moved = 200
    volts[moved:, 0] += 2 * CLAMP_TOLERANCE / (0.0508 / 5.0)
    modules, calls = fakes.fake_nidaqmx(volts)
    install(monkeypatch, modules)
    report = play_programme_on(BLOCKED, ni_io(), rod_clamped=True, install_signals=False)
    trip = report.outcome.trip
    assert trip.reason is TripReason.CONTROLLER_FAULT and moved <= trip.index <= moved + 3
    assert "the rod moved 2.00 mm" in report.message and "clamped" in report.message
    assert report.exit_code == EXIT_SAFE_STATE
    r = report.result
    k = np.round(r.t / PERIOD).astype(int)
    assert np.all(r["u1_cmd"][k >= moved] == 5.0) and np.all(r["u2_cmd"][k >= moved] == 5.0)
    u1, _ = commands(BLOCKED)
    assert np.array_equal(r["u1_cmd"][k < moved], u1[:moved])
    assert [c[2] for c in calls if c[1] == "write_one_sample"][-1] == [5.0, 5.0]


# --------------------------------------------------------------------------- the command line
def write(tmp_path, programme: Programme, name: str | None = None):
    path = tmp_path / f"{name or programme.name}.toml"
    path.write_text(programme.to_toml())
    return path


def io_file(tmp_path, body: str):
    path = tmp_path / "io.toml"
    path.write_text(body)
    return path


def test_cli_blocked_programme_on_a_real_rig_needs_the_clamp_confirmed(tmp_path):
    prog = write(tmp_path, BLOCKED)
    io = io_file(tmp_path, '[io]\nbackend = "comedi"\n')
    out = tmp_path / "out"
    res = run_cli(["run", prog, "--io", io, "--out", out])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "clamped rod" in lines[0] and "--rod-clamped" in lines[0]
    assert not out.exists() or not any(out.iterdir())  # nothing written, nothing played


def test_cli_plays_a_programme_on_the_sim_backend(tmp_path):
    prog = write(tmp_path, BLOCKED)
    io = io_file(tmp_path, '[io]\nbackend = "sim"\n[io.feed]\nenabled = false\n')
    out = tmp_path / "out"
    res = run_cli(["run", prog, "--io", io, "--out", out, "--no-status"])
    assert res.exit_code == 0, res.output
    assert "rod clamped at mid-stroke" in res.stdout
    result = open_log(out / f"{BLOCKED.name}.parquet")
    assert np.array_equal(result["u1_cmd"], commands(BLOCKED)[0])
    # once more: the files exist, the run is refused before it starts
    again = run_cli(["run", prog, "--io", io, "--out", out, "--no-status"])
    assert again.exit_code == 2 and "already exists" in again.stderr


@pytest.mark.parametrize("edit, words", [
    (lambda t: t.replace("duration = 0.25", "duration = -1.0", 1), "segments[1]"),
    (lambda t: t.replace('kind = "hold"', 'kind = "jump"', 1), "'hold', 'ramp', 'chirp'"),
    (lambda t: t.replace('kind = "hold"', 'kind = ["hold"]', 1), "segments[0].kind"),
    (lambda t: t.replace("blocked = true", "blocked = 3"), "blocked = 3"),
    (lambda t: t.replace('name = "blocked_short"', 'name = "../escape"'), "programme name"),
    (lambda t: t.replace('name = "blocked_short"', "name = 42"), "name = 42: expected a string"),
    (lambda t: t.replace('description = "test: rod clamped"', "description = 5"), "description = 5"),
    # a misspelled kind: the file is read as a scenario, which has no kind
    (lambda t: t.replace('kind = "valve_programme"', 'kind = "valve_programm"', 1),
     "kind = 'valve_programm': a valve-command programme file has kind = 'valve_programme'"),
    # a key of another kind would be ignored: a hold with a chirp's amplitude plays a constant command
    (lambda t: t.replace("duration = 0.25\nu1 = 8.0", "duration = 0.25\namplitude1 = 3.0\nu1 = 8.0", 1),
     "segments[1]: 'amplitude1' is not a key of a 'hold' segment"),
    # the file's own total (the first duration line, above [[segments]]) must agree with its segments
    (lambda t: re.sub(r"(?m)^duration = .*$", "duration = nan", t, count=1), "duration = nan s: must be the sum"),
    (lambda t: re.sub(r"(?m)^duration = .*$", "duration = 1.0", t, count=1), "duration = 1.0 s: must be the sum"),
])
def test_cli_bad_programme_file_is_one_line(tmp_path, edit, words):
    prog = tmp_path / "bad.toml"
    prog.write_text(edit(BLOCKED.to_toml()))
    io = io_file(tmp_path, '[io]\nbackend = "sim"\n')
    res = run_cli(["run", prog, "--io", io, "--out", tmp_path / "out"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], lines
    assert "Traceback" not in res.output


def test_cli_programme_too_long_for_the_memory_is_refused_before_it_is_built(tmp_path):
    """100 hold segments of 3600 s each (each in range): 360000 s in all, refused with the length and a
    memory estimate before a single command array is allocated; nothing written."""
    long = Programme("long", "test: too long", False, tuple(Segment("hold", 3600.0) for _ in range(100)))
    prog = write(tmp_path, long)
    io = io_file(tmp_path, '[io]\nbackend = "sim"\n')
    res = run_cli(["run", prog, "--io", io, "--out", tmp_path / "out", "--no-status"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "360000 s in all" in lines[0] and "GB of memory" in lines[0], lines
    assert "at most 36000 s" in lines[0] and "Traceback" not in res.output
    assert not (tmp_path / "out").exists()
    with pytest.raises(ParameterError, match="at most 36000 s"):
        simulate_programme(RIG, long)


def test_programme_beyond_the_memory_available_is_refused(monkeypatch):
    from pneuservo.rt.programme import length_problem
    from pneuservo.sim import guards

    hour = Programme("hour", "", False, (Segment("hold", 3600.0),))
    assert length_problem(hour, PERIOD) is None or "GB" in length_problem(hour, PERIOD)
    monkeypatch.setattr(guards, "available_memory", lambda: 100_000_000)  # a machine with 100 MB free
    problem = length_problem(hour, PERIOD)
    assert problem is not None and "programme 'hour'" in problem and "GB available" in problem


def test_programme_length_is_counted_as_the_commands_are_built():
    from pneuservo.rt.programme import programme_samples

    for programme in (BLOCKED, FREE, Programme("tiny", "", False, (Segment("hold", 1e-9), Segment("hold", 0.0104)))):
        assert programme_samples(programme, PERIOD) == len(commands(programme)[0])


def test_cli_flags_that_do_not_apply(tmp_path):
    prog = write(tmp_path, FREE)
    io = io_file(tmp_path, '[io]\nbackend = "sim"\n')
    res = run_cli(["run", prog, "--io", io, "--out", tmp_path / "out", "--rod-clamped"])
    assert res.exit_code == 2 and "free-rod programme" in res.stderr
    res = run_cli(["run", prog, "--io", io, "--out", tmp_path / "out", "--set", "seed=3"])
    assert res.exit_code == 2 and "--set" in res.stderr


# --------------------------------------------------------------------------- hardware in the loop
def session_after(log_dir, before: int) -> dict:
    """The server's summary of the session after the first ``before`` (written once the client said BYE)."""
    deadline = time.monotonic() + 30.0
    while len(list(log_dir.glob("session-*.json"))) <= before and time.monotonic() < deadline:
        time.sleep(0.01)
    return last_session(log_dir)


def test_udp_hil_plays_the_programme_and_trips_on_a_sensor_fault(lockstep_server, tmp_path):
    port, log_dir = lockstep_server
    before = len(list(log_dir.glob("session-*.json")))
    report = play_programme_on(FREE, udp_io(port), install_signals=False)
    assert report.exit_code == 0 and report.outcome.completed
    u1, u2 = commands(FREE)
    r = report.result
    assert np.array_equal(r["u1_cmd"], u1) and np.array_equal(r["u2_cmd"], u2)
    assert np.ptp(r["x"]) > 0.5 * RIG.cylinder.stroke  # the server's rod is free
    assert np.allclose(r["u1"], u1, atol=5e-3)  # what the plant applied (12-bit DAC), reported a period later
    server = session_after(log_dir, before)
    assert server["scenario"] == FREE.name
    assert server["valves_held_at_5V"] and np.allclose(server["last_applied"], 5.0, atol=5e-3)  # 5 V at the end
    # a sensor fault mid-programme (p1 reads 2 MPa at sample 500): safe state in that period
    fault_at = 500
    io = udp_io(port, faults=(f"out_of_range@{fault_at}:0",))
    report = play_programme_on(BLOCKED, io, install_signals=False)
    trip = report.outcome.trip
    assert trip.reason is TripReason.PRESSURE_LIMIT and trip.index == fault_at
    assert report.exit_code == EXIT_SAFE_STATE
    server = session_after(log_dir, before + 1)
    assert server["scenario"] == BLOCKED.name
    # the server injected it, then got a 5 V command and held 5 V (the programme's own 5 V holds make its
    # first_safe_command_index 0: not a measure here)
    assert server["faults_applied"].get("out_of_range", 0) >= 1 and server["fault_to_safe_s"] is not None
    assert server["valves_held_at_5V"] and np.allclose(server["last_applied"], 5.0, atol=5e-3)
    r = report.result
    k = np.round(r.t / PERIOD).astype(int)
    assert np.all(r["u1_cmd"][k >= fault_at] == 5.0) and np.array_equal(r["u1_cmd"][k < fault_at],
                                                                      commands(BLOCKED)[0][:fault_at])
