"""Deadlines, skipped periods and the safe-state rules, driven by an injected clock (no real time involved)."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from pneuservo.control import ApcState
from pneuservo.rt.backends.sim import SimBackend
from pneuservo.rt.config import IoConfig, SafetyConfig, SimIo, TimingConfig, TimingStrategy
from pneuservo.rt.drain import STOP_WRITE_FAILED
from pneuservo.rt.io import RunContext, StatusFlag
from pneuservo.rt.loop import Runtime
from pneuservo.rt.recorder import MemoryRecorder, log_columns
from pneuservo.rt.safety import SafetyMonitor, TripReason
from pneuservo.rt.timing import DeviceSchedule, FakeClock, SleepSpinPacer, make_pacer
from pneuservo.sim.instance import instantiate
from pneuservo.sim.plan import prepare

from .helpers import short_position

T_NS = 1_000_000


class StallingSim(SimBackend):
    """The paced sim backend whose read at chosen deadlines takes ``stalls[k]`` ns of the fake clock."""

    def __init__(self, config, context, clock: FakeClock, stalls: dict[int, int]):
        super().__init__(config, context)
        self.clock = clock
        self.stalls = stalls
        self.read_at: list[int] = []

    def read(self, k):
        self.read_at.append(k)
        if k in self.stalls:
            self.clock.advance(self.stalls[k])
        return super().read(k)


def run_with_stalls(stalls: dict[int, int], duration: float = 0.6, **safety):
    clock = FakeClock()
    io = IoConfig(sim=SimIo(realtime=True), safety=SafetyConfig(**safety),
                  timing=TimingConfig(strategy=TimingStrategy.SLEEP_SPIN))
    setup = instantiate(prepare(short_position(duration)))
    backend = StallingSim(io, RunContext(setup), clock, stalls)
    ctrl = setup.controller
    rec = MemoryRecorder(log_columns(ctrl.record), ctrl.record_index, 2000)
    pacer = make_pacer("sleep_spin", 1e-3, clock, io.timing.late_limit, io.timing.spin)
    rt = Runtime(backend, ctrl.obj.step_array, ctrl.state, setup.arrays.ref, 1e-3, io.safety, io.timing, pacer, rec,
                 clock, install_signals=False)
    out = rt.run()
    table = rec.rows()
    return out, table, rec.names, backend, ctrl


def test_pacer_skips_missed_deadlines_without_catching_up():
    clock = FakeClock(start_ns=0, tick_ns=100)
    pacer = SleepSpinPacer(T_NS, clock, late_limit=0.5, spin_ns=200_000)
    pacer.start(T_NS)
    assert pacer.wait(1) == 1 and pacer.missed == 0
    assert 0 <= pacer.late_ns < 1_000  # woke on time: a few clock reads after the deadline
    clock.advance(int(2.7 * T_NS))  # the period overran by most of three periods
    k = pacer.wait(2)
    assert k == 4 and pacer.missed == 2  # deadlines 2 and 3 are past: the next one ahead is waited for
    assert clock.t >= pacer.deadline(4)
    clock.advance(int(0.3 * T_NS))  # late, but within late_limit: this deadline is still served
    assert pacer.wait(5) == 5 and pacer.missed == 0


def test_a_stall_skips_periods_and_the_controller_gets_the_sample_time():
    stall = int(2.7 * T_NS)
    out, table, names, backend, ctrl = run_with_stalls({100: stall})
    col = {n: j for j, n in enumerate(names)}
    k = table[:, col["k"]].astype(int)
    assert out.trip is None and out.completed
    # deadline 101 came 1.7 periods late, 102 0.7 (more than late_limit = 0.5): both skipped, 103 served
    assert out.misses == 2
    assert 101 not in k and 102 not in k and 103 in k
    assert backend.read_at[100:102] == [100, 103]  # no catch-up: the next read is for the next deadline ahead
    # the paced plant lived through the skipped periods; the controller was handed t = k·T of the sample read
    assert backend.catch_up_periods == 2
    assert ctrl.state[ApcState.T_LAST] == k[-1] * 1e-3
    assert np.all(np.diff(k) >= 1)


def test_three_consecutive_misses_trip():
    out, table, names, backend, _ = run_with_stalls({200: int(3.7 * T_NS)}, post_fault_time=0.005)
    trip = out.trip
    assert trip.reason is TripReason.CONSECUTIVE_MISSES
    assert "3 periods missed in a row" in trip.message
    col = {n: j for j, n in enumerate(names)}
    k = table[:, col["k"]].astype(int)
    tripped = k >= trip.index
    # the period that found the misses wrote 5 V, and so did every one after it
    assert tripped.any() and np.all(table[tripped, col["u1_cmd"]] == 5.0)
    assert np.all(table[~tripped, col["safe"]] == 0.0)
    assert out.exit_code == 3


def test_two_consecutive_misses_do_not_trip():
    out, *_ = run_with_stalls({200: int(2.7 * T_NS)})
    assert out.trip is None and out.misses == 2


def test_more_than_one_percent_missed_in_a_second_trips():
    # one missed period every 60: 1.7 % of any 1 s window, never two in a row
    stalls = {k: int(1.7 * T_NS) for k in range(30, 2000, 60)}
    out, *_ = run_with_stalls(stalls, duration=1.5)
    assert out.trip.reason is TripReason.MISS_RATE
    assert out.trip.message.startswith("11 periods missed within 1 s")


def test_safety_monitor_rules():
    mon = SafetyMonitor(SafetyConfig(), 1e-3)
    assert not mon.measurement(0, 0.02, 3e5, 3e5)
    assert mon.measurement(1, math.nan, 3e5, 3e5) and mon.trip.reason is TripReason.SENSOR_INVALID
    mon.reset()
    assert mon.measurement(2, 0.02, 3e5, 7e5) and mon.trip.reason is TripReason.PRESSURE_LIMIT
    assert "p2 = 700.0 kPa" in mon.trip.message
    first = mon.trip
    mon.measurement(3, 0.2, 3e5, 3e5)
    assert mon.trip is first  # latched: the first reason stays
    mon.reset()
    assert not mon.controller_fault(4, True, 1.0) and not mon.controller_fault(5, True, 1.0)
    assert mon.controller_fault(6, True, 1.0) and mon.trip.reason is TripReason.CONTROLLER_FAULT
    mon.reset()
    assert not mon.link_faults(7, 2, "dup") and mon.link_faults(8, 1, "dup")
    assert mon.trip.reason is TripReason.LINK_FAULT


@pytest.mark.parametrize(("status", "reason"), [
    (StatusFlag.PLANT_WATCHDOG, TripReason.PLANT_WATCHDOG),
    (StatusFlag.PLANT_FAULT, TripReason.BACKEND_ERROR),
    (StatusFlag.PLANT_STOPPED, TripReason.OPERATOR_STOP),
    (StatusFlag.PLANT_WATCHDOG | StatusFlag.PLANT_STOPPED, TripReason.PLANT_WATCHDOG),
])
def test_a_plant_status_flag_trips_with_its_reason(status, reason):
    mon = SafetyMonitor(SafetyConfig(), 1e-3)
    mon.check_sample(5, 0.02, 3e5, 3e5, StatusFlag.OK, 0, None)
    mon.check_sample(6, 0.02, 3e5, 3e5, StatusFlag.PLANT_END | StatusFlag.RETRANSMITTED, 0, None)
    assert mon.trip is None
    mon.check_sample(7, 0.02, 3e5, 3e5, status, 0, None)
    assert mon.trip.reason is reason and mon.trip.index == 7


def test_the_sample_checks_come_in_order_and_count_discarded_packets():
    class Link:
        last_anomaly = "duplicate of sample 3"

    mon = SafetyMonitor(SafetyConfig(link_fault_limit=3), 1e-3)
    mon.check_sample(1, 0.02, 3e5, 3e5, 0, 2, Link())
    assert mon.trip is None and mon.discarded == 2
    mon.check_sample(2, 0.2, 3e5, 3e5, StatusFlag.PLANT_WATCHDOG, 1, Link())  # limits first, then link, then status
    assert mon.trip.reason is TripReason.POSITION_LIMIT and mon.discarded == 3 and mon.total_link_faults == 3
    mon.read_timed_out(3, 4, "no answer", Link())  # after the trip: counted, not a link fault any more
    assert mon.discarded == 7 and mon.total_link_faults == 3 and mon.total_misses == 1


@pytest.mark.parametrize(("signum", "word", "reason"), [
    (signal.SIGINT, 0, TripReason.SIGINT), (signal.SIGTERM, 1, TripReason.SIGTERM),
    (0, 1, TripReason.OPERATOR_STOP), (0, STOP_WRITE_FAILED, TripReason.EXCEPTION),
])
def test_stop_requests_trip_with_their_reason(signum, word, reason):
    mon = SafetyMonitor(SafetyConfig(), 1e-3)
    mon.check_requests(4, signum, word)
    assert mon.trip.reason is reason and mon.trip.index == 4


def test_device_schedule_lateness_is_against_the_earliest_sample():
    sched = DeviceSchedule(T_NS)
    assert sched.lateness(0, 5 * T_NS) == 0.0
    assert sched.lateness(1, 6 * T_NS + 300_000) == pytest.approx(300e-6)
    assert sched.lateness(2, 6 * T_NS + 900_000) == 0.0  # earlier than every sample before: the new origin
    assert sched.lateness(3, 8 * T_NS) == pytest.approx(100e-6)


def test_link_faults_outside_the_window_do_not_add_up():
    mon = SafetyMonitor(SafetyConfig(link_fault_limit=3, miss_window=0.1), 1e-3)
    for k in range(0, 1000, 60):  # two per 100-period window at most
        assert not mon.link_faults(k, 1, "dup")
    assert mon.trip is None


def test_held_controller_fault_trips():
    """A reference the controller rejects (NaN) raises its fault flag: held for 3 samples, the rig goes safe."""
    clock = FakeClock()
    io = IoConfig(timing=TimingConfig(strategy=TimingStrategy.FREE), safety=SafetyConfig(post_fault_time=0.0))
    setup = instantiate(prepare(short_position(0.6)))
    setup.arrays.ref[300:, :] = np.nan
    ctrl = setup.controller
    rec = MemoryRecorder(log_columns(ctrl.record), ctrl.record_index, 2000)
    rt = Runtime(SimBackend(io, RunContext(setup)), ctrl.obj.step_array, ctrl.state, setup.arrays.ref, 1e-3,
                 io.safety, io.timing, make_pacer("free", 1e-3, clock), rec, clock, int(ApcState.FAULT),
                 int(ApcState.FAULT_CODE), install_signals=False)
    out = rt.run()
    assert out.trip.reason is TripReason.CONTROLLER_FAULT and out.trip.index == 302
    assert "held for 3 samples" in out.message


@pytest.mark.parametrize("bad", [{"x_min": 0.1, "x_max": 0.0}, {"p_min": 7e5}])
def test_limits_must_be_ordered(bad):
    from pneuservo.params import ParameterError

    with pytest.raises(ParameterError, match="must be below"):
        SafetyConfig(**bad)


def test_realtime_settings_are_reported_and_undone():
    import gc
    import os

    from pneuservo.rt.realtime import RealtimeSettings

    before = (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled())
    rts = RealtimeSettings()
    # (mlockall is left out: locking every page of a test process takes seconds; see the next test)
    results = rts.apply(TimingConfig(realtime=True, cpu=0, priority=10, lock_memory=False))
    assert {r.name for r in results} == {"cpu affinity", "timer slack", "gc frozen", "SCHED_FIFO"}
    for r in results:
        assert r.line().startswith(f"{r.name}: ") and ("applied" in r.line())
    if all(r.applied for r in results):  # root here: check they really took effect
        assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getaffinity(0) == {0} and not gc.isenabled()
    rts.restore()
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled()) == before


def test_a_setting_that_is_not_permitted_says_why(monkeypatch):
    import os

    from pneuservo.rt.realtime import RealtimeSettings

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    class NoLocking:  # libc whose mlockall fails with ENOMEM (the memlock limit)
        def mlockall(self, flags):
            return -1

    import pneuservo.rt.realtime as rtmod

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(rtmod, "_libc", lambda: NoLocking())
    monkeypatch.setattr(rtmod.ctypes, "get_errno", lambda: 12)
    rts = RealtimeSettings()
    results = {r.name: r for r in rts.apply(TimingConfig(realtime=True, timer_slack=1e-9, freeze_gc=False))}
    rts.restore()
    fifo, lock = results["SCHED_FIFO"], results["mlockall"]
    assert not fifo.applied and "CAP_SYS_NICE" in fifo.detail and "NOT applied" in fifo.line()
    assert not lock.applied and "memlock limit" in lock.detail
