"""A runtime log as a :class:`~pneuservo.sim.result.SimResult`: the same columns, units and metadata as a simulated run.

The log's rows become the record table of ``sim/closed_loop.py`` (true state columns,
measurements, commands, the controller's recorded signals) and
:func:`pneuservo.sim.run.result_from_record` names them, adds the references and the
chamber forces and writes the metadata, exactly as for a simulated run; so
:func:`~pneuservo.sim.logs.open_log`, :func:`~pneuservo.sim.metrics.scenario_metrics`
and the plots read a hardware log unchanged. On hardware the "true" position and pressures
are the measured ones (``metadata["rt"]["truth"]`` says which), the spool positions, the
velocity and the external force are unknown (NaN). The runtime's own columns are added:
``t_host``, ``late``, ``read_time``, ``step_time``, ``write_time`` (s), ``missed``,
``safe``, ``trip``, ``io_status``, ``anomalies`` (-), ``u1_cmd``, ``u2_cmd`` (V).

Rows are the samples actually read: after a missed period the time axis has a gap (the
metrics' windows work on the times, not on sample counts).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..sim.closed_loop import N_COL, RecordColumn
from ..sim.result import SimResult
from ..sim.run import result_from_record
from .recorder import FIXED_COLUMNS

__all__ = ["result_from_log", "RUNTIME_SIGNALS"]

#: the runtime's own signals added to the result: log column → unit
RUNTIME_SIGNALS = {name: unit for name, unit in FIXED_COLUMNS
                   if name in ("t_host", "late", "read_time", "step_time", "write_time", "missed", "safe", "trip",
                               "io_status", "anomalies", "u1_cmd", "u2_cmd")}


def result_from_log(setup: Any, names: list[str], table: np.ndarray, rt_metadata: dict[str, Any],
                    truth: bool) -> SimResult:
    """The :class:`SimResult` of a runtime log.

    Parameters
    ----------
    setup : RunSetup
        The run's set-up (scenario, rig, reference table, controller and its recorded signals).
    names : list of str
        The log's column names (:func:`pneuservo.rt.recorder.log_columns`).
    table : ndarray, shape (rows, columns)
        The log rows.
    rt_metadata : dict
        Runtime facts for ``metadata["rt"]`` (backend, timing, trip, settings).
    truth : bool
        The ``true_*`` columns hold a simulated plant's true state; otherwise the measured
        position and pressures stand for ``x``, ``p1``, ``p2``.
    """
    col = {n: j for j, n in enumerate(names)}
    k = table[:, col["k"]].astype(np.int64)
    ctrl = setup.controller
    rec = np.full((len(k), N_COL + len(ctrl.record)), np.nan)

    def put(target: int, truth_name: str, measured: str | None = None) -> None:
        if truth:
            rec[:, target] = table[:, col[truth_name]]
        elif measured is not None:
            rec[:, target] = table[:, col[measured]]

    put(RecordColumn.X, "true_x", "x_meas")
    put(RecordColumn.V, "true_v")
    put(RecordColumn.P1, "true_p1", "p1_meas")
    put(RecordColumn.P2, "true_p2", "p2_meas")
    put(RecordColumn.Z1, "true_z1")
    put(RecordColumn.Z2, "true_z2")
    put(RecordColumn.F_EXT, "true_f_ext")
    put(RecordColumn.P_S, "true_p_supply")
    for target, name in ((RecordColumn.X_MEAS, "x_meas"), (RecordColumn.P1_MEAS, "p1_meas"),
                         (RecordColumn.P2_MEAS, "p2_meas"), (RecordColumn.U1, "u1"), (RecordColumn.U2, "u2")):
        rec[:, target] = table[:, col[name]]
    for j, (name, _, _) in enumerate(ctrl.record):
        rec[:, N_COL + j] = table[:, col[name]]
    n_ref = setup.arrays.ref.shape[0]
    period = setup.arrays.period
    view = dataclasses.replace(setup, t=k * period,
                               arrays=dataclasses.replace(setup.arrays, ref=setup.arrays.ref[np.clip(k, 0, n_ref - 1)]))
    result = result_from_record(view, rec)
    if k.size > 1 and not np.all(np.diff(k) > 0):  # a device that repeated a sample index
        result.valid_times = None  # the metrics then check the times (and refuse them)
    for name, unit in RUNTIME_SIGNALS.items():
        result.signals[name] = table[:, col[name]].copy()
        result.units[name] = unit
    meta = dict(rt_metadata)
    meta["truth"] = "simulated plant's true state" if truth else "measured (x, p1, p2); v, z1, z2, f_ext, p_supply unknown"
    result.metadata["rt"] = meta
    backend = meta.get("backend", {}).get("backend", "?")
    result.metadata["title"] = f"{result.metadata.get('title', '')} — rt {backend}"
    return result
