"""What the charts show: one layout for the live feed and for replayed logs, and the series it plots.

Both sources become the same named series (SI units) before anything reaches the page:

* a runtime log row (the live feed, or an ``.arrows`` stream): the columns of
  :func:`pneuservo.rt.recorder.log_columns`, mapped as :func:`pneuservo.rt.results.result_from_log`
  maps them (``x`` is the simulated plant's true position when the backend has one, else
  the measured one; likewise ``p1``, ``p2``);
* a :class:`~pneuservo.sim.result.SimResult` (a Parquet log of ``pneuservo run`` or a
  simulated result): its signals as they are in the file.

The derived series are computed the same way for both: the tracking error, the chamber
forces ``f = p·A`` (``sim/run.py::result_from_record``), the net force. :data:`CHARTS` is
the page's layout; a chart whose series a source does not have (a PID run has no deadband,
a simulation no loop timing) is left out.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

__all__ = ["Series", "Chart", "CHARTS", "series_from_log_columns", "series_from_result", "layout_for",
           "STATUS_FLAGS", "trip_name"]


@dataclass(frozen=True)
class Series:
    """One line: its key in the data, its label, colour and dash (SVG dash array, empty: solid)."""

    key: str
    label: str
    color: str
    dash: tuple[int, ...] = ()


@dataclass(frozen=True)
class Chart:
    """One chart: its title, display unit and the factor from the series' SI unit to it.

    ``refs``: reference lines ``(value in SI units, label)`` the chart always shows; ``log``: a
    logarithmic value axis (a rare long period must not flatten the usual ones).
    """

    id: str
    title: str
    unit: str
    scale: float
    series: tuple[Series, ...]
    small: bool = False
    refs: tuple[tuple[float, str], ...] = ()
    log: bool = False


_BLUE, _ORANGE, _GREEN, _RED, _PURPLE, _GREY = "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#555555"

#: the page's charts, top to bottom (``error``'s unit and scale depend on the mode: :func:`layout_for`)
CHARTS: tuple[Chart, ...] = (
    Chart("position", "Position and reference", "mm", 1e3,
          (Series("x", "x", _BLUE), Series("x_d", "x_d (reference)", _GREY, (6, 4)))),
    Chart("error", "Tracking error", "mm", 1e3, (Series("error", "error", _RED),)),
    Chart("pressure", "Chamber pressures (absolute)", "kPa", 1e-3,
          (Series("p1", "p1 (base)", _BLUE), Series("p2", "p2 (rod)", _ORANGE))),
    Chart("force", "Chamber forces", "N", 1.0,
          (Series("f1", "f1 = p1·A1", _BLUE), Series("f2", "f2 = p2·A2", _ORANGE),
           Series("f1_d", "f1_d", _BLUE, (6, 4)), Series("f2_d", "f2_d", _ORANGE, (6, 4)))),
    Chart("net_force", "Net force", "N", 1.0,
          (Series("F", "F", _PURPLE), Series("F_ref", "F_d (reference)", _GREY, (6, 4)))),
    Chart("valves", "Valve commands", "V", 1.0,
          (Series("u1", "u1 (valve 1)", _BLUE), Series("u2", "u2 (valve 2)", _ORANGE)),
          refs=((5.0, "5 V: valve centred (the safe state)"),)),
    Chart("deadband1", "Deadband estimates, valve 1", "V", 1.0,
          (Series("d_n1", "d_n1", _BLUE), Series("d_p1", "d_p1", _ORANGE), Series("b0_1", "b0_1", _GREEN))),
    Chart("deadband2", "Deadband estimates, valve 2", "V", 1.0,
          (Series("d_n2", "d_n2", _BLUE), Series("d_p2", "d_p2", _ORANGE), Series("b0_2", "b0_2", _GREEN))),
    Chart("theta_m", "Θ: m", "kg", 1.0, (Series("theta_m", "m", _BLUE),), small=True),
    Chart("theta_c", "Θ: c", "N·s/m", 1.0, (Series("theta_c", "c", _ORANGE),), small=True),
    Chart("theta_k", "Θ: k", "N/m", 1.0, (Series("theta_k", "k", _GREEN),), small=True),
    Chart("theta_eta", "Θ: η", "N", 1.0, (Series("theta_eta", "η", _PURPLE),), small=True),
    Chart("theta_fc", "Θ: F_c (Coulomb)", "N", 1.0, (Series("theta_fc", "F_c", _RED),), small=True),
    Chart("timing", "Loop timing (log scale)", "µs", 1e6,
          (Series("late", "wake-up lateness", _RED), Series("step_time", "step time", _GREEN)), log=True),
)

#: the signals copied as they are when a source has them (controller estimates and loop timing)
_PLAIN = ("d_n1", "d_p1", "b0_1", "d_n2", "d_p2", "b0_2", "theta_m", "theta_c", "theta_k", "theta_eta", "theta_fc", "f1_d",
          "f2_d", "late", "step_time", "missed", "safe", "trip", "io_status", "anomalies", "fault")

#: StatusFlag bits of a sample (pneuservo.rt.io.StatusFlag) as the status panel names them
STATUS_FLAGS = {1: "plant watchdog", 2: "plant fault", 4: "plant past its scenario", 8: "retransmitted",
                16: "stopped on the plant server"}


def trip_name(code: float) -> str:
    """The :class:`~pneuservo.rt.safety.TripReason` name of a log's ``trip`` code (``""``: none)."""
    from ..rt.safety import TripReason

    if code is None or not math.isfinite(code) or int(code) == 0:
        return ""
    try:
        return TripReason(int(code)).name.lower()
    except ValueError:
        return f"code {int(code)}"


def _derived(out: dict[str, np.ndarray], mode: str, a1: float, a2: float, f_atm: float) -> None:
    """Add the tracking error, chamber and net forces to ``out`` (the same for every source)."""
    if "f1" not in out and "p1" in out and math.isfinite(a1):
        out["f1"] = out["p1"] * a1
        out["f2"] = out["p2"] * a2
    if "F" not in out and "f1" in out and math.isfinite(f_atm):
        out["F"] = out["f1"] - out["f2"] - f_atm  # sim/run.py: net_force(f1, f2, atmospheric_force(a1, a2, p_atm))
    if mode == "position" and "x_d" in out and "x_meas" in out:
        out["error"] = out["x_meas"] - out["x_d"]
    elif mode == "force_chamber" and "f1" in out and "f1_ref" in out:
        out["error"] = out["f1"] - out["f1_ref"]
    elif mode == "force_net" and "F" in out and "F_ref" in out:
        out["error"] = out["F"] - out["F_ref"]


def series_from_log_columns(columns: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The series of runtime log rows (live feed or ``.arrows`` stream).

    Parameters
    ----------
    columns : mapping
        Log column name → values (:func:`pneuservo.rt.recorder.log_columns`; the HIL
        server's feed has ``k``, the ``true_*`` columns and ``u1``, ``u2`` only).
    info : mapping
        ``period`` (s), ``mode``, ``truth`` (the ``true_*`` columns hold a simulated plant's
        state), ``a1``, ``a2`` (m²) and ``f_atm`` (N) of the run.
    """
    c = columns
    out: dict[str, np.ndarray] = {"t": np.asarray(c["k"], dtype=float) * float(info["period"])}
    truth = bool(info.get("truth", False))
    for name in ("x", "p1", "p2"):
        if truth and f"true_{name}" in c:
            out[name] = np.asarray(c[f"true_{name}"], dtype=float)
        elif f"{name}_meas" in c:
            out[name] = np.asarray(c[f"{name}_meas"], dtype=float)
    if "x_meas" in c:
        out["x_meas"] = np.asarray(c["x_meas"], dtype=float)
    mode = info.get("mode", "position")
    if "ref" in c:
        key = {"position": "x_d", "force_chamber": "f1_ref", "force_net": "F_ref"}.get(mode)
        if key:
            out[key] = np.asarray(c["ref"], dtype=float)
    for j in (1, 2):  # the commands as written (the log's u1/u2 are what the valves got, known a period later)
        name = f"u{j}_cmd" if f"u{j}_cmd" in c else f"u{j}"
        if name in c:
            out[f"u{j}"] = np.asarray(c[name], dtype=float)
    for name in _PLAIN:
        if name in c:
            out[name] = np.asarray(c[name], dtype=float)
    _derived(out, mode, float(info.get("a1", math.nan)), float(info.get("a2", math.nan)),
             float(info.get("f_atm", math.nan)))
    return out


def series_from_result(result) -> dict[str, np.ndarray]:
    """The series of a :class:`~pneuservo.sim.result.SimResult` (as in its file; forces and error as for the feed)."""
    s = result.signals
    mode = result.metadata.get("mode") or result.metadata.get("scenario", {}).get("mode", "position")
    out: dict[str, np.ndarray] = {"t": np.asarray(result.t, dtype=float)}
    for name in ("x", "x_meas", "x_d", "p1", "p2", "f1", "f2", "F", *_PLAIN):
        if name in s:
            out[name] = np.asarray(s[name], dtype=float)
    if mode == "force_chamber" and "f1_d" in s:
        out["f1_ref"] = np.asarray(s["f1_d"], dtype=float)
    if mode == "force_net" and "FN_ref" in s:
        out["F_ref"] = np.asarray(s["FN_ref"], dtype=float)
    for j in (1, 2):
        name = f"u{j}_cmd" if f"u{j}_cmd" in s else f"u{j}"
        if name in s:
            out[f"u{j}"] = np.asarray(s[name], dtype=float)
    _derived(out, mode, math.nan, math.nan, math.nan)
    return out


def layout_for(keys, mode: str) -> list[dict[str, Any]]:
    """The charts (as JSON-ready dicts) of which at least one series is among ``keys``; series not there are dropped."""
    have = set(keys)
    charts = []
    for chart in CHARTS:
        series = [s for s in chart.series if s.key in have]
        if not series:
            continue
        d = asdict(chart)
        d["series"] = [asdict(s) for s in series]
        if chart.id == "error" and mode != "position":
            d["unit"], d["scale"] = "N", 1.0
            d["title"] = "Tracking error (f1 − f1_d)" if mode == "force_chamber" else "Tracking error (F − F_d)"
        elif chart.id == "error":
            d["title"] = "Tracking error (x_meas − x_d)"
        charts.append(d)
    return charts
