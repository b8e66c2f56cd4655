"""The sim backend through the runtime reproduces the simulated run of the same plan bit for bit; its log reads like a
simulated result."""

from __future__ import annotations

import numpy as np
import pytest

from pneuservo.rt.config import IoConfig, SafetyConfig
from pneuservo.rt.session import RunOutput, learning_first, play
from pneuservo.runs import run
from pneuservo.sim.logs import open_log
from pneuservo.sim.metrics import scenario_metrics
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario

from .helpers import check_log, play_scenario, short_learning, short_position


def assert_same_signals(simulated, logged) -> None:
    """Every signal of the simulated result, equal bit for bit in the runtime's result."""
    assert np.array_equal(simulated.t, logged.t)
    for name in simulated.names:
        assert np.array_equal(simulated[name], logged[name], equal_nan=True), name
        assert simulated.units[name] == logged.units[name], name


def test_free_running_sim_equals_the_simulated_run(tmp_path):
    sc = short_position()
    simulated = run(prepare(sc))
    report = play(prepare(sc, io=IoConfig()), RunOutput(dir=tmp_path))
    assert report.exit_code == 0 and report.outcome.completed and report.outcome.trip is None
    assert_same_signals(simulated, report.result)
    # the files say the same: the Parquet result and the metrics computed from it
    loaded = open_log(tmp_path / f"{sc.name}.parquet")
    assert_same_signals(simulated, loaded)
    assert scenario_metrics(loaded, sc)["rms_error"] == scenario_metrics(simulated, sc)["rms_error"]
    assert loaded.metadata["scenario"] == simulated.metadata["scenario"]
    assert loaded.metadata["rt"]["backend"]["backend"] == "sim"
    check_log(report)


def test_force_scenario_equals_the_simulated_run():
    sc = builtin_scenario("force_sine_1hz").replace(duration=0.6, metrics_start=0.3, calibration=Calibration.NONE)
    simulated = run(prepare(sc))
    report = play(prepare(sc, io=IoConfig()))
    assert report.exit_code == 0
    assert_same_signals(simulated, report.result)


def test_learning_through_the_runtime_gives_the_simulated_calibration():
    """A simulated run with calibration = 'learn' learns on the scenario's rig first; the runtime does the same
    (learning_first), and its RESET names that scenario for a HIL server."""
    from pneuservo.sim.plan import prepare_learning
    from pneuservo.sim.run import build_rig

    learn = short_learning(2.0, (2.0, 3.0))
    sc = short_position()
    expected = run(prepare_learning(build_rig(sc), learn)).final.calibration
    plan = learning_first(prepare(sc, io=IoConfig()), learn)
    assert plan.description["rig_scenario"]["name"] == sc.name
    report = play(plan)
    assert report.exit_code == 0
    assert report.calibration.valve1 == expected.valve1 and report.calibration.valve2 == expected.valve2


def test_limit_breach_trips_in_the_same_period(tmp_path):
    """A position limit inside the stroke the reference sweeps: safe state at the first sample beyond it."""
    sc = short_position(1.0)
    x_max = 0.035
    simulated = run(prepare(sc))
    first = int(np.argmax(simulated["x_meas"] > x_max))
    assert first > 0, "the scenario never crosses the limit: the test would test nothing"
    io = IoConfig(safety=SafetyConfig(x_max=x_max, post_fault_time=0.02))
    report = play(prepare(sc, io=io), RunOutput(dir=tmp_path))
    trip = report.outcome.trip
    assert trip.reason.name == "POSITION_LIMIT" and trip.index == first
    assert report.exit_code == 3
    assert "position" in report.message and "outside the limits" in report.message
    check_log(report, safe_after=first)
    # before the trip the run is the simulated run, sample for sample
    n = first
    assert np.array_equal(report.result["x"][:n], simulated["x"][:n])
    # 20 ms of rows after the trip, all at 5 V (post_fault_time)
    assert report.outcome.samples == first + 1 + 20


@pytest.mark.parametrize("realtime", [False, True])
def test_paced_sim_catches_up_after_a_stall(realtime):
    """Paced: a deadline the loop missed is a period the plant still lives through (command held)."""
    from pneuservo.rt.backends.sim import SimBackend
    from pneuservo.rt.config import SimIo
    from pneuservo.rt.io import RunContext
    from pneuservo.sim.instance import instantiate

    setup = instantiate(prepare(short_position(0.6)))
    backend = SimBackend(IoConfig(sim=SimIo(realtime=realtime)), RunContext(setup))
    backend.open()
    backend.start(setup.rig.control_period)
    s = backend.read(0)
    backend.write(6.0, 4.0)
    s = backend.read(5)  # the loop skipped deadlines 1-4
    assert s.index == (5 if realtime else 1)
    assert backend.catch_up_periods == (4 if realtime else 0)
    assert s.t == s.index * setup.rig.control_period


def test_a_log_writer_that_cannot_write_stops_the_run_at_5V(monkeypatch):
    # the writer process sets STOP_WRITE_FAILED when its file cannot take more rows (a full
    # disk): the loop must not go on controlling the rig unlogged
    from pneuservo.rt.drain import STOP_WRITE_FAILED
    from pneuservo.rt.recorder import MemoryRecorder

    commit = MemoryRecorder.commit

    def failing_after_200(self, row, truth, cstate):
        commit(self, row, truth, cstate)
        if self.committed == 200:
            self.stop_word[0] = STOP_WRITE_FAILED  # what the writer does on ENOSPC

    monkeypatch.setattr(MemoryRecorder, "commit", failing_after_200)
    report = play_scenario(short_position(1.0), IoConfig(safety=SafetyConfig(post_fault_time=0.01)), install_signals=False)
    trip = report.outcome.trip
    assert trip.reason.name == "EXCEPTION" and "could not write the log" in report.message
    assert report.exit_code == 1 and 200 <= trip.index <= 202
    assert np.all(report.result["u1_cmd"][trip.index:] == 5.0) and np.all(report.result["u2_cmd"][trip.index:] == 5.0)
