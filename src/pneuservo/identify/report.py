"""The fit report: errors per signal, parameter values with confidence intervals, what the data did not determine, overlays.

* **NRMSE** per log and signal: RMS of (replayed − measured) over the measured signal's
  range (peak to peak), on the fitted samples and on the held-back ones (``identify/fit.py``).
* **Confidence intervals** (``identify/intervals.py``, one place): from the linearisation at
  the solution, the covariance of the search coordinates φ by a linearised delete-one-block
  jackknife over blocks of :data:`BLOCK_SAMPLES` fitted samples, 95 % intervals φ ± q σ(φ)
  (q: Student's t with one degree of freedom less than blocks, about 2.0) mapped to the
  field's units inside its allowed range (asymmetric for fields searched in log space). Approximate: on seeded draws of pneuservo's own plant they held the truth in
  :data:`MEASURED_COVERAGE` of the cases (docs/identify.md), and a model error widens the
  real uncertainty beyond them.
* **Unexplained error**: the fitted cost over the cost the sensors' noise alone would leave
  (``identify/fit.py``, from the logs' third differences); above :data:`UNEXPLAINED` the
  report says the model does not match (or the search stopped in a local minimum), and that
  the intervals then understate the uncertainty.
* **Determination** of each field: ``determined`` when the interval's half-width is at
  most :data:`DETERMINED` of the value (of the field's search scale for a value near 0),
  ``poorly determined`` up to :data:`POORLY_DETERMINED`, else ``not determined``; a field
  the logs did not move at all is ``not determined`` too, and a pair correlated beyond
  :data:`CONFOUNDED` is named.

* **Verdict** (:func:`verdict`): ``good`` / ``usable`` / ``not good enough`` to tune on, from
  the unexplained error and the worst held-back NRMSE (:data:`GOOD_UNEXPLAINED`,
  :data:`GOOD_HELD_RATIO`, :data:`NOT_GOOD_NRMSE`, :data:`NOT_GOOD_UNEXPLAINED`).
* **Plausible rigs** (:func:`plausible_set`): the fitted fields and a covariance in
  c = ln(value) (log fields) or c = value, the fit's own widened by
  :func:`plausible_inflation`, from which robust tuning draws rigs.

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
from .intervals import (
    BLOCK_SAMPLES,
    INTERVAL_METHOD,
    MEASURED_COVERAGE,
    Z95,
    field_interval,
    fit_blocks,
    interval_quantile,
    phi_covariance,
)
from .replay import READINGS

__all__ = ["fit_report", "report_markdown", "overlay_figure", "output_paths", "write_outputs", "parameter_table", "intervals_note",
           "phi_covariance", "field_interval", "plausible_inflation", "plausible_set", "verdict", "DETERMINED",
           "POORLY_DETERMINED", "CONFOUNDED", "UNEXPLAINED", "MATCHED", "BLOCK_SAMPLES", "Z95", "GOOD_UNEXPLAINED",
           "GOOD_HELD_RATIO", "NOT_GOOD_NRMSE", "NOT_GOOD_UNEXPLAINED", "INFLATION_MAX"]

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
#: verdict "good": the fit leaves at most this multiple of the noise floor (a matching model leaves
#: about 2×, MATCHED) ...
GOOD_UNEXPLAINED = MATCHED
#: ... and its worst held-back NRMSE is at most this multiple of its worst fitted one (on pneuservo's
#: own plant the six seeded draws of docs/identify.md held back 0.6-1.8× the fitted NRMSE)
GOOD_HELD_RATIO = 2.0
#: verdict "not good enough to tune on": a worst held-back NRMSE above this fraction of a signal's
#: range. Fits of pneuservo's own plant that bring every field back within 10 % hold back well
#: under it (tests/identify/test_recovery.py asserts < 2 %); the structure mismatch of
#: docs/identify.md held back 5.7-6.6 %, where tuned gains were not reliable ...
NOT_GOOD_NRMSE = 0.02
#: ... or a fit leaving more than this multiple of the noise floor (an RMS model error about 30
#: times the sensors' noise): the intervals, and rigs drawn from them, then mean little
NOT_GOOD_UNEXPLAINED = 1000.0
#: the plausible-rig set is at most this many times wider than the fit's own covariance
#: (:func:`plausible_inflation`), so that draws stay near physical rigs
INFLATION_MAX = 10.0
_UNITS = {"x": "m", "p1": "Pa", "p2": "Pa"}
_LABELS = {"x": "position", "p1": "base-chamber pressure", "p2": "rod-chamber pressure"}


def parameter_table(ident: Identification) -> list[dict[str, Any]]:
    """One row per fitted field: start, value, 95 % interval (inside the allowed range, :func:`field_interval`),
    relative half-width, status, confounded partners."""
    active = np.flatnonzero(ident.active)
    cov = phi_covariance(ident)
    blocks = np.unique(fit_blocks(ident)).size
    q = interval_quantile(blocks)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore"):
        corr = cov / np.outer(sd, sd)
    rows = []
    for j, f in enumerate(ident.fields):
        value = f.value(ident.phi[j])
        row: dict[str, Any] = {"field": f.name, "unit": f.unit, "start": f.start, "value": value,
                               "allowed": [f.allowed[0], f.allowed[1]]}
        if not ident.active[j] or not math.isfinite(sd[j]):
            row.update(low=math.nan, high=math.nan, relative_half_width=math.inf, status="not determined",
                       reason="the logs do not move it (held at the start)" if not ident.active[j]
                       else f"the logs have {blocks} blocks of {BLOCK_SAMPLES} samples, too few for the "
                       f"covariance of {active.size} fields" if blocks <= active.size
                       else "its direction in the Jacobian is null")
            rows.append(row)
            continue
        lo, hi, how, truncated = field_interval(f, ident.phi[j], sd[j], q)
        # the status compares the untruncated half-width with the value (with the field's scale near 0)
        if f.log:
            with np.errstate(over="ignore"):
                rel = float(np.sinh(q * sd[j]))
        else:
            rel = q * f.scale * sd[j] / max(abs(value), f.scale)
        status = "determined" if rel <= DETERMINED else "poorly determined" if rel <= POORLY_DETERMINED else "not determined"
        partners = [ident.fields[k].name for k in active if k != j and abs(corr[j, k]) > CONFOUNDED]
        row.update(low=lo, high=hi, interval=how, relative_half_width=rel, status=status)
        if truncated:
            row["truncated"] = truncated
        if partners:
            row["confounded_with"] = partners
        rows.append(row)
    return rows


def plausible_inflation(unexplained: float, fit_rate: float, held_rate: float) -> float:
    """How much wider than the fit's own covariance the plausible-rig set is (a factor on standard deviations, ≥ 1).

    ``fit_rate``, ``held_rate``: mean squared normalised residual on the fitted and the
    held-back samples. The rule (one place, to be calibrated against closed-loop outcomes):

    * ``sqrt(held_rate / fit_rate)`` when above 1: a fit that does worse on data it never saw
      is less certain than its own residuals say;
    * times ``(unexplained / MATCHED) ** 0.25`` when above 1: the jackknife covariance already
      grows with the residuals' size, but not with the bias of a model that cannot follow the
      rig (fields then take effective values that trade off against the unmodelled physics);
      a fourth root keeps a matching model (≈ 2×) at 1 and gives about 10 at 30 000×;
    * at most :data:`INFLATION_MAX`, so that draws stay near physical rigs.
    """
    factor = 1.0
    if math.isfinite(fit_rate) and math.isfinite(held_rate) and fit_rate > 0.0:
        factor *= max(1.0, math.sqrt(held_rate / fit_rate))
    if math.isfinite(unexplained):
        factor *= max(1.0, (unexplained / MATCHED) ** 0.25)
    return float(min(max(factor, 1.0), INFLATION_MAX))


def plausible_set(ident: Identification, rows: list[dict[str, Any]], inflation: float) -> dict[str, Any]:
    """The plausible rigs around the fit: a normal distribution over the fitted fields' coordinates c.

    c = ln(value) for a field searched in log space, c = value for a linear one. The covariance is the
    jackknife covariance of φ (:func:`phi_covariance`) mapped to c (dc = dφ in log space, dc = scale·dφ
    linearly) times ``inflation²`` (:func:`plausible_inflation`), each standard deviation at most the
    field's multi-start box sigma (half-width / 2; its correlations kept). A field without a variance
    from the fit (not moved by the logs, or a null direction) gets the box sigma and no correlation,
    ``determined = false``. Every entry is finite; the matrix is symmetric positive semi-definite.
    """
    fields = ident.fields
    n = len(fields)
    cov_phi = phi_covariance(ident)
    dc = np.array([1.0 if f.log else f.scale for f in fields])
    box_sd = np.array([(f.box[1] - f.box[0]) / 4.0 for f in fields]) * dc
    known = np.array([bool(ident.active[j]) and bool(np.all(np.isfinite(cov_phi[j, ident.active])))
                      and math.isfinite(cov_phi[j, j]) for j in range(n)])
    cov = np.zeros((n, n))
    k = np.flatnonzero(known)
    if k.size:
        sub = cov_phi[np.ix_(k, k)] * np.outer(dc[k], dc[k]) * inflation**2
        sd = np.sqrt(np.clip(np.diag(sub), 0.0, None))
        shrink = np.where(sd > box_sd[k], box_sd[k] / np.where(sd > 0, sd, 1.0), 1.0)
        cov[np.ix_(k, k)] = sub * np.outer(shrink, shrink)
    for j in np.flatnonzero(~known):
        cov[j, j] = box_sd[j] ** 2
    cov = 0.5 * (cov + cov.T)
    w, v = np.linalg.eigh(cov)
    cov = (v * np.clip(w, 0.0, None)) @ v.T  # rounding can leave a tiny negative eigenvalue
    cov = 0.5 * (cov + cov.T)
    status = {r["field"]: r["status"] for r in rows}
    return {
        "fields": [{"name": f.name, "value": f.value(ident.phi[j]), "log": bool(f.log), "lo": f.allowed[0],
                    "hi": f.allowed[1], "determined": bool(known[j]), "status": status[f.name]}
                   for j, f in enumerate(fields)],
        "covariance": cov.tolist(),
        "inflation": inflation,
        "note": ("normal in c = ln(value) for log fields, c = value for the others; covariance = the fit's jackknife "
                 f"covariance mapped to c, times inflation² ({inflation:.3g}²: max(1, sqrt(held-back / fitted mean "
                 f"squared residual)) × max(1, (unexplained / {MATCHED:g})^0.25), at most {INFLATION_MAX:g}), each "
                 "standard deviation at most the field's multi-start box half-width / 2; fields with determined = "
                 "false have that box sigma and no correlation. Clip draws to [lo, hi] (values outside the allowed "
                 "range make no rig)."),
    }


def verdict(unexplained: float, nrmse_worst: dict[str, float]) -> dict[str, Any]:
    """Whether the fitted rig is good enough to tune on: ``{"tunable", "level", "reason"}``.

    ``level``: ``"good"`` when the fit leaves at most :data:`GOOD_UNEXPLAINED` times the
    noise floor and its worst held-back NRMSE is at most :data:`GOOD_HELD_RATIO` times the
    worst fitted one; ``"not good enough"`` when the worst held-back NRMSE (the fitted one if
    nothing was held back) exceeds :data:`NOT_GOOD_NRMSE` on any signal or the fit leaves more
    than :data:`NOT_GOOD_UNEXPLAINED` times the noise floor; ``"usable"`` between.
    """
    fitted, held = nrmse_worst.get("fit", math.nan), nrmse_worst.get("held", math.nan)
    judged = held if math.isfinite(held) else fitted
    which = "held-back" if math.isfinite(held) else "fitted (nothing was held back)"
    bad = []
    if math.isfinite(judged) and judged > NOT_GOOD_NRMSE:
        bad.append(f"it misses the {which} data by up to {100 * judged:.1f} % of a signal's range (more than "
                   f"{100 * NOT_GOOD_NRMSE:g} %)")
    if math.isfinite(unexplained) and unexplained > NOT_GOOD_UNEXPLAINED:
        bad.append(f"it leaves {unexplained:.0f}× the squared error the sensors' noise explains (more than "
                   f"{NOT_GOOD_UNEXPLAINED:g}×)")
    commission = "commission the gains on the rig itself (`pneuservo tune --io`, docs/tuning.md)"
    if bad:
        return {"tunable": False, "level": "not good enough",
                "reason": " and ".join(bad) + "; gains tuned on it may fail on "
                          f"the rig. Look at the overlays, record more or other logs, or {commission}."}
    close = math.isfinite(held) and math.isfinite(fitted) and held <= GOOD_HELD_RATIO * fitted
    if math.isfinite(unexplained) and unexplained <= GOOD_UNEXPLAINED and close:
        return {"tunable": True, "level": "good",
                "reason": f"the fitted rig matches the logs to within their noise ({unexplained:.1f}× the noise "
                          f"floor, at most {GOOD_UNEXPLAINED:g}×) and does as well on the held-back data (worst NRMSE "
                          f"{100 * fitted:.2f} % fitted, {100 * held:.2f} % held back); tune on it."}
    why = []
    if not math.isfinite(unexplained):
        why.append("the logs carry no measurable noise to compare the error with")
    elif unexplained > GOOD_UNEXPLAINED:
        why.append(f"it leaves {unexplained:.0f}× the noise floor (more than {GOOD_UNEXPLAINED:g}×)")
    if not math.isfinite(held):
        why.append("nothing was held back to check it on")
    elif not close:
        why.append(f"its worst held-back NRMSE ({100 * held:.2f} %) is more than {GOOD_HELD_RATIO:g}× the fitted one "
                   f"({100 * fitted:.2f} %)")
    return {"tunable": True, "level": "usable",
            "reason": f"the worst {'held-back' if math.isfinite(held) else 'fitted'} NRMSE is {100 * judged:.2f} % (at most "
                      f"{100 * NOT_GOOD_NRMSE:g} %), but "
                      + "; ".join(why) + f". Tune on it, then {commission}."}


def _held_fixed(ident: Identification) -> list[dict[str, Any]]:
    """The fields held at their start value, with their value and why (:attr:`Identification.held`)."""
    out = []
    for name, reason in ident.held.items():
        obj: Any = ident.start
        for part in name.split("."):
            obj = getattr(obj, part, None)
        value = obj if isinstance(obj, (int, float)) and not isinstance(obj, bool) else None
        out.append({"field": name, "value": value, "reason": reason})
    return out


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
    blocks = int(np.unique(fit_blocks(ident)).size)
    floor = ident.noise_floor
    unexplained = ident.cost / floor if floor > 0 else math.nan  # NaN: logs without measurable noise
    fit_rate = 2.0 * ident.cost / max(pb.n_residuals, 1)
    held_rate = 2.0 * ident.held_cost / pb.n_held if pb.n_held else math.nan
    inflation = plausible_inflation(unexplained, fit_rate, held_rate)
    return {
        "verdict": verdict(unexplained, worst),
        "fields": rows,
        "held_fixed": _held_fixed(ident),
        "intervals": {"method": INTERVAL_METHOD, "nominal": 0.95, "blocks": blocks,
                      "quantile": interval_quantile(blocks),
                      "measured_coverage": {"inside": MEASURED_COVERAGE[0], "of": MEASURED_COVERAGE[1]}},
        "structure": {"chosen": ident.structure, "reason": ident.structure_reason,
                      "tried": list(ident.structures) or [{"name": ident.structure, "chosen": True}]},
        "unexplained": unexplained,
        "undetermined": [r["field"] for r in rows if r["status"] != "determined"],
        "logs": logs,
        "nrmse_worst": worst,
        "cost": {"start": ident.start_cost, "fitted": ident.cost, "held_back": ident.held_cost},
        "plausible": plausible_set(ident, rows, inflation),
        "residuals": int(ident.residuals.size),
        "stages": list(ident.stages),
        "optimiser": ident.message,
        "wall_time_s": ident.wall_time,
        "replayed_lane_runs": pb.lane_runs,
        "replayed_seconds": pb.simulated_seconds,
        "settings": {k: getattr(pb.settings, k) for k in ("holdout", "holdout_block", "starts", "refine",
                                                          "refine_evaluations", "max_evaluations",
                                                          "extended_evaluations", "seed")},
    }


def _percent(value: float) -> str:
    return f"{100 * value:.2f} %" if math.isfinite(value) else "–"


def _fmt(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "–"
    return f"{value:.4g}" + ("" if unit in ("-", "") else f" {unit}")


def intervals_note(intervals: dict[str, Any]) -> str:
    """What the report says of its intervals: how they are made and how often they held the truth when tested."""
    cov = intervals["measured_coverage"]
    blocks = intervals["blocks"]
    return (f"Approximate 95 % intervals: {intervals['method']}: ± {intervals['quantile']:.2f} σ (t with {blocks - 1} "
            f"degrees of freedom, {blocks} blocks). On seeded draws of pneuservo's own plant (a model that matches) "
            f"they held the true value in {cov['inside']} of {cov['of']} cases "
            f"({100 * cov['inside'] / max(cov['of'], 1):.0f} %, not quite the nominal 95 %); a model that does not "
            "match the rig makes them narrower than the real uncertainty.")


def report_markdown(report: dict[str, Any], rig_file: str = "") -> str:
    """The report as Markdown."""
    v = report["verdict"]
    headline = {"good": "good enough to tune on", "usable": "usable, with care",
                "not good enough": "NOT good enough to tune on"}[v["level"]]
    lines = ["# Identification report", "", f"**Verdict: {headline}.** {v['reason'][0].upper()}{v['reason'][1:]}", ""]
    if rig_file:
        lines += [f"Fitted rig: `{rig_file}` (load it with `--rig {rig_file}` in any command).", ""]
    st = report["structure"]
    lines += ["## Model structure", "",
              f"Chosen: **{st['chosen']}** ({st['reason']}).", "",
              "| structure | fields added | cost fitted | × noise | cost held back | worst NRMSE fitted | held back |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for row in st["tried"]:
        if "cost" not in row:
            continue
        added = ", ".join(f"`{f}`" for f in row["fields_added"]) or "–"
        lines.append(f"| {row['name']}{' (chosen)' if row['chosen'] else ''} | {added} | {row['cost']:.4g} | "
                     f"{row['unexplained']:.1f} | {_fmt(row['held_back_cost'], '')} | {_percent(row['nrmse_worst']['fit'])} | "
                     f"{_percent(row['nrmse_worst']['held'])} |")
    lines += [""]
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
              intervals_note(report["intervals"]), "",
              "| field | start | fitted | 95 % interval | ± | status |", "|---|---:|---:|---|---:|---|"]
    for row in report["fields"]:
        interval = f"{_fmt(row['low'], '')} … {_fmt(row['high'], row['unit'])}" if math.isfinite(row["low"]) else "–"
        pm = f"{100 * row['relative_half_width']:.1f} %" if math.isfinite(row["relative_half_width"]) else "–"
        status = row["status"]
        if row.get("confounded_with"):
            status += " (confounded with " + ", ".join(row["confounded_with"]) + ")"
        if row.get("reason"):
            status += f": {row['reason']}"
        if row.get("truncated"):
            ends = " and ".join({"low": "its lower", "high": "its upper"}[e] for e in row["truncated"])
            status += f"; interval truncated at {ends} allowed end"
        lines.append(f"| `{row['field']}` | {_fmt(row['start'], row['unit'])} | {_fmt(row['value'], row['unit'])} | "
                     f"{interval} | {pm} | {status} |")
    und = report["undetermined"]
    lines += ["", ("Not determined well by these logs: " + ", ".join(f"`{u}`" for u in und) + ". Their fitted values "
                   "are what the optimiser left; treat them as guesses, or add logs that excite them.")
              if und else "Every fitted field is determined to within "
              f"{100 * DETERMINED:.0f} % by these logs.", ""]
    if report["held_fixed"]:
        lines += ["## Held fixed", "", "Not fitted, kept at the starting rig's value:", "",
                  "| field | value | why |", "|---|---:|---|"]
        for row in report["held_fixed"]:
            value = "–" if row["value"] is None else f"{row['value']:.4g}"
            lines.append(f"| `{row['field']}` | {value} | {row['reason']} |")
        lines += [""]
    pl = report["plausible"]
    lines += ["## Plausible rigs", "",
              f"`plausible` in the JSON report: the fitted fields with a covariance (log fields in ln(value)) "
              f"{pl['inflation']:.3g}× wider than the fit's own, from which robust tuning draws rigs "
              "(docs/identify.md).", ""]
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
