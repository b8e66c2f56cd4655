"""The real-time benchmark's figures have the shape of pneuservo.bench.Measurement (no timing is asserted)."""

from __future__ import annotations

import dataclasses
import math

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
