"""The prediction file ``pneuservo tune`` writes beside its gains (``prediction.json``), and a run measured against it.

:func:`load_prediction` reads and checks the file; :func:`prediction_comparison` says whether a
run's measured RMS error lies inside, above or below the range predicted for its scenario
(``pneuservo run --io … --gains DIR/gains.toml``: docs/realtime.md, docs/tuning.md).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..params import ParameterError, check_count, check_number, read_user_text

__all__ = ["load_prediction", "prediction_entry", "prediction_reference_warning", "prediction_comparison",
           "PREDICTION_SCHEMA"]


#: the ``schema`` of the prediction file ``pneuservo tune`` writes beside its gains (``prediction.json``)
PREDICTION_SCHEMA = "pneuservo.prediction"
_RANGES = ("rms_error_mm", "chatter_v", "saturation")  # predicted figures: {"fitted", "low", "high"} each


def _number_or_null(name: str, value: Any, lo: float, unit: str, null: str, lo_open: bool = False) -> float | None:
    """``value`` as a float by :func:`~pneuservo.params.check_number` over ``[lo, inf)`` (``(lo, inf)`` with
    ``lo_open``), or None for JSON null (the error says what a null means)."""
    if value is None:
        return None
    try:
        return check_number(name, value, lo, math.inf, unit, lo_open=lo_open)
    except ParameterError as exc:
        raise ParameterError(f"{exc} (or null: {null})") from None


def _prediction_range(value: Any, where: str) -> dict[str, float | None]:
    """``{"fitted", "low", "high"}``: numbers >= 0, or None where the predicting runs failed (JSON null)."""
    if not isinstance(value, dict):
        raise ParameterError(f"{where}: expected an object with fitted, low, high")
    out: dict[str, float | None] = {}
    for key in ("fitted", "low", "high"):
        if key not in value:
            raise ParameterError(f"{where}: missing key {key!r}")
        out[key] = _number_or_null(f"{where}.{key}", value[key], 0.0, "", "a failed run")
    if out["low"] is not None and out["high"] is not None and not out["low"] <= out["high"]:
        raise ParameterError(f"{where}: low = {out['low']!r} lies above high = {out['high']!r}")
    return out


def _prediction_scenarios(value: Any, where: str) -> dict[str, dict[str, Any]]:
    if value is None and where == "shipped_scenarios":  # a study without the shipped gains' runs
        return {}
    if not isinstance(value, dict):
        raise ParameterError(f"{where}: expected an object of scenario name -> predicted figures")
    out = {}
    for name, entry in value.items():
        w = f"{where}.{name}"
        if not isinstance(entry, dict):
            raise ParameterError(f"{w}: expected an object with rms_error_mm, chatter_v, amplitude_m, offset_m")
        if "rms_error_mm" not in entry:
            raise ParameterError(f"{w}: missing key 'rms_error_mm'")
        e: dict[str, Any] = {k: _prediction_range(entry[k], f"{w}.{k}") for k in _RANGES if k in entry}
        for key in ("amplitude_m", "offset_m"):  # null: a reference without one
            e[key] = _number_or_null(f"{w}.{key}", entry.get(key), -math.inf, "m", "a reference without one")
        e["mass_estimate_start_kg"] = _number_or_null(f"{w}.mass_estimate_start_kg", entry.get("mass_estimate_start_kg"),
                                                      0.0, "kg", "a controller without a mass estimate", lo_open=True)
        out[str(name)] = e
    return out


def load_prediction(path: str | Path, controller: str | None = None) -> dict[str, Any]:
    """Read and check the prediction file ``pneuservo tune`` writes beside its gains (``prediction.json``).

    Layout (JSON)::

        {"schema": "pneuservo.prediction", "schema_version": 1, "controller": "apc", "rigs": 5,
         "scenarios": {"position_adaptive": {"rms_error_mm": {"fitted": 0.38, "low": 0.30, "high": 0.55},
                                             "chatter_v": {...}, "amplitude_m": 0.019, "offset_m": 0.0254}},
         "shipped_scenarios": {... the same, for the shipped gains ...}}

    ``scenarios`` holds the tuned gains' predicted figures on the fitted rig and their range
    over the ``rigs`` rigs of the study (``saturation`` as well); a figure is null where its
    runs failed; ``mass_estimate_start_kg`` is where the predicting runs started the controller's
    mass estimate; ``model_verdict`` is the verdict of the fit tuned on (``"not good enough"``: the
    comparison says the range is no bound); ``chatter_v``, ``saturation``, ``amplitude_m``,
    ``offset_m``, ``mass_estimate_start_kg``, ``model_verdict`` and ``shipped_scenarios`` may be
    missing or null, other keys are ignored. ``controller`` (the gains file's) must match the
    prediction's.

    Raises
    ------
    ParameterError
        The file is missing, not JSON or not a prediction (one line naming the file and the key).
    """

    p = Path(path)
    text = read_user_text(p, "file", f"--prediction {p}", "a JSON file")
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ParameterError(f"prediction {p}: not a readable JSON file ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise ParameterError(f"--prediction {p}: arrays or tables nested too deeply for a prediction file") from None
    try:
        if not isinstance(data, dict) or data.get("schema") != PREDICTION_SCHEMA:
            got = data.get("schema") if isinstance(data, dict) else type(data).__name__
            raise ParameterError(f"schema = {got!r}: expected {PREDICTION_SCHEMA!r} (the prediction.json of "
                                 "pneuservo tune)")
        version = data.get("schema_version")
        if isinstance(version, bool) or version != 1:
            raise ParameterError(f"schema_version = {version!r}: this pneuservo reads version 1")
        ctrl = data.get("controller")
        if not isinstance(ctrl, str) or not ctrl:
            raise ParameterError(f"controller = {ctrl!r}: expected the controller's name (apc, pid, ...)")
        rigs = data.get("rigs", 1)
        rigs = check_count("rigs", rigs, 1, math.inf)
        if "scenarios" not in data:
            raise ParameterError("missing key 'scenarios'")
        verdict = data.get("model_verdict")
        if verdict is not None and not isinstance(verdict, str):
            raise ParameterError(f"model_verdict = {verdict!r}: expected the fit's verdict (a string: good, usable, "
                                 "not good enough) or null")
        out = {"path": str(p), "controller": ctrl, "rigs": rigs, "model_verdict": verdict,
               "scenarios": _prediction_scenarios(data["scenarios"], "scenarios"),
               "shipped_scenarios": _prediction_scenarios(data.get("shipped_scenarios", {}), "shipped_scenarios")}
    except ParameterError as exc:
        raise ParameterError(f"prediction {p}: {exc}") from None
    if controller is not None and controller != ctrl:
        raise ParameterError(f"prediction {p}: controller = {ctrl!r}, but the gains are for {controller!r}; the "
                             "prediction belongs to other gains")
    return out


def prediction_entry(prediction: dict[str, Any], scenario) -> dict[str, Any] | None:
    """The predicted figures of ``scenario`` (matched by its name, as ``pneuservo tune`` names its scenarios), or None."""
    return prediction["scenarios"].get(scenario.name)


def _mm(value_m: float) -> str:
    return f"{value_m * 1e3:.3f} mm"


def prediction_reference_warning(prediction: dict[str, Any], scenario) -> str | None:
    """A one-line warning when ``scenario``'s reference amplitude or offset differ from the prediction's, or None."""
    entry = prediction_entry(prediction, scenario)
    if entry is None:
        return None
    ref = scenario.reference
    differs = []
    for key, attr in (("amplitude_m", "amplitude"), ("offset_m", "offset")):
        want, have = entry.get(key), getattr(ref, attr, None)
        if want is not None and have is not None and not abs(have - want) <= 1e-9 + 1e-6 * abs(want):
            differs.append(f"{attr} {_mm(have)} (predicted for {_mm(want)})")
    if not differs:
        return None
    return (f"warning: scenario {scenario.name!r} runs with reference {', '.join(differs)}: the prediction "
            f"{prediction['path']} is for another reference, the comparison may not hold")


def _fmt(v: float) -> str:
    return f"{v:.2f}" if v >= 0.1 else f"{v:.3g}"


def _other_mass_start(entry: dict[str, Any], scenario) -> dict[str, float] | None:
    """``{"predicted", "run"}`` (kg) when the predicting runs started the controller's mass estimate more than 1 %
    away from where this run of ``scenario`` starts it (a set-up that states its payload, a model study that did
    not), else None (also when either is unknown)."""
    from ..sim.rig_defaults import mass_estimate_start

    predicted, run = entry.get("mass_estimate_start_kg"), mass_estimate_start(scenario)
    if predicted is None or run is None or abs(run - predicted) <= 0.01 * predicted:
        return None
    return {"predicted": float(predicted), "run": float(run)}


def prediction_comparison(prediction: dict[str, Any], scenario, metrics: dict[str, Any] | None) -> dict[str, Any]:
    """The measured RMS error of a run of ``scenario`` against the prediction (the summary's ``prediction`` entry).

    Returns a dict with ``file``, ``scenario``, ``found``, and when found ``predicted``
    (the tuned gains' figures), ``shipped`` (the shipped gains', if predicted),
    ``measured_rms_error_mm``, ``verdict`` (``inside``, ``above``, ``below``; None without a
    measurement) and ``line``, the one line the command prints.
    """
    name = scenario.name
    out: dict[str, Any] = {"file": prediction["path"], "scenario": name}
    entry = prediction_entry(prediction, scenario)
    if entry is None:
        names = ", ".join(sorted(prediction["scenarios"])) or "none"
        out.update(found=False, line=f"prediction {prediction['path']}: no prediction for scenario {name!r} "
                   f"(it predicts {names}); no comparison")
        return out
    r = entry["rms_error_mm"]
    out.update(found=True, predicted=entry, shipped=prediction["shipped_scenarios"].get(name),
               rigs=prediction["rigs"], warning=prediction_reference_warning(prediction, scenario))
    start = _other_mass_start(entry, scenario)
    if start is not None:
        out["mass_estimate_start_kg"] = start
    low, high, fitted = r["low"], r["high"], r["fitted"]
    fit = f"fitted rig {_fmt(fitted)} mm" if fitted is not None else "the fitted rig's run failed"
    rms = None if not metrics or metrics.get("unit") != "m" else metrics.get("rms_error")
    if low is None:
        out.update(measured_rms_error_mm=None if rms is None else float(rms) * 1e3, verdict=None,
                   line=f"prediction {prediction['path']}: every predicting run of scenario {name!r} failed; no "
                        "predicted range to compare with")
        return out
    # high null: a rig of the set failed (an unbounded error), so the range is open above
    if high is None:
        rng = f"{_fmt(low)} mm or more ({fit})"
    elif high == low:  # a prediction on one rig: no range
        rng = f"{_fmt(low)} mm (one rig, no range: tune --robust gives one)"
    else:
        rng = f"{_fmt(low)}-{_fmt(high)} mm ({fit})"
    if rms is None or not np.isfinite(rms):
        out.update(measured_rms_error_mm=None, verdict=None,
                   line=f"no measured RMS error (the run is too short for its metrics window): no comparison with "
                        f"the predicted {rng}")
        return out
    mm = float(rms) * 1e3
    out["measured_rms_error_mm"] = mm
    head = f"measured {_fmt(mm)} mm RMS"
    # a model identify judged not good enough to tune on predicts no bound, whichever way the run falls
    poor = prediction.get("model_verdict") == "not good enough"
    no_bound = ("; the model is one identify judged not good enough to tune on, so its range is no bound: "
                "commission the gains on the rig (tune --io --gains, docs/tuning.md)") if poor else ""
    # the predicting runs started the controller's mass estimate elsewhere: the range is for those runs, so a run
    # outside it says nothing of the model
    other_start = "" if start is None else (
        f"; predicted with the mass estimate starting at {start['predicted']:.3g} kg, this run starts it at "
        f"{start['run']:.3g} kg: the range is for other runs (docs/tuning.md, \"A set-up that carries a payload\")")
    slack = 1e-9 * mm  # the same run repeated: equal up to rounding, not outside
    if high is not None and mm > high + slack:
        out["verdict"] = "above"
        out["line"] = (f"{head}: ABOVE the predicted {rng}{other_start}{no_bound}" if start is not None else
                       f"{head}: ABOVE the predicted {rng}: the model of the rig misses something"
                       + (" (identify judged it not good enough to tune on)" if poor else "")
                       + "; tune on the rig (tune --io, docs/tuning.md)")
    elif mm < low - slack:
        out["verdict"] = "below"
        out["line"] = (f"{head}: below the predicted {rng}: the rig tracks better than its model predicts"
                       f"{other_start}{no_bound}")
    else:
        out["verdict"] = "inside"
        out["line"] = f"{head}: inside the predicted {rng}{other_start}{no_bound}"
    return out
