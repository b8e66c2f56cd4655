"""The fit report: errors per signal, parameter values with confidence intervals, what the data did not determine, overlays.

* **NRMSE** per log and signal: RMS of (replayed − measured) over the measured signal's
  range (peak to peak), on the fitted samples and on the held-back ones (``identify/fit.py``).
* **Confidence intervals** from the linearisation at the solution: with the Jacobian J of
  the normalised residuals r (search coordinates φ), the cluster-robust ("sandwich")
  covariance cov(φ) = B (Σ_b g_b g_bᵀ) B, B = (JᵀJ)⁻¹, g_b = J_bᵀ r_b over blocks b of
  :data:`BLOCK_SAMPLES` samples (simulation errors are correlated over time, and a
  white-noise s² (JᵀJ)⁻¹ made the intervals too narrow: the truth fell in 62 of 78 of them on
  six seeded draws). 95 % intervals φ ± 1.96 σ(φ),
  mapped to the field's units (asymmetric for fields searched in log space). These are
  approximate: the linearisation holds near the solution, and a model error makes the
  residuals neither white nor AR(1).
* **Unexplained error**: the fitted cost over the cost the sensors' noise alone would leave
  (``identify/fit.py``, from the logs' second differences); above :data:`UNEXPLAINED` the
  report says the model does not match (or the search stopped in a local minimum), and that
  the intervals then understate the uncertainty.
* **Determination** of each field: ``determined`` when the interval's half-width is at
  most :data:`DETERMINED` of the value (of the field's search scale for a value near 0),
  ``poorly determined`` up to :data:`POORLY_DETERMINED`, else ``not determined``; a field
  the logs did not move at all is ``not determined`` too, and a pair correlated beyond
  :data:`CONFOUNDED` is named.

:func:`fit_report` collects it all as a dict (the JSON file); :func:`report_markdown`
renders it; :func:`overlay_figure` draws measured, starting-rig and fitted signals of one
log; :func:`write_outputs` writes the rig file and the report files.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .fit import Identification, holdout_every
from .replay import READINGS

__all__ = ["fit_report", "report_markdown", "overlay_figure", "output_paths", "write_outputs", "parameter_table",
           "DETERMINED", "POORLY_DETERMINED", "CONFOUNDED", "UNEXPLAINED", "MATCHED", "BLOCK_SAMPLES", "Z95"]

#: a field is determined when its 95 % interval's half-width is at most this fraction of its value
#: (an error of twice that is then a four-sigma event)
DETERMINED = 0.05
#: ... and poorly determined up to this fraction
POORLY_DETERMINED = 0.5
#: two fields whose estimates correlate beyond this are named as confounded
CONFOUNDED = 0.95
#: a fit leaving more than this multiple of the cost the measurement noise explains is flagged in the report ...
UNEXPLAINED = 10.0
#: ... and one leaving at most this multiple matches the logs to within their noise
MATCHED = 3.0
#: residuals are grouped into blocks of this many samples (0.25 s at 1 kHz) for the covariance
BLOCK_SAMPLES = 250
#: two-sided 95 % quantile of the normal distribution
Z95 = 1.959963984540054

_UNITS = {"x": "m", "p1": "Pa", "p2": "Pa"}
_LABELS = {"x": "position", "p1": "base-chamber pressure", "p2": "rod-chamber pressure"}


def _blocks(ident: Identification) -> np.ndarray:
    """Block number of every fitted residual: consecutive stretches of :data:`BLOCK_SAMPLES` samples of one log."""
    pb = ident.problem
    out, offset = [], 0
    for log, idx in zip(pb.logs, pb.fit_index):
        out.append(offset + idx // 3 // BLOCK_SAMPLES)
        offset += log.n // BLOCK_SAMPLES + 1
    return np.concatenate(out)


def _covariance(ident: Identification, active: np.ndarray) -> np.ndarray:
    """Covariance of the active fields' search coordinates: the cluster-robust sandwich
    B (Σ_b g_b g_bᵀ) B, B = (JᵀJ)⁻¹, g_b = J_bᵀ r_b summed over each block b of residuals
    (errors within a block may be correlated, blocks are taken as independent); a direction
    the Jacobian does not see has infinite variance."""
    ja = ident.jacobian[:, active]
    r = ident.residuals
    norms = np.linalg.norm(ja, axis=0)
    scaled = ja / norms
    _, sv, vt = np.linalg.svd(scaled, full_matrices=False)
    null = sv < sv[0] * 1e-10  # directions the data do not see at all
    kept = vt[~null]
    bread = (kept.T / sv[~null] ** 2) @ kept
    blocks = _blocks(ident)
    _, which = np.unique(blocks, return_inverse=True)
    scores = np.zeros((which.max() + 1 if which.size else 0, ja.shape[1]))
    np.add.at(scores, which, scaled * r[:, None])
    g, p = scores.shape[0], ja.shape[1]
    meat = scores.T @ scores * (g / max(g - p, 1))  # small-sample correction of the cluster estimate
    cov = bread @ meat @ bread / np.outer(norms, norms)
    for k in np.flatnonzero(null):
        for j in np.flatnonzero(np.abs(vt[k]) > 1e-6):
            cov[j, j] = np.inf
    return cov


def parameter_table(ident: Identification) -> list[dict[str, Any]]:
    """One row per fitted field: start, value, 95 % interval, relative half-width, status, confounded partners."""
    active = np.flatnonzero(ident.active)
    cov = np.full((len(ident.fields), len(ident.fields)), np.nan)
    if active.size:
        cov[np.ix_(active, active)] = _covariance(ident, active)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    corr = cov / np.outer(sd, sd)
    rows = []
    for j, f in enumerate(ident.fields):
        value = f.value(ident.phi[j])
        row: dict[str, Any] = {"field": f.name, "unit": f.unit, "start": f.start, "value": value}
        if not ident.active[j] or not math.isfinite(sd[j]):
            row.update(low=math.nan, high=math.nan, relative_half_width=math.inf, status="not determined",
                       reason="the logs do not move it (held at the start)" if not ident.active[j]
                       else "its direction in the Jacobian is null")
            rows.append(row)
            continue
        lo, hi = f.value(ident.phi[j] - Z95 * sd[j]), f.value(ident.phi[j] + Z95 * sd[j])
        ref = abs(value) if f.log else max(abs(value), f.scale)
        rel = 0.5 * (hi - lo) / ref
        status = "determined" if rel <= DETERMINED else "poorly determined" if rel <= POORLY_DETERMINED else "not determined"
        partners = [ident.fields[k].name for k in active if k != j and abs(corr[j, k]) > CONFOUNDED]
        row.update(low=lo, high=hi, relative_half_width=rel, status=status)
        if partners:
            row["confounded_with"] = partners
        rows.append(row)
    return rows


def fit_report(ident: Identification) -> dict[str, Any]:
    """Everything the report says, as plain data (the JSON file)."""
    pb = ident.problem
    nrmse = ident.nrmse()
    logs = []
    for i, log in enumerate(pb.logs):
        rep = pb.replays[i]
        fitted, held = int(len(pb.fit_index[i])), int(len(pb.held_index[i]))
        notes = list(log.notes)
        if pb.settings.holdout > 0.0 and held == 0:
            # every round(1/holdout)-th block is held back: a log shorter than that many blocks keeps none
            every = holdout_every(pb.settings)
            notes.append(f"nothing held back: {log.duration:.1f} s is not more than {every - 1} blocks of "
                         f"{pb.settings.holdout_block:g} s (holdout {pb.settings.holdout:g} holds back every {every}th "
                         "block); its fit is not checked on unfitted data")
        logs.append({
            "name": log.name, "source": log.source, "blocked": log.blocked, "duration_s": log.duration,
            "samples": log.n, "fitted_samples": fitted, "held_back_samples": held,
            "held_back_fraction": held / max(fitted + held, 1),
            "synchronisations": len(rep.rests), "excluded_samples_at_standstills": int(np.count_nonzero(rep.excluded())),
            "nrmse": nrmse[log.name], "notes": notes,
        })
    worst = {}
    for which in ("fit", "held"):
        values = [v[which] for row in nrmse.values() for v in row.values() if math.isfinite(v[which])]
        worst[which] = max(values) if values else math.nan
    rows = parameter_table(ident)
    floor = ident.noise_floor
    return {
        "fields": rows,
        "unexplained": ident.cost / floor if floor > 0 else math.nan,  # NaN: logs without measurable noise
        "undetermined": [r["field"] for r in rows if r["status"] != "determined"],
        "logs": logs,
        "nrmse_worst": worst,
        "cost": {"start": ident.start_cost, "fitted": ident.cost},
        "residuals": int(ident.residuals.size),
        "stages": list(ident.stages),
        "optimiser": ident.message,
        "wall_time_s": ident.wall_time,
        "replayed_lane_runs": pb.lane_runs,
        "replayed_seconds": pb.simulated_seconds,
        "settings": {k: getattr(pb.settings, k) for k in ("holdout", "holdout_block", "starts", "refine",
                                                          "refine_evaluations", "max_evaluations", "seed")},
    }


def _percent(value: float) -> str:
    return f"{100 * value:.2f} %" if math.isfinite(value) else "–"


def _fmt(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "–"
    return f"{value:.4g}" + ("" if unit in ("-", "") else f" {unit}")


def report_markdown(report: dict[str, Any], rig_file: str = "") -> str:
    """The report as Markdown."""
    lines = ["# Identification report", ""]
    if rig_file:
        lines += [f"Fitted rig: `{rig_file}` (load it with `--rig {rig_file}` in any command).", ""]
    lines += ["## Errors per signal", "",
              "Normalised RMS error: RMS of (replayed − measured) / measured range, on the fitted samples and on the "
              "held-back ones (every held-back block replayed through, never fitted).", "",
              "| log | rod | signal | NRMSE fitted | NRMSE held back |", "|---|---|---|---:|---:|"]
    for log in report["logs"]:
        for sig in READINGS:
            v = log["nrmse"][sig]
            if not (math.isfinite(v["fit"]) or math.isfinite(v["held"])):
                continue
            lines.append(f"| {log['name']} | {'clamped' if log['blocked'] else 'free'} | {_LABELS[sig]} | "
                         f"{_percent(v['fit'])} | {_percent(v['held'])} |")
    w = report["nrmse_worst"]
    lines += ["", f"Worst signal: {_percent(w['fit'])} fitted, {_percent(w['held'])} held back.", ""]
    ratio = report["unexplained"]
    if not math.isfinite(ratio):
        lines += ["The logs carry no measurable sensor noise, so the fit's error cannot be compared with it.", ""]
    elif ratio > UNEXPLAINED:
        lines += [f"**The fitted rig leaves {ratio:.0f}× the squared error that the sensors' noise explains** "
                  "(estimated from the logs themselves): the rig's physics differ from the model, or the search "
                  "ended in a local minimum. The intervals below assume a model that matches, so they understate "
                  "the uncertainty; compare the overlays.", ""]
    elif ratio > MATCHED:
        lines += [f"The fitted rig leaves {ratio:.1f}× the squared error the sensors' noise explains (a model that "
                  "matches leaves about 2×): close, with some error the noise does not explain.", ""]
    else:
        lines += [f"The fitted rig leaves {ratio:.1f}× the squared error the sensors' noise explains: the model "
                  "matches these logs to within their noise (a model that matches leaves about 2×).", ""]
    lines += ["## Fitted fields", "",
              "95 % intervals from the Jacobian at the solution (linearised; errors correlated within 0.25 s blocks "
              "taken into account), so approximate.", "",
              "| field | start | fitted | 95 % interval | ± | status |", "|---|---:|---:|---|---:|---|"]
    for row in report["fields"]:
        interval = f"{_fmt(row['low'], '')} … {_fmt(row['high'], row['unit'])}" if math.isfinite(row["low"]) else "–"
        pm = f"{100 * row['relative_half_width']:.1f} %" if math.isfinite(row["relative_half_width"]) else "–"
        status = row["status"]
        if row.get("confounded_with"):
            status += " (confounded with " + ", ".join(row["confounded_with"]) + ")"
        if row.get("reason"):
            status += f": {row['reason']}"
        lines.append(f"| `{row['field']}` | {_fmt(row['start'], row['unit'])} | {_fmt(row['value'], row['unit'])} | "
                     f"{interval} | {pm} | {status} |")
    und = report["undetermined"]
    lines += ["", ("Not determined well by these logs: " + ", ".join(f"`{u}`" for u in und) + ". Their fitted values "
                   "are what the optimiser left; treat them as guesses, or add logs that excite them.")
              if und else "Every fitted field is determined to within "
              f"{100 * DETERMINED:.0f} % by these logs.", ""]
    lines += ["## Logs", ""]
    for log in report["logs"]:
        lines.append(f"- **{log['name']}** ({log['source']}): {log['duration_s']:.1f} s, rod "
                     f"{'clamped' if log['blocked'] else 'free'}; {log['fitted_samples']} fitted and "
                     f"{log['held_back_samples']} held-back values ({100 * log['held_back_fraction']:.0f} % held "
                     f"back); {log['synchronisations']} synchronisations at "
                     f"standstills, {log['excluded_samples_at_standstills']} samples around them excluded.")
        for note in log["notes"]:
            lines.append(f"  - {note}")
    lines += ["", "## Search", ""] + [f"- {s}" for s in report["stages"]]
    lines += [f"- {report['replayed_lane_runs']} replays ({report['replayed_seconds']:.0f} simulated seconds) in "
              f"{report['wall_time_s']:.1f} s", ""]
    return "\n".join(lines)


def overlay_figure(ident: Identification, index: int, start_readings: np.ndarray | None = None):
    """Measured, starting-rig and fitted signals of log ``index``; held-back blocks shaded. A bare Matplotlib Figure."""
    from matplotlib.figure import Figure

    pb = ident.problem
    log = pb.logs[index]
    meas = pb.measured[index]
    fitted = ident.readings[index]
    signals = [s for s in range(3) if not (log.blocked and s == 0)]
    fig = Figure(figsize=(9, 2.3 * len(signals) + 0.6), layout="constrained")
    axes = fig.subplots(len(signals), 1, sharex=True, squeeze=False)[:, 0]
    held = np.zeros(log.n, dtype=bool)
    held[np.unique(pb.held_index[index] // 3)] = True
    t = log.t - log.t[0]
    nrmse = ident.nrmse()[log.name]
    for ax, s in zip(axes, signals):
        scale, unit = (1e3, "mm") if s == 0 else (1e-3, "kPa")
        ax.plot(t, meas[:, s] * scale, lw=0.9, color="0.2", label="measured")
        if start_readings is not None:
            ax.plot(t, start_readings[:, s] * scale, lw=0.7, color="tab:orange", alpha=0.7, label="starting rig")
        ax.plot(t, fitted[:, s] * scale, lw=0.8, color="tab:blue", label="fitted rig")
        edges = np.flatnonzero(np.diff(np.concatenate([[0], held.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            ax.axvspan(t[a], t[min(b, log.n - 1)], color="tab:green", alpha=0.08, lw=0)
        name = READINGS[s]
        v = nrmse[name]
        ax.set_ylabel(f"{name} [{unit}]")
        ax.set_title(f"{_LABELS[name]}: NRMSE {100 * v['fit']:.2f} % fitted, {100 * v['held']:.2f} % held back (shaded)",
                     fontsize=8, loc="left")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{log.name}: measured vs fitted rig ({'rod clamped' if log.blocked else 'rod free'})", fontsize=10)
    return fig


def output_paths(rig_path: str | os.PathLike, log_names: list[str]) -> dict[str, Path]:
    """The files written beside the fitted rig file: ``<stem>.report.md``, ``<stem>.report.json``,
    ``<stem>.<log>.png`` per log (all in the rig file's folder)."""
    out = Path(rig_path)
    stem = out.stem
    paths = {"rig": out, "markdown": out.with_name(f"{stem}.report.md"), "json": out.with_name(f"{stem}.report.json")}
    for name in log_names:
        paths[f"png:{name}"] = out.with_name(f"{stem}.{name}.png")
    return paths


def write_outputs(ident: Identification, rig_path: str | os.PathLike, overwrite: bool = False,
                  start_readings: list[np.ndarray] | None = None) -> dict[str, Path]:
    """Write the fitted rig (TOML), the report (Markdown and JSON) and one overlay PNG per log.

    ``start_readings``: each log's replay on the starting rig (default: replayed here). The targets are checked before anything is written (an existing file is never replaced
    unless ``overwrite``); all of them are in the folder of ``rig_path``.
    """
    from ..files import check_writable, save_figure, write_json, write_text
    from ..plant.rig_params import save_rig

    names = [log.name for log in ident.problem.logs]
    paths = output_paths(rig_path, names)
    for p in paths.values():
        check_writable(p, overwrite)
    if start_readings is None:  # the starting rig's replay, for comparison in the overlays
        readings, _ = ident.problem.readings([np.zeros(len(ident.fields))])
        start_readings = [r[0] for r in readings]
    report = fit_report(ident)
    save_rig(ident.rig, paths["rig"], overwrite=overwrite)
    write_text(paths["markdown"], report_markdown(report, paths["rig"].name), overwrite)
    write_json(paths["json"], report, overwrite)
    for i, name in enumerate(names):
        fig = overlay_figure(ident, i, start_readings[i])
        save_figure(fig, paths[f"png:{name}"], overwrite, dpi=110)
    return paths
