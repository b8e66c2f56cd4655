"""Metrics of one run: the figures every experiment, batch and tuning study reads.

:func:`scenario_metrics` measures a closed-loop run over its scenario's steady-state
window (tracking error of the mode's tracked signal, amplitude and phase at the reference
frequency, chamber-force errors, recovery after a step load, error around impacts,
saturation); :func:`deadband_learning_metrics` measures a deadband-learning run (paper
Fig. 4). Both are built from the time-series metrics of :mod:`pneuservo.sim.signal_metrics`,
whose definitions (``e = y − y_ref``, half-open windows) the README repeats.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..params import ParameterError
from . import signal_metrics as mt
from .result import SimResult
from .scenario import Mode, Scenario

__all__ = ["scenario_metrics", "deadband_learning_metrics"]

#: signals whose finiteness a run's ``finite`` flag states (besides the tracked pair)
_FINITE_SIGNALS = ("x", "v", "p1", "p2", "x_meas", "p1_meas", "p2_meas", "u1", "u2")


def _periodic_frequency(scenario: Scenario) -> float | None:
    return getattr(scenario.reference, "frequency", None)


def scenario_metrics(result: SimResult, scenario: Scenario) -> dict[str, Any]:
    """Measured figures of one run over its steady-state window (from ``metrics_start``).

    Position mode: RMS and max position error (m, and normalised by the reference's
    peak-to-peak), for a sine the amplitude ratio and phase lag of x at the reference
    frequency, RMS chamber-force errors. Force mode: the same for the base-chamber force
    f1 (the paper's figures) and the rod-chamber force f2. Step load: recovery time.
    """
    t, start = result.t, scenario.metrics_start
    out: dict[str, Any] = {}
    freq = _periodic_frequency(scenario)

    # the tracked quantity of each mode: position, net force F (Eq. 1, not the split's
    # chamber targets), or the base-chamber force (the paper's figures; rod side extra)
    y, y_ref, unit = {Mode.POSITION: ("x", "x_d", "m"), Mode.FORCE_NET: ("F", "FN_ref", "N"),
                      Mode.FORCE_CHAMBER: ("f1", "f1_d", "N")}[scenario.mode]
    # finite: the plant's state, its measurements, the commands and the tracked signals (one sum each:
    # NaN and infinities propagate through it, and physical values cannot overflow it)
    checked = [n for n in (*_FINITE_SIGNALS, y, y_ref) if n in result]
    if "io_status" in result and not result.metadata["rt"].get("truth", "").startswith("simulated"):
        checked.remove("v")  # a rig's log: the velocity is unknown, NaN by design (rt/results.py)
    out["finite"] = math.isfinite(float(sum(np.add.reduce(result[n]) for n in checked)))
    # the sample times are checked once, the steady-state window found once (the metric
    # functions of signal_metrics do both per call)
    tt = t if getattr(result, "valid_times", None) is t else mt._times(t)
    window = mt._window_slice(tt, start, math.inf)

    def signal(name: str) -> np.ndarray:
        return mt._signal(tt, name, result[name])

    def tracking(a: str, b: str, unit: str) -> mt.TrackingMetrics:
        return mt._tracking(tt, signal(a), signal(b), window, unit)

    tr = tracking(y, y_ref, unit)
    out.update(rms_error=tr.rms, max_error=tr.max_abs, rms_norm=tr.rms_norm, unit=unit)
    if scenario.mode is Mode.FORCE_CHAMBER:
        tr2 = tracking("f2", "f2_d", "N")
        out.update(rms_error_rod=tr2.rms, rms_norm_rod=tr2.rms_norm)
    notes: list[str] = []
    if scenario.reference.kind == "sine" and freq:
        try:
            mt._positive("frequency", freq)
            fm = mt._amplitude_phase(tt, signal(y), signal(y_ref), freq, start, math.inf, unit)
            out.update(amplitude_ratio=fm.amplitude_ratio, phase_lag_deg=fm.phase_lag)
        except ParameterError as exc:  # a window too short for a whole period: no phase, said so
            notes.append(f"amplitude ratio and phase lag not computed: {exc}")
    if "f1_d" in result and scenario.mode is Mode.POSITION:
        out["rms_force_error_base"] = tracking("f1", "f1_d", "N").rms
        out["rms_force_error_rod"] = tracking("f2", "f2_d", "N").rms
    for d in scenario.disturbances:
        if d.kind == "step_load" and freq and "e_x" in result:
            try:
                rec = mt.recovery_time(t, result["e_x"], d.time, 1.0 / freq, factor=1.5, baseline_periods=2.0,
                                       floor=2e-4, unit="m")
            except ParameterError as exc:  # the load comes too early for two periods of baseline
                notes.append(f"recovery after the step load not computed: {exc}")
                continue
            out.update(recovery_time=rec.recovery_time, periods_to_recover=rec.periods_to_recover,
                       recovered=rec.recovered, pre_load_rms=rec.baseline_rms)
    impacts = [d for d in scenario.disturbances if d.kind == "impacts"]
    if impacts and freq and scenario.mode is Mode.POSITION:
        # all impact blocks together: one whole period just before the first impact, and
        # the last whole period of the run (after every impact has ended)
        period = 1.0 / freq
        first = min(min(d.times) for d in impacts)
        last_end = max(max(d.times) + d.width for d in impacts)
        t_end = t[-1] + (t[1] - t[0])
        if first - period >= t[0] and t_end - period >= last_end:
            before = mt.tracking_error(t, result["x"], result["x_d"], first - period, first, unit="m")
            tail = mt.tracking_error(t, result["x"], result["x_d"], t_end - period, unit="m")
            out.update(rms_before_impacts=before.rms, rms_after_impacts=tail.rms)
    if "saturated1" in result:
        out["saturation_fraction"] = float(np.mean(np.maximum(result["saturated1"][window], result["saturated2"][window])))
    if notes:
        out["notes"] = "; ".join(notes)
    return out


def deadband_learning_metrics(result: SimResult, scenario: Scenario, rig) -> dict[str, Any]:
    """Figures of a deadband-learning run (paper Fig. 4): per-segment force RMS errors, the boundaries at
    the end of every segment, per-period force RMS, and the learned deadband against ``rig``'s true overlaps."""
    ref = scenario.reference
    segments = ref.segments()
    t = result.t
    seg = mt.segment_metrics(t, result["f1"], result["f1_d"], segments, settle_periods=0.0, unit="N")
    seg2 = mt.segment_metrics(t, result["f2"], result["f2_d"], segments, settle_periods=0.0, unit="N")
    ends = []
    for s in segments:
        k = min(len(t) - 1, int(np.searchsorted(t, s.end)) - 1)
        ends.append({name: float(result[name][k]) for name in ("d_n1", "d_p1", "b0_1", "d_n2", "d_p2", "b0_2")})
    pt, prms, _ = mt.per_period_rms(t, result["f1_err"], segments)
    n = int(result.metadata["controller"]["settings"]["spline_power"])
    # the model's linear region meets zero flow at ((n-1)/n)·d: compare that with the overlap
    equiv = (n - 1) / n
    truth = {"n1": rig.valve_base.overlap_negative, "p1": rig.valve_base.overlap_positive,
             "n2": rig.valve_rod.overlap_negative, "p2": rig.valve_rod.overlap_positive}
    final = ends[-1]
    comparison = {
        "valve1": dataclasses.asdict(mt.deadband_comparison(equiv * final["d_n1"], equiv * final["d_p1"],
                                                            truth["n1"], truth["p1"])),
        "valve2": dataclasses.asdict(mt.deadband_comparison(equiv * final["d_n2"], equiv * final["d_p2"],
                                                            truth["n2"], truth["p2"])),
    }
    return {
        "segments": [{"frequency": s.frequency, "rms_f1": a.rms, "rms_f2": b.rms, **e}
                     for s, a, b, e in zip(segments, seg, seg2, ends)],
        "period_t": pt.tolist(), "period_rms_f1": prms.tolist(),
        "first_period_rms_f1": float(prms[0]), "last_period_rms_f1": float(prms[-1]),
        "true_overlap": truth, "model_zero_flow_fraction": equiv, "comparison": comparison,
    }
