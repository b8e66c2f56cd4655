"""The FMU paths' benchmark (bench/fmi.py) measures each of its four periods (no timing is asserted)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("fmpy", reason="the FMI tests need fmpy (pip install 'pneuservo[fmi]')")
pytest.importorskip("pythonfmu", reason="the FMI tests need pythonfmu (pip install 'pneuservo[fmi]')")


def test_bench_fmi_gives_a_finite_cost_per_period_for_every_path():
    from pneuservo.bench.fmi import bench_fmi
    from pneuservo.bench.report import Measurement

    figures = bench_fmi(quick=True)
    assert [f["name"] for f in figures] == ["fmi_controller_period", "fmi_rig_period", "fmi_cosim_period",
                                            "fmi_backend_period"]
    for f in figures:
        m = Measurement(**f)  # the fields bench's report takes
        assert m.unit == "µs" and math.isfinite(m.value) and m.value > 0
    assert figures[0]["details"]["in_process_step_us"] > 0 and figures[2]["details"]["real_time_factor"] > 0
