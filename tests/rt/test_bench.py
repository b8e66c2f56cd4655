"""The real-time benchmark's figures have the shape of pneuservo.bench.Measurement (no timing is asserted)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from pneuservo.bench import Measurement
from pneuservo.bench.realtime import _machine, bench_logger, bench_overhead
from pneuservo.bench.report import target_of


def test_figures_are_measurements_with_machine_and_load():
    machine = _machine()
    figures = bench_overhead(300, machine) + bench_logger(2000, machine)
    assert [f["name"] for f in figures] == ["rt_loop_overhead", "rt_fault_to_safe_in_process", "rt_logger_rows_per_s"]
    for f in figures:
        m = Measurement(**f)  # the bench report takes them as they are
        assert math.isfinite(m.value) and m.value > 0
        assert {"machine", "load_before", "load_after"} <= set(f["details"])
        assert f["details"]["machine"]["kernel"] and "preempt_rt" in f["details"]["machine"]
        target = target_of(m.name)
        assert (m.target, m.direction) == ((None, "") if target is None else (target[0], target[2]))
    assert {f.name for f in dataclasses.fields(Measurement)} == set(figures[0])
    # the fault benchmark really went through a trip: the period's command was 5 V
    assert figures[1]["details"]["trip"]["reason"] == "sensor_invalid"
    assert figures[1]["details"]["u_after"] == [5.0, 5.0]


class _SlowStart:
    """A backend whose first measurement comes after ``late`` timed-out reads (a server still starting)."""

    def __init__(self, late: int):
        self.late, self.reads = late, 0

    def read(self, k):
        from pneuservo.rt.io import SampleMissed

        self.reads += 1
        if self.reads <= self.late:
            raise SampleMissed("no answer to command -1 within 10 ms", 0)
        return object()


def test_the_hil_bench_waits_for_a_slow_servers_first_measurement_and_says_when_none_comes(monkeypatch):
    from pneuservo.bench import realtime
    from pneuservo.rt.io import BackendError

    backend = _SlowStart(3)
    assert realtime._first_sample(backend) == 3 and backend.reads == 4  # the fourth read had it
    monkeypatch.setattr(realtime, "FIRST_SAMPLE_WAIT", 0.05)
    with pytest.raises(BackendError, match=r"no first measurement within 0.05 s \(\d+ reads timed out"):
        realtime._first_sample(_SlowStart(10**9))
