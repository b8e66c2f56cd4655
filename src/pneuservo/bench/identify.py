"""Benchmark of ``pneuservo identify``: wall time of a fit to 60 s of logs, and how well it recovers a known rig.

:func:`bench_identify` simulates the recommended programmes (``identify/excitation.py``) on a
rig that differs from the paper's (:func:`benchmark_rig`; sensor noise on), fits the default
fields from the paper's rig with that rig's geometry, supply, payload and load known, and
returns the figures as dicts with the fields of :class:`pneuservo.bench.report.Measurement`.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

from ..plant.rig_params import RigParams, default_rig
from .report import target_of

__all__ = ["bench_identify", "benchmark_rig", "LOG_SECONDS"]

#: seconds of logs in the full benchmark (quick: one short blocked-rod and one short free-rod log)
LOG_SECONDS = 60.0


def benchmark_rig() -> tuple[RigParams, RigParams, int]:
    """``(true rig, starting rig, noise seed)`` of the benchmark.

    The true rig differs from the paper's in every default field and in its geometry (32 mm
    bore, 80 mm stroke), valves, supply, payload and load; the starting rig is the paper's
    rig with what a user knows of the true one: geometry, sensors, supply, payload, load.
    """
    d = default_rig()
    r = dataclasses.replace
    c = d.valve_base.sonic_conductance
    cyl = r(d.cylinder, bore=0.032, rod_diameter=0.010, stroke=0.080, dead_volume_base=4.5e-6, dead_volume_rod=2.5e-6)
    sensors = r(d.sensors, position_range=0.080)
    supply = r(d.supply, pressure=580e3)
    truth = r(d, cylinder=cyl, sensors=sensors, supply=supply,
              valve_base=r(d.valve_base, overlap_negative=0.62, overlap_positive=0.31, leakage_fraction=0.025,
                           sonic_conductance=1.3 * c),
              valve_rod=r(d.valve_rod, overlap_negative=0.44, overlap_positive=0.58, leakage_fraction=0.010,
                          sonic_conductance=0.8 * c),
              mechanics=r(d.mechanics, moving_mass=0.2, payload_mass=0.25, coulomb_friction=1.8, static_friction=1.8,
                          viscous_friction=14.0, load_force=-8.0))
    start = r(d, cylinder=r(d.cylinder, bore=0.032, rod_diameter=0.010, stroke=0.080), sensors=sensors, supply=supply,
              mechanics=r(d.mechanics, payload_mass=0.25, load_force=-8.0))
    return truth, start, 11


def _logs(truth: RigParams, start: RigParams, noise_seed: int, quick: bool):
    """Simulated logs of the recommended programmes: one short pair (quick), else long ones until 60 s."""
    from ..identify.excitation import recommended_programmes, simulate_programme
    from ..identify.logs import MeasuredLog

    programmes = recommended_programmes(start, short=quick)
    logs, total, k = [], 0.0, 0
    while (quick and k < len(programmes)) or (not quick and total < LOG_SECONDS):
        pr = programmes[k % len(programmes)]
        res = simulate_programme(truth, pr, seed=noise_seed + k)
        logs.append(MeasuredLog(f"{pr.name}_{k}", pr.name, truth.control_period, res.t, res["u1"], res["u2"],
                                res["f_ext"], res["p_supply"], res["x_meas"], res["p1_meas"], res["p2_meas"], pr.blocked))
        total += logs[-1].duration
        k += 1
    return logs


def bench_identify(quick: bool = False) -> list[dict[str, Any]]:
    """Identification wall time and recovery on simulated logs (60 s; ``quick``: about 17 s).

    Returns
    -------
    list of dict
        Each with ``name, value, unit, description, target, direction, details``
        (:class:`pneuservo.bench.report.Measurement`): the wall time of the fit, the largest
        error of a fitted field that the report calls determined, the worst held-back NRMSE.
    """
    from ..identify.fit import identify
    from ..identify.report import fit_report
    from ..params import describe

    truth, start, noise_seed = benchmark_rig()
    logs = _logs(truth, start, noise_seed, quick)
    seconds = float(sum(log.duration for log in logs))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t0 = time.perf_counter()
    ident = identify(logs, start)
    wall = time.perf_counter() - t0
    report = fit_report(ident)
    true_values = {row[0]: row[1] for row in describe(truth)}
    errors = {row["field"]: float(100.0 * (row["value"] / true_values[row["field"]] - 1.0)) for row in report["fields"]}
    determined = [row["field"] for row in report["fields"] if row["status"] == "determined"]
    worst_error = max((abs(errors[f]) for f in determined), default=float("nan"))
    held = report["nrmse_worst"]["held"]
    label = "quick" if quick else f"{LOG_SECONDS:g}s"
    details = {"log_seconds": seconds, "logs": len(logs), "replayed_lane_runs": report["replayed_lane_runs"],
               "replayed_seconds": report["replayed_seconds"], "stages": report["stages"],
               "load_average_1min": load, "determined": len(determined), "fields": len(report["fields"]),
               "errors_percent": errors}
    figures = [
        (f"identify_wall_{label}", wall, "s",
         f"pneuservo identify: default fields from {seconds:.0f} s of simulated logs (blocked and free rod)", details),
        (f"identify_recovery_error_{label}", worst_error, "%",
         "largest |error| of a fitted field the report calls determined (true rig known)", {"determined": determined}),
        (f"identify_heldback_nrmse_{label}", 100.0 * held, "%",
         "worst normalised RMS error of a held-back signal on the fitted rig",
         {"nrmse": {log["name"]: log["nrmse"] for log in report["logs"]}}),
    ]
    out = []
    for name, value, unit, description, more in figures:
        target = target_of(name)
        out.append({"name": name, "value": value, "unit": unit, "description": description,
                    "target": None if target is None else target[0], "direction": "" if target is None else target[2],
                    "details": more})
    return out
