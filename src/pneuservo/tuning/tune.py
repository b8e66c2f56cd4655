"""``pneuservo tune``: gains for the user's rig, end to end.

1. the rig (the user's ``rig.toml``, or one fitted from their logs by ``pneuservo identify``)
   and, in robust mode, the rigs of its set (:func:`tuning_rigs`): the rig itself first, then rigs
   the fit leaves plausible (:func:`~pneuservo.sim.rig_sampling.plausible_rigs`, from the
   ``plausible`` table of the fit's ``<rig>.report.json``: :func:`load_plausible`) or, without a
   fit, rigs drawn around it (:func:`~pneuservo.sim.rig_sampling.rigs_around`);
2. each rig's deadband calibration with the rig-aware programme
   (:func:`~pneuservo.sim.rig_defaults.calibration_scenario`; the paper's controller only);
3. the scenario set moved to the rig (:func:`~pneuservo.sim.rig_defaults.rig_scenario`, with an
   optional reference amplitude and offset: :func:`tuning_scenarios`), the cost of
   :mod:`~pneuservo.tuning.objective`, and each run's chatter and RMS limits, measured with the
   starting gains on every rig and scenario (:func:`measure_limits`);
4. the study (:func:`~pneuservo.tuning.study.run_study`), whose first trials are the rig's
   starting gains and the shipped gains;
5. the shipped, starting and tuned gains run once more on every rig and scenario for the report
   and the prediction (:func:`evaluate_sets`, :func:`prediction`).

A study on a real rig (``--io``) runs each trial as one bounded experiment through the
real-time runtime and keeps the best measured gains nowhere worse than the shipped ones there
(:func:`tune_on_rig`, :func:`commission_objections`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..params import ParameterError
from ..plant.rig_params import RigParams
from .objective import DEFAULT_SCENARIOS, FAIL_COST, Objective, run_cost, tuning_metrics
from .space import CONTROLLERS, Dimension, apply_dimensions, default_space, values_to_overrides
from .study import StudyConfig, StudyOutcome, run_study

__all__ = ["TuneResult", "tuning_scenarios", "tuning_rigs", "calibrate_rigs", "build_objective", "start_values",
           "shipped_values", "evaluate_sets", "tune", "tune_on_rig", "MAX_ROBUST_RIGS", "DEFAULT_PLAUSIBLE_RIGS",
           "report_beside", "load_plausible", "measure_chatter_limits", "measure_limits", "prediction", "rig_set_note", "plausible_range",
           "trust_space", "gains_values", "TRUST_FACTOR", "IO_SCENARIOS", "COMMISSION_RMS_FACTOR", "COMMISSION_PATH",
           "commission_objections", "commission_bar", "measured_figures"]

#: most rigs one robust study samples (each runs every scenario in every trial)
MAX_ROBUST_RIGS = 256
#: rigs of the plausible set when the rig has a fit's report and ``robust`` is not given (the fitted one counts)
DEFAULT_PLAUSIBLE_RIGS = 4
#: a refinement on the real rig searches each value within this factor either side of the given gains
TRUST_FACTOR = 1.5
#: the scenarios a study on the rig (``--io``) judges by default: those a rig runs as set up (a load needs the
#: user's own set-up)
IO_SCENARIOS = ("position_adaptive", "position_sine_5hz")
#: commissioning: a candidate whose RMS error exceeds this factor × the shipped gains' on any scenario is not kept
COMMISSION_RMS_FACTOR = 1.10
#: commissioning given gains: after them, the study's first trials are the points this share of the way
#: from the shipped gains to the given ones (geometric), and the boxes reach the shipped values too
COMMISSION_PATH = (0.5, 0.25, 0.75)


@dataclass
class TuneResult:
    """What a tuning run produced: the study's outcome, the objective and the gains compared."""

    controller: str
    outcome: StudyOutcome
    space: tuple[Dimension, ...]
    objective: Objective
    scenario_names: tuple[str, ...]
    comparison: dict[str, dict[str, Any]] = field(default_factory=dict)
    values: dict[str, dict[str, float]] = field(default_factory=dict)
    calibration_seconds: float = 0.0
    config: StudyConfig | None = None
    rig_note: str = ""
    rig: RigParams | None = None
    rig_set: str = ""
    measured: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def improved(self) -> bool:
        """True when the tuned gains cost less than the shipped ones on the objective."""
        c = self.comparison
        return "tuned" in c and "shipped" in c and c["tuned"]["cost"] < c["shipped"]["cost"]


def _scenario_for(controller: str, name_or_scenario: Any) -> Any:
    from ..sim.scenario import Calibration, ControllerKind, Mode, Scenario, resolve_scenario

    sc = name_or_scenario if isinstance(name_or_scenario, Scenario) else resolve_scenario(str(name_or_scenario))
    if sc.mode is not Mode.POSITION:
        raise ParameterError(f"--scenario {sc.name!r}: a {sc.mode.value} scenario; tuning judges position tracking "
                             "(the force loop's gains act in every position run)")
    return sc.replace(controller=ControllerKind(controller), calibration=Calibration.NONE)


def _move_reference(sc: Any, rig: RigParams, amplitude: float | None, offset: float | None) -> Any:
    """``sc`` with its position reference's amplitude and/or offset replaced (m), checked inside the stroke."""
    ref = sc.reference
    if not (hasattr(ref, "amplitude") and hasattr(ref, "offset")):
        raise ParameterError(f"--amplitude/--offset: scenario {sc.name!r} has a {type(ref).__name__} reference "
                             "without an amplitude and offset")
    stroke = rig.cylinder.stroke
    for option, value in (("--amplitude", amplitude), ("--offset", offset)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                  or not math.isfinite(value)):
            raise ParameterError(f"{option} {value!r}: expected a finite number in m")
    a = float(ref.amplitude if amplitude is None else amplitude)
    o = float(ref.offset if offset is None else offset)
    if amplitude is not None and not 0.0 < a <= 0.5 * stroke:
        raise ParameterError(f"--amplitude {a:g} m: must lie in (0, {0.5 * stroke:g}] m (half the rig's "
                             f"{stroke:g} m stroke)")
    if offset is not None and not 0.0 <= o <= stroke:
        raise ParameterError(f"--offset {o:g} m: must lie in [0, {stroke:g}] m (the rig's stroke)")
    if o - a < 0.0 or o + a > stroke:
        if amplitude is not None:  # the amplitude is what the user chose to fit about this offset
            raise ParameterError(f"--amplitude {a:g} m: about the offset {o:g} m the reference leaves the rig's stroke "
                                 f"[0, {stroke:g}] m; allowed: (0, {min(o, stroke - o):g}] m")
        raise ParameterError(f"--offset {o:g} m: with the amplitude {a:g} m the reference leaves the rig's stroke "
                             f"[0, {stroke:g}] m; allowed: [{a:g}, {stroke - a:g}] m")
    return sc.replace(reference=dataclasses.replace(ref, amplitude=a, offset=o))


def tuning_scenarios(controller: str, rig: RigParams, names: Sequence[Any] = DEFAULT_SCENARIOS,
                     move: bool = True, amplitude: float | None = None, offset: float | None = None) -> tuple:
    """The scenario set for ``controller`` on ``rig``.

    Catalogue scenarios given by name are moved to the rig (references and loads as shares of
    its stroke and force: :func:`~pneuservo.sim.rig_defaults.rig_scenario`) unless ``move`` is
    false; scenario files and :class:`~pneuservo.sim.scenario.Scenario` objects run as written
    (their author wrote them for the rig). The rig's starting gains and settings apply to all.

    ``amplitude`` (m, half the peak-to-peak) and ``offset`` (m, the reference's mean position)
    replace those of the moved catalogue scenarios' position references (default: the paper's
    share of the stroke); the reference must stay within ``[0, stroke]``. They apply to moved
    catalogue scenarios only: with a scenario file or ``move=False`` in the set they are refused.
    """
    from ..sim.rig_defaults import rig_scenario
    from ..sim.scenario import builtin_scenario_names

    if controller not in CONTROLLERS:
        raise ParameterError(f"--controller {controller!r}: allowed values are {', '.join(CONTROLLERS)}")
    if not names:
        raise ParameterError("--scenario: at least one scenario")
    out = []
    for n in names:
        sc = _scenario_for(controller, n)
        moved = move and isinstance(n, str) and n in builtin_scenario_names()
        sc = rig_scenario(sc, rig, moved)
        if amplitude is not None or offset is not None:
            if not moved:
                option = "--amplitude" if amplitude is not None else "--offset"
                raise ParameterError(f"{option}: sets the reference of catalogue scenarios moved to the rig; "
                                     f"{sc.name!r} runs as written (a scenario file, or --as-written)")
            sc = _move_reference(sc, rig, amplitude, offset)
        out.append(sc)
    return tuple(out)


def report_beside(rig_path: Any) -> Path:
    """Where ``pneuservo identify`` writes the report of a fitted rig: ``<rig stem>.report.json`` beside it."""
    p = Path(rig_path)
    return p.with_name(p.stem + ".report.json")


def load_plausible(path: Any) -> dict | None:
    """The ``plausible`` table of a fit's report (JSON), or None when the report has none.

    Raises
    ------
    ParameterError
        The file cannot be read or is not a JSON table (one line naming it).
    """
    import json

    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ParameterError(f"--plausible {p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"--plausible {p}: cannot read it ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ParameterError(f"--plausible {p}: not a JSON report ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ParameterError(f"--plausible {p}: expected a JSON table (a pneuservo identify report)")
    plausible = data.get("plausible")
    if plausible is None:
        return None
    if not isinstance(plausible, dict):
        raise ParameterError(f"--plausible {p}: its 'plausible' entry is not a table")
    return plausible


def tuning_rigs(rig: RigParams, robust: int = 0, seed: int = 0, plausible: dict | None = None
                ) -> tuple[RigParams, ...]:
    """The rigs a trial runs on: ``robust`` rigs in all, ``rig`` itself first (``robust`` 0 or 1: the rig alone).

    With ``plausible`` (a fit's table, :func:`load_plausible`) the others are drawn from the fit
    (:func:`~pneuservo.sim.rig_sampling.plausible_rigs`); without, around the rig with the
    robustness study's ranges, each overlap about its own value
    (:func:`~pneuservo.sim.rig_sampling.rigs_around`).
    """
    from ..sim.rig_sampling import check_plausible, plausible_rigs, rigs_around

    if isinstance(robust, bool) or not isinstance(robust, int) or not 0 <= robust <= MAX_ROBUST_RIGS:
        raise ParameterError(f"--robust {robust!r}: must be a whole number in [0, {MAX_ROBUST_RIGS}] (rigs in all, "
                             "the rig itself included; 0: the rig alone)")
    if plausible is not None:
        check_plausible(plausible, rig)  # a bad table fails whatever the count
    if robust <= 1:
        return (rig,)
    if plausible is not None:
        return plausible_rigs(rig, plausible, robust, seed)
    return rigs_around(rig, robust, seed)


def plausible_range(scenario: Any, rig: RigParams, plausible: dict, calibration: Any = None,
                    n: int = DEFAULT_PLAUSIBLE_RIGS, seed: int = 0, workers: int | None = None) -> dict[str, Any]:
    """A position scenario (as run: moved to ``rig``, with its gains) on each rig of the fit's plausible set.

    Each rig runs with ``calibration`` (the one the real rig runs with) or, where the scenario
    learns its own deadband, with its own learned by the rig-aware programme. Returns
    ``{"labels": [...], "rms_error_mm": [...], "chatter_v": [...], "low", "high", "fitted"}`` (RMS in
    mm over the steady-state window; a failed run's figure is inf).
    """
    from ..sim.batch import Variant, run_batch
    from ..sim.run import needs_own_learning
    from ..sim.scenario import Mode

    if scenario.mode is not Mode.POSITION:
        raise ParameterError(f"plausible range: {scenario.name!r} is a {scenario.mode.value} scenario; the range is of "
                             "position tracking")
    rigs = tuning_rigs(rig, n, seed, plausible)
    cals = calibrate_rigs(rigs) if needs_own_learning(scenario, calibration) else (calibration,) * len(rigs)
    variants = [Variant(scenario, rig_base=r, calibration=c, description={"rig": i})
                for i, (r, c) in enumerate(zip(rigs, cals))]
    rows = sorted(run_batch(variants, metrics=tuning_metrics, workers=workers).rows, key=lambda r: r["rig"])
    rms = [_finite_or_inf(r, "rms_error", 1e3) for r in rows]
    return {"labels": list(_rig_labels(len(rigs), True)), "rms_error_mm": rms,
            "chatter_v": [float(r.get("chatter", math.nan)) for r in rows],
            "fitted": rms[0], "low": min(rms), "high": max(rms)}


def rig_set_note(rigs: Sequence[RigParams], plausible: bool, source: Any = None) -> str:
    """One sentence saying which rigs a study judges its trials on."""
    n = len(rigs)
    if n == 1:
        return "the rig alone"
    if plausible:
        where = f" ({source})" if source is not None else ""
        return f"{n} rigs: the fitted rig and {n - 1} drawn from the fit's plausible set{where}"
    return f"{n} rigs: the rig and {n - 1} drawn around it (robustness ranges, each overlap about its own value)"


def calibrate_rigs(rigs: Sequence[RigParams], progress: Callable[[int, int], Any] | None = None) -> tuple:
    """Each rig's deadband calibration, learned with the rig-aware programme (paper §4.1)."""
    from ..sim.rig_defaults import calibration_scenario
    from ..sim.run import learn_deadband

    cals = []
    for i, rig in enumerate(rigs):
        cal, _ = learn_deadband(rig, calibration_scenario(rig))
        cals.append(cal)
        if progress is not None:
            progress(i + 1, len(rigs))
    return tuple(cals)


def _rig_labels(n: int, plausible: bool) -> tuple[str, ...]:
    first = "fitted" if plausible else "rig"
    other = "plausible" if plausible else "sampled"
    return (first, *(f"{other} {i}" for i in range(1, n)))


def measure_limits(objective: Objective, workers: int | None = None, backend: str = "local",
                   scheduler: str | None = None) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
    """Per rig and scenario, the chatter limit (:func:`~pneuservo.tuning.objective.chatter_limit`) and the RMS limit
    (:func:`~pneuservo.tuning.objective.rms_limit`), from one run of the scenarios as they are (the rig's starting
    gains: :func:`~pneuservo.sim.rig_defaults.rig_scenario` puts them in; a baseline's shipped gains)."""
    from ..sim.batch import run_batch
    from .objective import chatter_limit, rms_limit

    rows = run_batch(objective.variants(0, {"apc": {}, "baseline": {}}), metrics=tuning_metrics, workers=workers,
                     backend=backend, scheduler=scheduler).rows
    chatter = [[math.inf] * len(objective.scenarios) for _ in objective.rigs]
    rms = [[math.inf] * len(objective.scenarios) for _ in objective.rigs]
    for r in rows:
        ok = bool(r.get("finite"))
        ref = r.get("chatter", math.nan) if ok else math.nan
        chatter[r["rig"]][r["scenario"]] = chatter_limit(ref, float(r.get("saturation", math.nan)))
        rms[r["rig"]][r["scenario"]] = rms_limit(float(r.get("rms_norm", math.nan)) if ok else math.nan)
    return tuple(tuple(row) for row in chatter), tuple(tuple(row) for row in rms)


def measure_chatter_limits(objective: Objective, workers: int | None = None, backend: str = "local",
                           scheduler: str | None = None) -> tuple[tuple[float, ...], ...]:
    """Per rig and scenario, the chatter limit of :func:`measure_limits`."""
    return measure_limits(objective, workers, backend, scheduler)[0]


def build_objective(controller: str, rig: RigParams, scenarios: Sequence[Any] = DEFAULT_SCENARIOS,
                    weights: Sequence[float] | None = None, robust: int = 0, robust_seed: int = 0,
                    aggregate: str = "mean", percentile: float = 90.0, move: bool = True,
                    calibrations: Sequence[Any] | None = None,
                    progress: Callable[[int, int], Any] | None = None, *, plausible: dict | None = None,
                    amplitude: float | None = None, offset: float | None = None, reject: bool = True,
                    workers: int | None = None, backend: str = "local", scheduler: str | None = None) -> Objective:
    """The objective of a study on ``rig`` (module docstring, steps 1–3).

    ``plausible``: a fit's table (the rig set of :func:`tuning_rigs`); ``amplitude``, ``offset``:
    :func:`tuning_scenarios`; ``reject``: measure the chatter and RMS limits with the starting gains
    (:func:`measure_limits`; one run per rig and scenario, on ``workers``/``backend``), else
    only failed runs reject a trial.
    """
    scs = tuning_scenarios(controller, rig, scenarios, move, amplitude, offset)
    rigs = tuning_rigs(rig, robust, robust_seed, plausible)
    if calibrations is None:
        calibrations = calibrate_rigs(rigs, progress) if controller == "apc" else (None,) * len(rigs)
    w = tuple(1.0 for _ in scs) if weights is None else tuple(float(x) for x in weights)
    objective = Objective(controller, scs, w, rigs, tuple(calibrations), aggregate, float(percentile),
                          names=tuple(sc.name for sc in scs), rig_labels=_rig_labels(len(rigs), plausible is not None))
    if reject:
        chatter, rms = measure_limits(objective, workers, backend, scheduler)
        objective = dataclasses.replace(objective, chatter_limits=chatter, rms_limits=rms)
    return objective


def _gain_values(controller: str, gains: Any, space: Sequence[Dimension], settings: Any = None) -> dict[str, float]:
    out = {}
    for d in space:
        src = settings if d.section == "settings" else gains
        out[d.name] = float(getattr(src, d.name))
    return out


def start_values(controller: str, rig: RigParams, space: Sequence[Dimension], clip: bool = True) -> dict[str, float]:
    """Where a study starts: the rig's starting gains (:func:`~pneuservo.sim.rig_defaults.rig_gains`;
    the baselines' shipped gains), moved into the box of each dimension unless ``clip`` is false."""
    from ..control import ApcSettings
    from ..control.baselines import BASELINE_GAINS
    from ..sim.rig_defaults import rig_gains, rig_settings

    if controller == "apc":
        settings = dataclasses.replace(ApcSettings(), **rig_settings(rig))
        v = _gain_values(controller, rig_gains(rig), space, settings)
    else:
        v = _gain_values(controller, BASELINE_GAINS[controller](), space)
    return {d.name: min(max(v[d.name], d.lo), d.hi) if clip else v[d.name] for d in space}


def shipped_values(controller: str, space: Sequence[Dimension]) -> dict[str, float]:
    """The shipped gains (tuned for the paper's rig), unclipped."""
    from ..control import ApcGains, ApcSettings
    from ..control.baselines import BASELINE_GAINS

    if controller == "apc":
        return _gain_values(controller, ApcGains(), space, ApcSettings())
    return _gain_values(controller, BASELINE_GAINS[controller](), space)


def _finite_or_inf(row: dict[str, Any], key: str, scale: float = 1.0) -> float:
    v = row.get(key, math.nan)
    return float(v) * scale if row.get("finite") and math.isfinite(v) else math.inf


def evaluate_sets(objective: Objective, space: Sequence[Dimension], sets: dict[str, dict[str, float] | None],
                  workers: int | None = None, backend: str = "local", scheduler: str | None = None
                  ) -> dict[str, dict[str, Any]]:
    """Run each named set of values (None: the scenarios as they are) on every rig and scenario of the objective.

    Returns ``{label: {"cost", "rejected", "worst_rig", "per_scenario": [...]}}``: ``cost`` the
    objective's trial cost (:data:`~pneuservo.tuning.objective.FAIL_COST` when rejected),
    ``rejected`` a list of ``"<rig label> / <scenario>: <reason>"`` (empty: accepted),
    ``worst_rig`` ``{"rig", "label", "cost"}`` (the rig with the highest weighted cost), and per
    scenario ``{"scenario", "cost", "rms_norm", "rms_error_mm", "chatter", "saturation"}`` (means
    over the rigs; a failed run counts as inf), ``"per_rig"`` (those figures per rig, with
    ``"rig"``, ``"label"`` and ``"rejected"``: the reason or None) and ``"range"``: min and max over
    the rigs of ``rms_error_mm`` and ``chatter``.
    """
    from ..sim.batch import run_batch

    labels = list(sets)
    variants = []
    for i, label in enumerate(labels):
        over = {"apc": {}, "baseline": {}} if sets[label] is None else values_to_overrides(space, sets[label])
        variants.extend(objective.variants(i, over))
    batch = run_batch(variants, metrics=tuning_metrics, workers=workers, backend=backend, scheduler=scheduler)
    costs = objective.trial_costs(batch.rows)
    w = [float(x) for x in objective.weights]
    out: dict[str, dict[str, Any]] = {}
    for i, label in enumerate(labels):
        per, rejected = [], []
        for s, name in enumerate(objective.names):
            rows = sorted((r for r in batch.rows if r["trial"] == i and r["scenario"] == s), key=lambda r: r["rig"])
            per_rig = []
            for r in rows:
                why = objective.rejection(r)
                if why is not None:
                    rejected.append(f"{objective.rig_label(r['rig'])} / {name}: {why}")
                per_rig.append({"rig": r["rig"], "label": objective.rig_label(r["rig"]), "cost": run_cost(r),
                                "rms_norm": _finite_or_inf(r, "rms_norm"),
                                "rms_error_mm": _finite_or_inf(r, "rms_error", 1e3),
                                "chatter": float(r.get("chatter", math.nan)),
                                "saturation": float(r.get("saturation", math.nan)), "rejected": why})
            n = len(per_rig)
            mean = {k: sum(p[k] for p in per_rig) / n for k in ("cost", "rms_norm", "rms_error_mm", "chatter",
                                                                  "saturation")}
            per.append({"scenario": name, **mean, "per_rig": per_rig,
                        "range": {k: [min(p[k] for p in per_rig), max(p[k] for p in per_rig)]
                                  for k in ("rms_error_mm", "chatter")}})
        grid = costs[i][1]
        rig_cost = [sum(c * wk for c, wk in zip(row, w)) / sum(w) for row in grid]
        worst = max(range(len(rig_cost)), key=lambda r: rig_cost[r])
        out[label] = {"cost": costs[i][0], "rejected": rejected,
                      "worst_rig": {"rig": worst, "label": objective.rig_label(worst), "cost": rig_cost[worst]},
                      "per_scenario": per}
    return out


def prediction(result: "TuneResult") -> dict[str, Any]:
    """What the tuned gains (and the shipped ones) are predicted to do on the real rig, from the comparison.

    ``{"schema": "pneuservo.prediction", "schema_version": 1, "controller", "rigs": <count>,
    "scenarios": {name: {"rms_error_mm": {"fitted", "low", "high"}, "chatter_v": {...},
    "saturation": {...}, "amplitude_m", "offset_m"}}, "shipped_scenarios": {... the same for the
    shipped gains}}``: ``fitted`` the figure on rig 0 (the fitted rig, or the rig itself), ``low`` and
    ``high`` the min and max over the rig set (mm, V per sample, share of samples); a failed run's
    figure is None (JSON null). Also ``"rig_set"`` (which rigs), ``"scenario_files"`` (None) and
    ``"rejected"`` per gain set.
    """
    c = result.comparison
    if not c:
        raise ParameterError("prediction: the study ran without --compare (the prediction needs the comparison runs)")

    def table(label: str) -> dict[str, Any]:
        out = {}
        for sc, p in zip(result.objective.scenarios, c[label]["per_scenario"]):
            entry: dict[str, Any] = {}
            for key, src in (("rms_error_mm", "rms_error_mm"), ("chatter_v", "chatter"), ("saturation", "saturation")):
                vals = [q[src] for q in p["per_rig"]]
                fitted = vals[0]
                entry[key] = {"fitted": fitted, "low": min(vals), "high": max(vals)}
            ref = sc.reference
            entry["amplitude_m"] = float(getattr(ref, "amplitude", math.nan))
            entry["offset_m"] = float(getattr(ref, "offset", math.nan))
            out[p["scenario"]] = entry
        return out

    return {"schema": "pneuservo.prediction", "schema_version": 1, "controller": result.controller,
            "rigs": len(result.objective.rigs), "rig_set": result.rig_set or "the rig alone",
            "rig_labels": [result.objective.rig_label(r) for r in range(len(result.objective.rigs))],
            "scenarios": table("tuned"), "shipped_scenarios": table("shipped") if "shipped" in c else None,
            "rejected": {k: list(v.get("rejected", [])) for k, v in c.items()}}


def tune(controller: str = "apc", rig: RigParams | None = None, config: StudyConfig | None = None, *,
         scenarios: Sequence[Any] = DEFAULT_SCENARIOS, weights: Sequence[float] | None = None,
         robust: int | None = None, robust_seed: int = 0, aggregate: str = "mean", percentile: float = 90.0,
         params: Sequence[Dimension] = (), move: bool = True, compare: bool = True,
         plausible: dict | None = None, plausible_source: Any = None, amplitude: float | None = None,
         offset: float | None = None, reject: bool = True,
         progress: Callable[[str, int, int, float], Any] | None = None) -> TuneResult:
    """Tune ``controller`` on ``rig`` (default: the paper's rig); the module docstring lists the steps.

    ``plausible``: the ``plausible`` table of the rig's fit (:func:`load_plausible`; its file
    ``plausible_source`` is only named in the report); ``robust``: rigs in all, the rig itself
    included (default: :data:`DEFAULT_PLAUSIBLE_RIGS` with ``plausible``, else the rig alone;
    :func:`tuning_rigs`). ``amplitude``, ``offset`` (m): the moved catalogue scenarios' references
    (:func:`tuning_scenarios`). ``reject``: chatter and RMS limits from the starting gains
    (:func:`measure_limits`). ``progress(stage, done, total, best_cost)`` reports the
    calibrations (``"calibration"``) and the trials (``"trials"``).
    """
    from ..plant.rig_params import default_rig

    rig = default_rig() if rig is None else rig
    config = StudyConfig() if config is None else config
    if robust is None:
        robust = DEFAULT_PLAUSIBLE_RIGS if plausible is not None else 0
    space = apply_dimensions(default_space(controller, rig), params)
    t0 = time.perf_counter()
    cal_progress = None if progress is None else (lambda d, n: progress("calibration", d, n, math.nan))
    objective = build_objective(controller, rig, scenarios, weights, robust, robust_seed, aggregate, percentile,
                                move, progress=cal_progress, plausible=plausible, amplitude=amplitude, offset=offset,
                                reject=reject, workers=config.workers, backend=config.backend,
                                scheduler=config.scheduler)
    cal_s = time.perf_counter() - t0
    start = start_values(controller, rig, space)
    trial_progress = None if progress is None else (lambda d, n, best: progress("trials", d, n, best))
    # the rig's starting gains first, then the shipped ones (a rig close to the paper's may prefer them)
    outcome = run_study(objective, space, config, start=[start, shipped_values(controller, space)],
                        progress=trial_progress)
    result = TuneResult(controller, outcome, tuple(space), objective, objective.names, calibration_seconds=cal_s,
                        config=config, rig=rig,
                        rig_set=rig_set_note(objective.rigs, plausible is not None, plausible_source))
    result.values = {"shipped": shipped_values(controller, space), "start": start, "tuned": dict(outcome.best_values)}
    if compare:
        # the rig's settings (f0, …) stay in all three: they belong to the rig, not to the gains
        sets = {"shipped": result.values["shipped"], "start": start, "tuned": outcome.best_values}
        result.comparison = evaluate_sets(objective, space, sets, config.workers, config.backend, config.scheduler)
    return result


def gains_values(controller: str, rig: RigParams, gains: Any, space: Sequence[Dimension]) -> dict[str, float]:
    """The values of a gains file (:class:`~pneuservo.control.gains_file.GainsFile`) for each dimension of
    ``space``; a value the file leaves out is the rig's starting one."""
    if gains.controller != controller:
        raise ParameterError(f"--gains: the file is for controller {gains.controller!r}, the study tunes {controller!r}")
    start = start_values(controller, rig, space)
    out = {}
    for d in space:
        table = gains.baseline if controller != "apc" else gains.settings if d.section == "settings" else gains.gains
        out[d.name] = float(table.get(d.name, start[d.name]))
    return out


def trust_space(controller: str, space: Sequence[Dimension], values: dict[str, float],
                factor: float = TRUST_FACTOR, include: dict[str, float] | None = None) -> tuple[Dimension, ...]:
    """Each dimension of ``space`` narrowed to ``values`` ×/÷ ``factor`` (log-uniform), within the field's allowed
    range: the trust region of a refinement on the real rig; with ``include`` each box also reaches that value
    (the shipped gains: the region then spans the way from them to ``values``)."""
    from .space import _fields

    if not (math.isfinite(factor) and factor > 1.0):
        raise ParameterError(f"trust region factor {factor!r}: must be a number > 1")
    fields = _fields(controller)
    out = []
    for d in space:
        v = float(values[d.name])
        if not v > 0.0:  # a value of 0 has no ×/÷ neighbourhood: keep the default box
            out.append(d)
            continue
        meta = fields[d.name][1].metadata
        lo, hi = v / factor, v * factor
        if include is not None and float(include.get(d.name, v)) > 0.0:
            lo, hi = min(lo, float(include[d.name])), max(hi, float(include[d.name]))
        lo = max(lo, float(np.nextafter(meta["lo"], math.inf)) if meta["lo_open"] else meta["lo"])
        hi = min(hi, float(np.nextafter(meta["hi"], -math.inf)) if meta["hi_open"] else meta["hi"])
        out.append(Dimension(d.name, d.section, lo, hi, log=True))
    return tuple(out)


def measured_figures(report: Any, scenario: Any) -> dict[str, Any]:
    """One experiment's figures for commissioning: ``cost`` (:func:`~pneuservo.tuning.objective.run_cost`, or
    :data:`~pneuservo.tuning.objective.FAIL_COST`), ``failed``, ``rms_norm``, ``rms_error_mm``, ``chatter`` (V per
    sample), ``saturation`` (share of samples); a run that tripped, stopped or diverged is ``failed`` with NaN figures."""
    from .objective import run_failed

    ok = report.outcome.completed and report.outcome.trip is None and report.result is not None
    if not ok:
        return {"failed": True, "cost": FAIL_COST, "rms_norm": math.nan, "rms_error_mm": math.nan,
                "chatter": math.nan, "saturation": math.nan}
    m = tuning_metrics(report.result, scenario)
    failed = run_failed(m)
    return {"failed": failed, "cost": FAIL_COST if failed else run_cost(m), "rms_norm": float(m["rms_norm"]),
            "rms_error_mm": 1e3 * float(m["rms_error"]), "chatter": float(m["chatter"]),
            "saturation": float(m["saturation"])}


def commission_objections(candidate: Sequence[dict], reference: Sequence[dict], names: Sequence[str],
                          rms_factor: float = COMMISSION_RMS_FACTOR) -> list[str]:
    """Why a candidate's measured runs do not qualify against the reference gains' (the shipped ones, as
    ``pneuservo run`` uses them) on the same rig; an empty list: it qualifies.

    Per scenario (``candidate[i]``, ``reference[i]``: :func:`measured_figures`): the candidate must not fail
    where the reference did not, its RMS error must be at most ``rms_factor`` × the reference's, and its
    chatter at most the reference's (no more limit cycling than the shipped gains) unless the reference
    failed or had a valve saturated in more than :data:`~pneuservo.tuning.objective.REFERENCE_SATURATION_MAX`
    of its samples (its chatter is then no measure of a smooth run). The reference gains themselves always
    qualify.
    """
    from .objective import REFERENCE_SATURATION_MAX

    out = []
    for name, c, r in zip(names, candidate, reference):
        if r["failed"]:
            continue  # nothing to be worse than: any run that completes is better, one that fails no worse
        whose = r.get("whose", "the shipped gains'")
        if c["failed"]:
            out.append(f"{name}: failed ({whose[:-1]} did not)")
            continue
        if c["rms_norm"] > rms_factor * r["rms_norm"]:
            out.append(f"{name}: RMS {c['rms_error_mm']:.3f} mm > {rms_factor:g} × {whose} {r['rms_error_mm']:.3f} mm")
        if r["saturation"] <= REFERENCE_SATURATION_MAX and c["chatter"] > r["chatter"]:
            out.append(f"{name}: chatter {c['chatter']:.4f} V > {whose} {r['chatter']:.4f} V")
    return out


def commission_bar(reference: Sequence[dict], given: Sequence[dict] | None) -> list[dict]:
    """The figures commissioning candidates are judged against (:func:`commission_objections`): the shipped gains'
    (``reference``) or, where the given gains (``given``, measured in the same study) qualify against those and track
    better on a scenario, their RMS error there (the chatter bar stays the shipped gains' unless those failed). So
    the kept gains are no worse than either by more than the tolerance on any scenario: a trial that buys one
    scenario with another against the given gains is not kept."""
    if given is None or commission_objections(given, reference, [str(i) for i in range(len(reference))]):
        return [dict(r) for r in reference]
    out = []
    for r, g in zip(reference, given):
        better = not g["failed"] and (r["failed"] or g["rms_norm"] < r["rms_norm"])
        if not better:
            out.append(dict(r))
        elif r["failed"]:  # nothing of the shipped run to keep: the given gains' figures, chatter included
            out.append({**g, "whose": "the given gains'"})
        else:  # the given gains' RMS error; the chatter bar stays the shipped gains'
            out.append({**r, "rms_norm": g["rms_norm"], "rms_error_mm": g["rms_error_mm"], "whose": "the given gains'"})
    return out


def tune_on_rig(io_path: Any, calibration: Any, controller: str = "apc", config: StudyConfig | None = None, *,
                scenarios: Sequence[Any] = IO_SCENARIOS, params: Sequence[Dimension] = (),
                move: bool = True, rest: float = 2.0, amplitude: float | None = None, offset: float | None = None,
                gains: Any = None, trust: float = TRUST_FACTOR,
                progress: Callable[[str, int, int, float], Any] | None = None,
                run: Callable[..., Any] | None = None) -> TuneResult:
    """Tune on the rig of an I/O file: each trial one bounded experiment per scenario through the runtime.

    Every experiment runs under the runtime's safety rules ([io.safety]; the valves go to 5 V at
    the first breach, which costs the trial :data:`~pneuservo.tuning.objective.FAIL_COST`); the
    study never runs more trials than its budget, and an interrupted trial counts against it
    (a real rig's experiment is not repeated behind the user's back). ``rest`` s separates
    experiments (both valves at 5 V). ``amplitude``, ``offset``: :func:`tuning_scenarios`. ``run``
    replaces :func:`pneuservo.rt.session.run_on_rig` (tests).

    With ``gains`` (a :class:`~pneuservo.control.gains_file.GainsFile`, e.g. tuned on a model of the
    rig) the study refines them: the scenarios run with the file's gains and settings, every box is
    ``trust`` ×/÷ about the file's value (:func:`trust_space`; ``params`` still replace boxes) and the
    first trial is the file's gains.

    The guarantee (commissioning): before the study the **shipped gains** — the scenarios exactly as a
    plain ``pneuservo run`` runs them on this rig (the rig's starting gains) — are measured once on
    every scenario (not a trial of the budget). The gains kept (``result.values["tuned"]``, the gains
    file written) are the lowest mean measured cost among the candidates that qualify against them
    (:func:`commission_objections`: on no scenario worse by more than 10 % RMS, failing where they did
    not, or chattering more), the shipped gains included: so the file is never worse on the rig than
    the shipped gains as measured in the same study. ``result.measured`` records the per-scenario
    figures of both, which was kept, and why each other candidate did not qualify.
    """
    from ..plant.rig_params import default_rig, load_rig
    from ..rt.config import load_io_config
    from ..rt.session import run_on_rig

    cfg = load_io_config(io_path)
    rig = load_rig(cfg.rig) if cfg.rig else default_rig()
    if controller == "apc" and calibration is None:
        raise ParameterError("tune --io: the paper's controller needs --calibration FILE (learn it on the rig first: "
                             "`pneuservo calibrate --io IO.toml`, rod clamped at mid-stroke)")
    if not (math.isfinite(rest) and 0.0 <= rest <= 600.0):
        raise ParameterError(f"--rest {rest!r} s: must lie in [0, 600]")
    config = StudyConfig(trials=20, population=1) if config is None else dataclasses.replace(config, population=1)
    space = default_space(controller, rig)
    # the shipped gains' values as run: the rig's starting gains and settings (unclipped: they need not lie in a box)
    shipped = start_values(controller, rig, space, clip=False)
    reference_scs = tuning_scenarios(controller, rig, scenarios, move, amplitude, offset)
    scs = reference_scs
    given = None
    if gains is not None:
        from ..sim.scenario import with_gains

        given = gains_values(controller, rig, gains, space)
        space = trust_space(controller, space, given, trust, include=shipped if COMMISSION_PATH else None)
        scs = tuple(with_gains(sc, gains) for sc in scs)
    space = apply_dimensions(space, params)
    names = tuple(sc.name for sc in scs)
    objective = Objective(controller, scs, tuple(1.0 for _ in scs), (rig,), (calibration,), names=names)
    runner = run_on_rig if run is None else run

    def experiment(sc: Any) -> dict[str, Any]:
        report = runner(sc, cfg, calibration, None, install_signals=True)
        if rest > 0:
            time.sleep(rest)
        return measured_figures(report, sc)

    measured_trials: dict[int, tuple[dict[str, float], list[dict]]] = {}

    def evaluate(pairs: list[tuple[int, dict]]) -> dict[int, tuple[float, list]]:
        out = {}
        for trial, over in pairs:
            figs = []
            for sc in scs:
                changes = ({"apc": _merge(sc.apc, over["apc"])} if controller == "apc"
                           else {"baseline": _merge(sc.baseline, over["baseline"])})
                figs.append(experiment(sc.replace(**changes)))
            costs = [f["cost"] for f in figs]
            measured_trials[trial] = (_overrides_to_values(space, over), figs)
            out[trial] = (sum(costs) / len(costs), [costs])
        return out

    # the reference the kept gains must not be worse than: the scenarios as `pneuservo run` runs them
    reference = [experiment(sc) for sc in reference_scs]
    reference_cost = sum(f["cost"] for f in reference) / len(reference)
    start: Any = given if given is not None else start_values(controller, rig, space)
    if given is not None and COMMISSION_PATH:  # then points on the way from the shipped gains to the given ones
        start = [given, *({d.name: shipped[d.name] ** (1.0 - t) * given[d.name] ** t if shipped[d.name] > 0.0
                           and given[d.name] > 0.0 else given[d.name] for d in space} for t in COMMISSION_PATH)]
    trial_progress = None if progress is None else (lambda d, n, best: progress("trials", d, n, best))
    outcome = run_study(objective, space, config, start=start, progress=trial_progress, evaluate=evaluate,
                        requeue_interrupted=False, context={"io": cfg})  # its safety limits decide which trials trip
    result = TuneResult(controller, outcome, tuple(space), objective, objective.names, config=config,
                        rig_note=f"On the rig of {io_path}, one experiment per trial and scenario.", rig=rig)
    kept_label, kept_values, kept_cost, kept_figs = "shipped", dict(shipped), reference_cost, reference
    given_figs = None
    if given is not None:
        first = [t for t, (v, _) in measured_trials.items() if all(math.isclose(v[k], float(given[k]), rel_tol=1e-9)
                                                                     for k in v)]
        given_figs = measured_trials[min(first)][1] if first else None
    bar = commission_bar(reference, given_figs)
    candidates = []
    for trial in sorted(measured_trials):
        values, figs = measured_trials[trial]
        cost = sum(f["cost"] for f in figs) / len(figs)
        why = commission_objections(figs, reference, names)
        why += [w for w in commission_objections(figs, bar, names) if w not in why]
        candidates.append({"trial": trial, "cost": cost, "qualifies": not why, "objections": why})
        if not why and cost < kept_cost:
            kept_label, kept_values, kept_cost, kept_figs = f"trial {trial}", values, cost, figs
    if kept_label == "shipped":
        # the file written must be what `pneuservo run` ran: the scenarios without the given file's values
        result.objective = dataclasses.replace(objective, scenarios=reference_scs)
    result.values = {"shipped": shipped, "start": dict(given if given is not None else start), "tuned": kept_values}
    result.measured = {
        "shipped_cost": reference_cost, "best_trial_cost": outcome.best_cost, "kept_cost": kept_cost,
        "written": "shipped" if kept_label == "shipped" else "tuned", "kept": kept_label,
        "rms_factor": COMMISSION_RMS_FACTOR, "trust_factor": float(trust) if given is not None else None,
        "per_scenario": [{"scenario": n, "shipped": r, "kept": k} for n, r, k in zip(names, reference, kept_figs)],
        "candidates": candidates,
        "qualified": sum(c["qualifies"] for c in candidates),
    }
    return result


def _overrides_to_values(space: Sequence[Dimension], over: dict[str, dict]) -> dict[str, float]:
    """The inverse of :func:`~pneuservo.tuning.space.values_to_overrides`."""
    return {d.name: float(over["baseline"][d.name] if d.section == "baseline" else over["apc"][d.section][d.name])
            for d in space}


def _merge(base: dict, over: dict) -> dict:
    from ..params import deep_merge

    return deep_merge(base, over)
