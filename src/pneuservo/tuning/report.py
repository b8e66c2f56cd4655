"""What ``pneuservo tune`` writes: the gains file, the study's figures and the comparison table.

* ``gains.toml`` — the tuned gains (:mod:`pneuservo.control.gains_file`): the gains and settings
  the study's runs used (the rig's starting ones, or a scenario file's own ``[apc]`` values where
  they won over those) with the tuned values in them, so that ``--gains gains.toml`` with the same
  rig and scenario runs exactly what the study judged; a value the scenarios of the set used
  differently is left out (each keeps its own, as in the study), and so are the rig-scaled settings
  that hold the rig's own values (each run takes them from its rig: a set-up whose rig file states
  a payload starts the mass estimate there);
* ``tune_history.png`` — every trial's cost and the best so far;
* ``tune_importance.png`` — Optuna's parameter importances (fANOVA), when the study has them;
* ``tune_summary.md`` / ``tune_summary.json`` — shipped, starting and tuned gains; per scenario the
  cost and RMS error of each (means over the rig set), a row per rig of the set (RMS in mm, chatter,
  saturation, the rig labelled ``fitted`` for a fit's set), the tuned gains' predicted range (min–max
  RMS over the set, and the fitted rig's), the worst rig and any rejected run;
* ``prediction.json`` — the predicted RMS error, chatter and saturation on the real rig per scenario
  (the fitted rig's figure and the set's range; :func:`prediction`), for the
  tuned gains and the shipped ones, written when the comparison ran;
* ``model_rig.toml`` — the rig a simulated study tuned on (not written by a study on the rig):
  commissioning these gains (``tune --io --gains``) checks its candidates on it in the scenarios it
  does not measure (:func:`~pneuservo.tuning.commission.model_beside`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..control.gains_file import GainsFile
from .commission import MODEL_RIG_FILE, MODEL_SET_FILE

__all__ = ["OUTPUT_FILES", "tuned_gains_file", "commission_lines", "history_figure", "importance_figure", "summary", "prediction",
           "render_summary",
           "write_outputs"]

#: every file a study may write in its output folder (checked before it runs; the journal must be none of them)
OUTPUT_FILES = ("gains.toml", "tune_history.png", "tune_importance.png", "tune_summary.md", "tune_summary.json",
                "prediction.json", MODEL_RIG_FILE, MODEL_SET_FILE)


def tuned_gains_file(result: Any) -> GainsFile:
    """The tuned gains of ``result`` as a complete gains file for its rig (module docstring)."""
    from ..params import deep_merge, to_dict
    from ..sim.rig_defaults import rig_gains, rig_settings

    tuned = result.values["tuned"]
    cfg = result.config
    note = (f"pneuservo tune: study {cfg.name!r}, trial {result.outcome.best_trial}, cost {result.outcome.best_cost:.6g} "
            f"over {', '.join(result.scenario_names)}" if cfg is not None else "pneuservo tune")
    m = getattr(result, "measured", None) or {}
    if "kept" in m:
        note = (f"pneuservo tune --io: kept {m['kept']} (measured cost {m['kept_cost']:.6g}; shipped gains measured "
                f"{m['shipped_cost']:.6g}) over {', '.join(result.scenario_names)}")
    scenarios = result.objective.scenarios
    if result.controller == "apc":
        # a trial's run: the rig's defaults, under the scenario's own [apc] tables, under the trial's values
        base = {"gains": to_dict(rig_gains(result.rig)), "settings": dict(rig_settings(result.rig))}
        runs = [deep_merge(base, sc.apc) for sc in scenarios]
        # the rig-scaled settings every run holds at its rig's own value (a set-up's rig has its own: its payload)
        # are not written: each run takes them from its rig, so the file on the rig tuned on runs what the study
        # judged, and on a set-up whose rig file states a payload the mass estimate starts there
        rigs_values = [rig_settings(r) for r in (result.rig, *getattr(result, "scenario_rigs", ()))]
        tuned_names = {d.name for d in result.space}
        rigs_own = {k for k in base["settings"] if k not in tuned_names
                    and all(any(run["settings"].get(k) == rv[k] for rv in rigs_values) for run in runs)}
        tables = _common_values(runs, ("gains", "settings"))
        for d in result.space:
            tables[d.section][d.name] = float(tuned[d.name])
        from .objective import tied_gains

        tables = tied_gains(tables, getattr(result.objective, "ties", ()), None)
        left = _left(tables, {"gains": base["gains"],
                              "settings": {k: v for k, v in base["settings"].items() if k not in rigs_own}})
        settings = {k: v for k, v in tables["settings"].items() if k not in rigs_own}
        return GainsFile("apc", gains=tables["gains"], settings=settings, note=note + left)
    from ..control.baselines import BASELINE_GAINS

    base = {"baseline": to_dict(BASELINE_GAINS[result.controller]())}
    tables = _common_values([deep_merge(base, {"baseline": sc.baseline}) for sc in scenarios], ("baseline",))
    tables["baseline"].update({d.name: float(tuned[d.name]) for d in result.space})
    return GainsFile(result.controller, baseline=tables["baseline"], note=note + _left(tables, base))


def _common_values(runs: list[dict], sections: tuple[str, ...]) -> dict[str, dict]:
    """Per section, the values every scenario's runs used alike. A value the scenarios set differently
    is left out, so that each scenario keeps its own when the file is loaded on it (as in the study);
    a value written would override the scenario's and change what the study measured."""
    out: dict[str, dict] = {}
    for sec in sections:
        first = runs[0].get(sec, {}) if runs else {}
        out[sec] = {k: v for k, v in first.items() if all(k in r.get(sec, {}) and r[sec][k] == v for r in runs[1:])}
    return out


def _left(tables: dict[str, dict], base: dict[str, dict]) -> str:
    """The note's words on the defaults left to each scenario (they differ between the scenarios)."""
    left = [f"{sec}.{k}" for sec, table in base.items() for k in table if k not in tables[sec]]
    return f"; left to each scenario: {', '.join(left)}" if left else ""


def history_figure(result: Any):
    """Cost of every finished trial (dots) and the best so far (line), log scale."""
    import numpy as np
    from matplotlib.figure import Figure

    from .objective import FAIL_COST

    h = np.array(result.outcome.history, dtype=float).reshape(-1, 2)
    fig = Figure(figsize=(8, 4.2), layout="constrained")
    ax = fig.add_subplot()
    if len(h):
        ok = h[:, 1] < FAIL_COST
        ax.scatter(h[ok, 0], h[ok, 1], s=9, alpha=0.5, label="trial")
        if (~ok).any():
            ax.scatter(h[~ok, 0], np.full((~ok).sum(), FAIL_COST), s=12, marker="x", color="tab:red",
                       label=f"failed (cost {FAIL_COST:g})")
        ax.step(h[:, 0], np.minimum.accumulate(h[:, 1]), where="post", color="k", lw=1.5, label="best so far")
    shipped = result.comparison.get("shipped", {}).get("cost")
    if shipped is not None and math.isfinite(shipped):
        ax.axhline(shipped, color="tab:orange", ls="--", lw=1, label=f"shipped gains ({shipped:.4g})")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost (RMS error / p-p + penalties)")
    ax.set_title(f"{result.controller}: optimisation history ({result.outcome.trials_done} trials)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return fig


def importance_figure(result: Any):
    """Optuna's parameter importances as horizontal bars (None if the study has none)."""
    from matplotlib.figure import Figure

    imp = result.outcome.importances
    if not imp:
        return None
    names = sorted(imp, key=imp.get)
    fig = Figure(figsize=(7, 0.35 * len(names) + 1.4), layout="constrained")
    ax = fig.add_subplot()
    ax.barh(names, [imp[n] for n in names], color="tab:blue")
    ax.set_xlabel("importance (fANOVA, share of the cost's variance)")
    ax.set_title(f"{result.controller}: parameter importance")
    ax.grid(True, axis="x", alpha=0.3)
    return fig


def _unit(controller: str, name: str, section: str) -> str:
    import dataclasses

    from ..control import ApcGains, ApcSettings
    from ..control.baselines import BASELINE_GAINS

    cls = (ApcGains if section == "gains" else ApcSettings) if controller == "apc" else BASELINE_GAINS[controller]
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get("unit", "")
    return ""


def summary(result: Any) -> dict[str, Any]:
    """Everything the report shows, as plain data (the JSON file)."""
    o = result.outcome
    cfg = result.config
    return {
        "controller": result.controller, "rig": result.rig_note,
        "study": None if cfg is None else {"name": cfg.name, "storage": cfg.storage, "sampler": cfg.sampler,
                                           "seed": cfg.seed, "population": cfg.population, "trials": cfg.trials},
        "scenarios": list(result.scenario_names), "weights": list(result.objective.weights),
        "rigs": len(result.objective.rigs), "rig_set": getattr(result, "rig_set", "") or "the rig alone",
        "rig_labels": [result.objective.rig_label(r) for r in range(len(result.objective.rigs))],
        "chatter_limits": (None if result.objective.chatter_limits is None else
                           [list(row) for row in result.objective.chatter_limits]),
        "rms_limits": (None if getattr(result.objective, "rms_limits", None) is None else
                       [list(row) for row in result.objective.rms_limits]),
        "aggregate": result.objective.aggregate,
        "percentile": result.objective.percentile,
        "best": {"trial": o.best_trial, "cost": o.best_cost},
        "trials_done": o.trials_done, "trials_this_run": o.trials_this_run,
        "wall_time_s": o.wall_time, "calibration_s": result.calibration_seconds, "simulated_s": o.simulated_time,
        "optuna_s": o.optuna_seconds, "evaluation_s": o.simulation_seconds,
        "trials_per_minute": 60.0 * o.trials_this_run / o.wall_time if o.wall_time > 0 and o.trials_this_run else None,
        "space": [{"name": d.name, "section": d.section, "lo": d.lo, "hi": d.hi, "log": d.log,
                   "unit": _unit(result.controller, d.name, d.section)} for d in result.space],
        "values": result.values, "comparison": result.comparison, "importances": o.importances,
        "measured_on_rig": getattr(result, "measured", {}) or None,
        "warnings": list(getattr(result, "warnings", []) or []),
        "prediction": _prediction_or_none(result),
    }


def _prediction_or_none(result: Any) -> dict[str, Any] | None:
    if not (result.comparison and "tuned" in result.comparison) or getattr(result, "measured", None):
        return None
    return prediction(result)


def prediction(result: Any) -> dict[str, Any]:
    """What the tuned gains (and the shipped ones) are predicted to do on the real rig, from the comparison.

    ``{"schema": "pneuservo.prediction", "schema_version": 1, "controller", "rigs": <count>,
    "scenarios": {name: {"rms_error_mm": {"fitted", "low", "high"}, "chatter_v": {...},
    "saturation": {...}, "amplitude_m", "offset_m", "mass_estimate_start_kg"}}, "shipped_scenarios": {... the same
    for the shipped gains}}``: ``fitted`` the figure on rig 0 (the fitted rig, or the rig itself), ``low`` and
    ``high`` the min and max over the prediction set (``result.prediction_set``: the fitted rig and fresh
    draws from its fit) or, without one, over the rigs tuned on (mm, V per sample, share of samples); a
    failed run's figure is None (JSON null). Also ``"rig_set"`` (which rigs), ``"rig_labels"``,
    ``"rejected"`` per gain set (on those rigs) and ``"model_verdict"`` (the fit's verdict, or None).
    """
    from ..params import ParameterError
    from ..sim.rig_defaults import mass_estimate_start

    if not result.comparison:
        raise ParameterError("prediction: the study ran without --compare (the prediction needs the comparison runs)")
    ps = result.prediction_set
    c = result.comparison if ps is None else ps["comparison"]

    m_searched = any(d.name == "m_init" and d.section == "settings" for d in result.space)

    def table(label: str) -> dict[str, Any]:
        out = {}
        values = result.values.get(label, {})
        for sc, p in zip(result.objective.scenarios, c[label]["per_scenario"]):
            entry: dict[str, Any] = {}
            for key, src in (("rms_error_mm", "rms_error_mm"), ("chatter_v", "chatter"), ("saturation", "saturation")):
                vals = [q[src] for q in p["per_rig"]]
                fitted = vals[0]
                entry[key] = {"fitted": fitted, "low": min(vals), "high": max(vals)}
            ref = sc.reference
            entry["amplitude_m"] = float(getattr(ref, "amplitude", math.nan))
            entry["offset_m"] = float(getattr(ref, "offset", math.nan))
            # where the runs started m̂: the gain set's own m_init where the study searched it (--param m_init=…),
            # else the scenario's (the rig's moving mass plus payload)
            start = mass_estimate_start(sc)
            if start is not None and m_searched and "m_init" in values:
                start = float(values["m_init"])
            entry["mass_estimate_start_kg"] = start
            out[p["scenario"]] = entry
        return out

    labels = (ps["rig_labels"] if ps is not None else
              [result.objective.rig_label(r) for r in range(len(result.objective.rigs))])
    return {"schema": "pneuservo.prediction", "schema_version": 1, "controller": result.controller,
            "rigs": len(labels), "rig_set": ps["rig_set"] if ps is not None else result.rig_set or "the rig alone",
            "rig_labels": list(labels), "model_verdict": result.model_verdict,
            "scenarios": table("tuned"), "shipped_scenarios": table("shipped") if "shipped" in c else None,
            "rejected": {k: list(v.get("rejected", [])) for k, v in c.items()}}


def render_summary(result: Any) -> str:
    """The Markdown report: gains shipped / start / tuned, and the cost and RMS per scenario."""
    s = summary(result)
    lines = [f"# Tuning: {s['controller']}", ""]
    st = s["study"]
    if st:
        lines.append(f"Study `{st['name']}` ({st['sampler']}, seed {st['seed']}, population {st['population']}), "
                     f"{s['trials_done']} trials finished ({s['trials_this_run']} in this run, "
                     f"{s['wall_time_s']:.1f} s wall; Optuna {s['optuna_s']:.2f} s, evaluation "
                     f"{s['evaluation_s']:.1f} s). Best: trial {s['best']['trial']}, cost {s['best']['cost']:.5g}.")
    agg = f" (trial cost: {s['aggregate']}" + (f", p{s['percentile']:g})" if s["aggregate"] == "percentile" else ")")
    where = s["rig_set"] + (agg if s["rigs"] > 1 else "")
    lines += ["", f"Scenarios: {', '.join(s['scenarios'])}, on {where}. {s['rig']}".rstrip(), ""]
    for w in s.get("warnings") or []:
        lines += [f"**Warning:** {w}", ""]
    m = s.get("measured_on_rig")
    if m:
        lines += commission_lines(m) + [""]
    # commissioning on the rig: the shipped gains are the rig's starting ones, the study starts from the given file
    head = ("| gain | unit | box | shipped (as `run` uses them) | given / first trial | kept |" if m and "kept" in m
            else "| gain | unit | box | shipped | start (rig) | tuned |")
    lines += ["## Gains", "", head, "|---|---|---|---|---|---|"]
    v = s["values"]
    for d in s["space"]:
        lines.append(f"| {d['name']} | {d['unit']} | {d['lo']:.3g} – {d['hi']:.3g}{'' if d['log'] else ' (linear)'} | "
                     f"{v['shipped'][d['name']]:.4g} | {v['start'][d['name']]:.4g} | {v['tuned'][d['name']]:.4g} |")
    c = s["comparison"]
    if c:
        labels = [k for k in ("shipped", "start", "tuned") if k in c]
        lines += ["", "## Cost and RMS error per scenario", "",
                  "RMS error over the steady-state window as % of the reference's peak-to-peak (mm in brackets) and "
                  "the mean |Δu| per sample of both valves (chatter); cost = that share + 0.05 · chatter + 0.2 · "
                  "saturated share (docs/tuning.md).", "",
                  "| scenario | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|"]
        for i, name in enumerate(s["scenarios"]):
            cells = []
            for k in labels:
                p = c[k]["per_scenario"][i]
                cells.append(f"{100 * p['rms_norm']:.3f} % ({p['rms_error_mm']:.3f} mm), chatter "
                             f"{p.get('chatter', math.nan):.3f} V")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("| **cost** | " + " | ".join(f"**{c[k]['cost']:.5g}**" for k in labels) + " |")
        lines.append("| worst rig | " + " | ".join(f"{c[k]['worst_rig']['label']} ({c[k]['worst_rig']['cost']:.4g})"
                                                 for k in labels) + " |")
        lines += _rejections(c, labels)
        lines += _per_rig(s, c, labels)
        if s.get("prediction"):
            lines += _predicted(s["prediction"], s["scenarios"])
    if s["importances"]:
        lines += ["", "## Parameter importance", ""]
        lines += [f"- {k}: {val:.3f}" for k, val in sorted(s["importances"].items(), key=lambda kv: -kv[1])]
    lines += ["", "Files: gains.toml (pass it as `--gains` to simulate, reproduce, robustness, run), "
              "tune_history.png, tune_importance.png, tune_summary.json, prediction.json.", ""]
    return "\n".join(lines)


def commission_lines(m: dict[str, Any]) -> list[str]:
    """The commissioning result on the rig (``result.measured`` of :func:`~pneuservo.tuning.commission.tune_on_rig`) as
    Markdown: which gains were kept and, per scenario, the shipped gains' figures beside the kept ones'."""
    trust = m.get("trust_factor")
    where = f" (boxes ×/÷ {trust:g} about the given gains)" if trust else ""
    lines = [f"Commissioned on the rig{where}: the shipped gains (as a plain `pneuservo run` uses them) measured "
             f"cost {m['shipped_cost']:.5g}, the best trial {m['best_trial_cost']:.5g}; {m.get('qualified', 0)} of "
             f"{len(m.get('candidates', []))} trials qualified (no scenario worse than the shipped gains by more than "
             f"{100 * (m.get('rms_factor', 1.1) - 1):.0f} % RMS, no failure they did not have, no more chatter); "
             f"gains.toml holds the {m['written']} gains ({m.get('kept', m['written'])}, cost "
             f"{m.get('kept_cost', math.nan):.5g}).", ""]
    rows = m.get("per_scenario") or []
    if rows:
        lines += ["| scenario | shipped RMS (mm) | kept RMS (mm) | shipped chatter (V) | kept chatter (V) |",
                  "|---|---|---|---|---|"]
        for r in rows:
            a, b = r["shipped"], r["kept"]
            lines.append(f"| {r['scenario']} | {_fig(a, 'rms_error_mm', '.3f')} | {_fig(b, 'rms_error_mm', '.3f')} | "
                         f"{_fig(a, 'chatter', '.4f')} | {_fig(b, 'chatter', '.4f')} |")
    trials = [c for c in m.get("candidates") or [] if c.get("figures")]
    if trials:
        names = [f["scenario"] for f in trials[0]["figures"]]
        lines += ["", "Every trial measured (RMS mm / chatter V per scenario):", "",
                  "| trial | " + " | ".join(names) + " | cost | qualifies |",
                  "|---|" + "---|" * len(names) + "---|---|"]
        for c in trials:
            figs = " | ".join(f"{_fig(f, 'rms_error_mm', '.3f')} / {_fig(f, 'chatter', '.4f')}" for f in c["figures"])
            verdict = "yes" if c["qualifies"] else "no: " + "; ".join(c["objections"])
            kept = " (kept)" if m.get("kept") == f"trial {c['trial']}" else ""
            lines.append(f"| {c['trial']}{kept} | {figs} | {c['cost']:.5g} | {verdict} |")
    return lines


def _fig(run: dict[str, Any], key: str, fmt: str) -> str:
    return "failed" if run.get("failed") else format(run[key], fmt)


def _num(x: Any, fmt: str) -> str:
    return "failed" if x is None or not math.isfinite(x) else format(x, fmt)


def _rejections(c: dict, labels: list[str]) -> list[str]:
    lines = []
    for k in labels:
        rej = c[k].get("rejected") or []
        if rej:
            lines.append(f"- **{k} rejected** (cost {c[k]['cost']:g}): " + "; ".join(rej))
    if lines:
        lines = ["", "A trial with a failed run or a run over its chatter limit on any rig costs 10 as a whole "
                 "(docs/tuning.md):", ""] + lines
    return lines


def _per_rig(s: dict, c: dict, labels: list[str]) -> list[str]:
    """A row per rig of the set and scenario: RMS (mm), chatter and saturation of each gain set."""
    lines = ["", "## Per rig", "", "RMS error (mm) / chatter (V per sample) / saturated share, on each rig of the set"
             + (" (rig 0 is the one fitted; the others are drawn from the fit's plausible set)."
                if s["rig_labels"] and s["rig_labels"][0] == "fitted" else "."), "",
             "| scenario | rig | " + " | ".join(labels) + " |", "|---|---" + "|---" * len(labels) + "|"]
    for i, name in enumerate(s["scenarios"]):
        for r, rig_label in enumerate(s["rig_labels"]):
            cells = []
            for k in labels:
                p = c[k]["per_scenario"][i]["per_rig"][r]
                mark = " **rejected**" if p.get("rejected") else ""
                cells.append(f"{_num(p['rms_error_mm'], '.3f')} / {_num(p['chatter'], '.3f')} / "
                             f"{_num(p['saturation'], '.3f')}{mark}")
            lines.append(f"| {name} | {rig_label} | " + " | ".join(cells) + " |")
    return lines


def _predicted(pred: dict, names: list[str]) -> list[str]:
    """The prediction (:func:`prediction`) as a Markdown table."""
    first = pred["rig_labels"][0] if pred["rig_labels"] else "rig 0"
    lines = ["", "## Predicted range on the real rig", "",
             f"RMS error (mm) of the tuned gains: {first} rig and min – max over {pred['rig_set']} "
             "(prediction.json; a real rig outside the range is one the set did not cover).", "",
             f"| scenario | tuned, {first} | tuned, range | shipped, {first} | shipped, range |", "|---|---|---|---|---|"]
    for name in names:
        cells = []
        for key in ("scenarios", "shipped_scenarios"):
            entry = (pred.get(key) or {}).get(name)
            if entry is None:
                cells += ["–", "–"]
                continue
            r = entry["rms_error_mm"]
            cells += [_opt(r["fitted"]), f"{_opt(r['low'])} – {_opt(r['high'])}"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _opt(x: Any) -> str:
    return "failed" if x is None else _num(x, ".3f")


def write_outputs(result: Any, out: Path, overwrite: bool = False) -> list[Path]:
    """Write the files of the module docstring into ``out`` (checked by the caller beforehand)."""
    from ..control.gains_file import save_gains
    from ..files import save_figure, write_json, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [save_gains(tuned_gains_file(result), out / "gains.toml", overwrite=overwrite),
             save_figure(history_figure(result), out / "tune_history.png", overwrite)]
    fig = importance_figure(result)
    if fig is not None:
        files.append(save_figure(fig, out / "tune_importance.png", overwrite))
    files.append(write_text(out / "tune_summary.md", render_summary(result), overwrite))
    files.append(write_json(out / "tune_summary.json", summary(result), overwrite))
    pred = _prediction_or_none(result)
    if pred is not None:
        files.append(write_json(out / "prediction.json", pred, overwrite))
    if not getattr(result, "measured", None) and result.rig is not None:
        from ..plant.rig_params import save_rig, save_rigs

        # the rigs a simulated study judged on: commissioning these gains checks its candidates on them
        files.append(save_rig(result.rig, out / MODEL_RIG_FILE, overwrite=overwrite))
        # written even when empty (a study on one rig), so it never stays behind from an earlier study in OUT
        files.append(save_rigs(tuple(result.objective.rigs[1:]), out / MODEL_SET_FILE, overwrite=overwrite))
    return files
