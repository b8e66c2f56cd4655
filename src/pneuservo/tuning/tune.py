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
   (:func:`evaluate_sets`); with a fit, the shipped and tuned gains also run on a prediction set of
   :data:`PREDICTION_RIGS` rigs drawn afresh from the fit (the fitted rig first), whose range is the
   prediction (:func:`pneuservo.tuning.report.prediction`): gains chosen on a set look better on it than on rigs they were not
   chosen on, so the range of the set tuned on is optimistic.

A study on the real rig (``--io``), commissioning included, is :mod:`~pneuservo.tuning.commission`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..params import ParameterError, check_count, read_user_text
from ..plant.rig_params import RigParams
from .objective import DEFAULT_SCENARIOS, Objective, row_cost, tuning_metrics
from .space import CONTROLLERS, Dimension, apply_dimensions, default_space, values_to_overrides
from .study import StudyConfig, StudyOutcome, run_study

__all__ = ["TuneResult", "tuning_scenarios", "tuning_rigs", "calibrate_rigs", "build_objective", "start_values",
           "shipped_values", "evaluate_sets", "tune", "MAX_ROBUST_RIGS", "DEFAULT_PLAUSIBLE_RIGS",
           "report_beside", "load_plausible", "measure_chatter_limits", "measure_limits", "rig_set_note",
           "plausible_range", "PREDICTION_RIGS", "prediction_set", "MODEL_TRUST", "model_trust"]

#: most rigs one robust study samples (each runs every scenario in every trial)
MAX_ROBUST_RIGS = 256
#: rigs of the plausible set when the rig has a fit's report and ``robust`` is not given (the fitted one counts)
DEFAULT_PLAUSIBLE_RIGS = 5
#: rigs of the prediction set of a study on a fitted rig: the fitted rig and fresh draws from its plausible set
PREDICTION_RIGS = 17
#: how far a study on a fitted rig may move each gain from the rig's starting gains, by the fit's verdict
#: (docs/identify.md): ×/÷ this factor (log boxes, reaching the shipped gains too); None: the full default box.
#: A model that misses the rig's data lets a search exploit what it gets wrong, so it is trusted less far:
#: on plant B of tests/transfer (not good enough, 1700× the noise) the full box gave K 4.7× the start,
#: 11.1 mm RMS under the vertical load against the start's 1.4 mm
MODEL_TRUST = {"good": None, "usable": 3.0, "not good enough": 2.0}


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
    #: a study on the rig: the rig each measured scenario was moved to (a ``--setup``'s is its I/O file's own rig)
    scenario_rigs: tuple[RigParams, ...] = ()
    rig_set: str = ""
    measured: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    #: the prediction set (a fit's study): {"rig_set", "rig_labels", "comparison" (:func:`evaluate_sets` of the
    #: shipped and tuned gains on it)}; None: the prediction is the comparison's range over the rigs tuned on
    prediction_set: dict[str, Any] | None = None
    #: the verdict of the fit tuned on (its report's ``verdict.level``: "good", "usable", "not good enough"); None
    #: without a fit or a verdict
    model_verdict: str | None = None

    @property
    def improved(self) -> bool:
        """True when the tuned gains cost less than the shipped ones on the objective."""
        c = self.comparison
        return "tuned" in c and "shipped" in c and c["tuned"]["cost"] < c["shipped"]["cost"]


def _scenario_for(controller: str, name_or_scenario: Any, option: str = "--scenario") -> Any:
    """The scenario named (or given) for a study of ``controller``; ``option``: the option that named it, for the
    messages."""
    from ..sim.scenario import Calibration, ControllerKind, Mode, Scenario, resolve_scenario

    if isinstance(name_or_scenario, Scenario):
        sc = name_or_scenario
    else:
        try:
            sc = resolve_scenario(str(name_or_scenario))
        except ParameterError as exc:
            if option == "--scenario":
                raise
            raise ParameterError(f"{option}: {exc}") from None
    if sc.mode is not Mode.POSITION:
        raise ParameterError(f"{option} {sc.name!r}: a {sc.mode.value} scenario; tuning judges position tracking "
                             "(the force loop's gains act in every position run)")
    return sc.replace(controller=ControllerKind(controller), calibration=Calibration.NONE)


def _move_reference(sc: Any, rig: RigParams, amplitude: float | None, offset: float | None) -> Any:
    """``sc`` with its position reference's amplitude and/or offset replaced (m), checked inside the stroke."""
    ref = sc.reference
    if not (hasattr(ref, "amplitude") and hasattr(ref, "offset")):
        raise ParameterError(f"--amplitude/--offset: scenario {sc.name!r} has a {type(ref).__name__} reference "
                             "without an amplitude and offset")
    stroke = rig.cylinder.stroke

    def number(value: Any) -> bool:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)

    def shown(value: Any) -> str:
        return f"{value:g}" if number(value) else repr(value)

    # NaN fails these comparisons too: one message with the range for every bad value
    if amplitude is not None and not (number(amplitude) and 0.0 < amplitude <= 0.5 * stroke):
        raise ParameterError(f"--amplitude {shown(amplitude)} m: must lie in (0, {0.5 * stroke:g}] m (half the rig's "
                             f"{stroke:g} m stroke)")
    if offset is not None and not (number(offset) and 0.0 <= offset <= stroke):
        raise ParameterError(f"--offset {shown(offset)} m: must lie in [0, {stroke:g}] m (the rig's stroke)")
    a = float(ref.amplitude if amplitude is None else amplitude)
    o = float(ref.offset if offset is None else offset)
    if o - a < 0.0 or o + a > stroke:
        if amplitude is not None:  # the amplitude is what the user chose to fit about this offset
            raise ParameterError(f"--amplitude {a:g} m: about the offset {o:g} m the reference leaves the rig's stroke "
                                 f"[0, {stroke:g}] m; allowed: (0, {min(o, stroke - o):g}] m")
        raise ParameterError(f"--offset {o:g} m: with the amplitude {a:g} m the reference leaves the rig's stroke "
                             f"[0, {stroke:g}] m; allowed: [{a:g}, {stroke - a:g}] m")
    return sc.replace(reference=dataclasses.replace(ref, amplitude=a, offset=o))


def tuning_scenarios(controller: str, rig: RigParams, names: Sequence[Any] = DEFAULT_SCENARIOS,
                     move: bool = True, amplitude: float | None = None, offset: float | None = None,
                     option: str = "--scenario") -> tuple:
    """The scenario set for ``controller`` on ``rig``.

    Catalogue scenarios given by name are moved to the rig (references and loads as shares of
    its stroke and force: :func:`~pneuservo.sim.rig_defaults.rig_scenario`) unless ``move`` is
    false; scenario files and :class:`~pneuservo.sim.scenario.Scenario` objects run as written
    (their author wrote them for the rig). The rig's starting gains and settings apply to all.

    ``amplitude`` (m, half the peak-to-peak) and ``offset`` (m, the reference's mean position)
    replace those of the moved catalogue scenarios' position references (default: the paper's
    share of the stroke); the reference must stay within ``[0, stroke]``. They apply to moved
    catalogue scenarios only: with a scenario file or ``move=False`` in the set they are refused.
    ``option``: the option that named the scenarios (``--setup FILE`` …), for the messages.
    """
    from ..sim.rig_defaults import rig_scenario
    from ..sim.run import check_scenario
    from ..sim.scenario import builtin_scenario_names

    if controller not in CONTROLLERS:
        raise ParameterError(f"--controller {controller!r}: allowed values are {', '.join(CONTROLLERS)}")
    if not names:
        raise ParameterError("--scenario: at least one scenario")
    out = []
    for n in names:
        sc = _scenario_for(controller, n, option)
        moved = move and isinstance(n, str) and n in builtin_scenario_names()
        sc = rig_scenario(sc, rig, moved)
        if amplitude is not None or offset is not None:
            if not moved:
                option = "--amplitude" if amplitude is not None else "--offset"
                raise ParameterError(f"{option}: sets the reference of catalogue scenarios moved to the rig; "
                                     f"{sc.name!r} runs as written (a scenario file, or --as-written)")
            sc = _move_reference(sc, rig, amplitude, offset)
        check_scenario(sc, rig)  # e.g. a scenario file's reference outside this rig's stroke: before any run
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
    text = read_user_text(p, "file", f"--plausible {p}", "a JSON report")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(f"--plausible {p}: not a JSON report ({exc.msg}, line {exc.lineno})") from None
    except RecursionError:
        raise ParameterError(f"--plausible {p}: arrays or tables nested too deeply for a JSON report") from None
    if not isinstance(data, dict):
        raise ParameterError(f"--plausible {p}: expected a JSON table (a pneuservo identify report)")
    plausible = data.get("plausible")
    if plausible is None:
        return None
    if not isinstance(plausible, dict):
        raise ParameterError(f"--plausible {p}: its 'plausible' entry is not a table")
    verdict = data.get("verdict")
    if isinstance(verdict, dict) and isinstance(verdict.get("level"), str):
        plausible = {**plausible, "verdict": verdict["level"]}  # how far a study may trust the fit (MODEL_TRUST)
    return plausible


def model_trust(plausible: dict | None) -> float | None:
    """The ×/÷ factor about the starting gains a study on a fitted rig searches within (:data:`MODEL_TRUST` of the
    fit's verdict, which :func:`load_plausible` puts in the table); None: the full box (no fit, or no verdict)."""
    level = None if plausible is None else plausible.get("verdict")
    return MODEL_TRUST.get(level) if isinstance(level, str) else None


def tuning_rigs(rig: RigParams, robust: int = 0, seed: int = 0, plausible: dict | None = None
                ) -> tuple[RigParams, ...]:
    """The rigs a trial runs on: ``robust`` rigs in all, ``rig`` itself first (``robust`` 0 or 1: the rig alone).

    With ``plausible`` (a fit's table, :func:`load_plausible`) the others are drawn from the fit
    (:func:`~pneuservo.sim.rig_sampling.plausible_rigs`); without, around the rig with the
    robustness study's ranges, each overlap about its own value
    (:func:`~pneuservo.sim.rig_sampling.rigs_around`).
    """
    from ..sim.rig_sampling import check_plausible, plausible_rigs, rigs_around

    check_count("--robust", robust, 0, MAX_ROBUST_RIGS, "rigs in all, the rig itself included (0: the rig alone)")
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
    from ..runs import run
    from ..sim.learning import needs_own_learning
    from ..sim.plan import prepare
    from ..sim.scenario import Mode

    if scenario.mode is not Mode.POSITION:
        raise ParameterError(f"plausible range: {scenario.name!r} is a {scenario.mode.value} scenario; the range is of "
                             "position tracking")
    rigs = tuning_rigs(rig, n, seed, plausible)
    cals = (calibrate_rigs(rigs, workers=workers) if needs_own_learning(scenario, calibration)
            else (calibration,) * len(rigs))
    plans = [prepare(scenario, rig=r, rig_defaults=False, calibration=c, description={"rig": i})
             for i, (r, c) in enumerate(zip(rigs, cals))]
    rows = sorted(run(plans, metrics=tuning_metrics, workers=workers).rows, key=lambda r: r["rig"])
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
        pairs = f", {(n - 1) // 2} mirrored pair{'s' if (n - 1) // 2 != 1 else ''}" if n >= 3 else ""
        return f"{n} rigs: the fitted rig and {n - 1} drawn from the fit's plausible set{where}{pairs}"
    return f"{n} rigs: the rig and {n - 1} drawn around it (robustness ranges, each overlap about its own value)"


def calibrate_rigs(rigs: Sequence[RigParams], progress: Callable[[int, int], Any] | None = None,
                   workers: int | None = None) -> tuple:
    """Each rig's deadband calibration, learned with the rig-aware programme (paper §4.1), in rig order.

    The learning runs go as one batch of learning plans (vectorised blocks on ``workers`` local
    processes; default: the CPUs); ``progress(done, total)`` counts rigs."""
    from ..runs import run
    from ..sim.plan import prepare_learning
    from ..sim.rig_defaults import calibration_scenario

    plans = [prepare_learning(rig, calibration_scenario(rig)) for rig in rigs]
    return tuple(f.calibration for f in run(plans, workers=workers, progress=progress).finals)


def _rig_labels(n: int, plausible: bool) -> tuple[str, ...]:
    first = "fitted" if plausible else "rig"
    other = "plausible" if plausible else "sampled"
    return (first, *(f"{other} {i}" for i in range(1, n)))


def measure_limits(objective: Objective, workers: int | None = None, backend: str = "local",
                   scheduler: str | None = None) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
    """Per rig and scenario, the chatter limit (:func:`~pneuservo.tuning.objective.chatter_limit`) and the RMS limit
    (:func:`~pneuservo.tuning.objective.rms_limit`), from one run of the scenarios as they are (the rig's starting
    gains: :func:`~pneuservo.sim.rig_defaults.rig_scenario` puts them in; a baseline's shipped gains)."""
    from ..runs import run
    from .objective import chatter_limit, rms_limit

    rows = run(objective.plans(0, {"apc": {}, "baseline": {}}), metrics=tuning_metrics, workers=workers,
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
                    workers: int | None = None, backend: str = "local", scheduler: str | None = None,
                    ties: tuple = (), rigs: Sequence[RigParams] | None = None) -> Objective:
    """The objective of a study on ``rig`` (module docstring, steps 1–3).

    ``plausible``: a fit's table (the rig set of :func:`tuning_rigs`); ``rigs``: the set itself instead (a fitted
    rig first and rigs of its plausible set, as a study wrote them: ``robust`` and ``plausible`` are then not
    used); ``amplitude``, ``offset``:
    :func:`tuning_scenarios`; ``reject``: measure the chatter and RMS limits with the starting gains
    (:func:`measure_limits`; one run per rig and scenario, on ``workers``/``backend``), else
    only failed runs reject a trial; ``ties``: :attr:`~pneuservo.tuning.objective.Objective.ties`.
    """
    scs = tuning_scenarios(controller, rig, scenarios, move, amplitude, offset)
    given_set = rigs is not None
    rigs = tuple(rigs) if given_set else tuning_rigs(rig, robust, robust_seed, plausible)
    if calibrations is None:
        calibrations = calibrate_rigs(rigs, progress, workers) if controller == "apc" else (None,) * len(rigs)
    w = tuple(1.0 for _ in scs) if weights is None else tuple(float(x) for x in weights)
    objective = Objective(controller, scs, w, rigs, tuple(calibrations), aggregate, float(percentile),
                          names=tuple(sc.name for sc in scs), rig_labels=_rig_labels(len(rigs), given_set or plausible is not None),
                          ties=tuple(ties))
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
    from ..runs import run

    labels = list(sets)
    plans = []
    for i, label in enumerate(labels):
        over = {"apc": {}, "baseline": {}} if sets[label] is None else values_to_overrides(space, sets[label])
        plans.extend(objective.plans(i, over))
    batch = run(plans, metrics=tuning_metrics, workers=workers, backend=backend, scheduler=scheduler)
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
                per_rig.append({"rig": r["rig"], "label": objective.rig_label(r["rig"]), "cost": row_cost(r),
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


def tune(controller: str = "apc", rig: RigParams | None = None, config: StudyConfig | None = None, *,
         scenarios: Sequence[Any] = DEFAULT_SCENARIOS, weights: Sequence[float] | None = None,
         robust: int | None = None, robust_seed: int = 0, aggregate: str = "mean", percentile: float = 90.0,
         params: Sequence[Dimension] = (), move: bool = True, compare: bool = True,
         plausible: dict | None = None, plausible_source: Any = None, amplitude: float | None = None,
         offset: float | None = None, reject: bool = True, predict: int | None = None,
         trust: float | None | str = "auto",
         progress: Callable[[str, int, int, float], Any] | None = None) -> TuneResult:
    """Tune ``controller`` on ``rig`` (default: the paper's rig); the module docstring lists the steps.

    ``plausible``: the ``plausible`` table of the rig's fit (:func:`load_plausible`; its file
    ``plausible_source`` is only named in the report); ``robust``: rigs in all, the rig itself
    included (default: :data:`DEFAULT_PLAUSIBLE_RIGS` with ``plausible``, else the rig alone;
    :func:`tuning_rigs`). ``amplitude``, ``offset`` (m): the moved catalogue scenarios' references
    (:func:`tuning_scenarios`). ``reject``: chatter and RMS limits from the starting gains
    (:func:`measure_limits`). ``progress(stage, done, total, best_cost)`` reports the
    calibrations (``"calibration"``) and the trials (``"trials"``). ``predict``: rigs of the prediction
    set with ``plausible`` (default :data:`PREDICTION_RIGS`, the fitted one included; 0 or 1: the prediction
    is the range over the rigs tuned on), drawn with seed ``robust_seed + 1`` (none of the rigs tuned on
    but the fitted one). ``trust``: each default box narrowed to the rig's starting gains ×/÷ this factor
    (reaching the shipped gains too; ``params`` still replace boxes); ``"auto"``: :func:`model_trust` of
    ``plausible``; None: the full boxes.
    """
    from ..plant.rig_params import default_rig

    rig = default_rig() if rig is None else rig
    config = StudyConfig() if config is None else config
    if robust is None:
        robust = DEFAULT_PLAUSIBLE_RIGS if plausible is not None else 0
    factor = model_trust(plausible) if trust == "auto" else trust
    base = default_space(controller, rig)
    ties: tuple = ()
    if factor is not None:
        from .commission import trust_space

        unclipped = start_values(controller, rig, base, clip=False)
        base = trust_space(controller, base, unclipped, float(factor), include=shipped_values(controller, base))
        if controller == "apc":  # G_v follows G_fd at the rig's starting ratio (objective.tied_gains)
            ties = (("g_v", "g_fd", unclipped["g_v"] / unclipped["g_fd"]),)
            base = tuple(d for d in base if d.name != "g_v")
    space = apply_dimensions(base, params)
    if any(d.name == "g_v" for d in space):  # the user's own box for G_v: searched on its own
        ties = ()
    t0 = time.perf_counter()
    cal_progress = None if progress is None else (lambda d, n: progress("calibration", d, n, math.nan))
    objective = build_objective(controller, rig, scenarios, weights, robust, robust_seed, aggregate, percentile,
                                move, progress=cal_progress, plausible=plausible, amplitude=amplitude, offset=offset,
                                reject=reject, workers=config.workers, backend=config.backend,
                                scheduler=config.scheduler, ties=ties)
    cal_s = time.perf_counter() - t0
    start = start_values(controller, rig, space)
    check_boxes(objective, space, start, params)
    trial_progress = None if progress is None else (lambda d, n, best: progress("trials", d, n, best))
    # the rig's starting gains first, then the shipped ones (a rig close to the paper's may prefer them)
    outcome = run_study(objective, space, config, start=[start, shipped_values(controller, space)],
                        progress=trial_progress)
    result = TuneResult(controller, outcome, tuple(space), objective, objective.names, calibration_seconds=cal_s,
                        config=config, rig=rig,
                        rig_set=rig_set_note(objective.rigs, plausible is not None, plausible_source),
                        model_verdict=plausible.get("verdict") if plausible is not None else None)
    result.values = {"shipped": shipped_values(controller, space), "start": start, "tuned": dict(outcome.best_values)}
    if factor is not None:
        level = plausible.get("verdict") if plausible is not None and trust == "auto" else None
        tied = f"; G_v follows G_fd at their starting ratio {ties[0][2]:.4g}" if ties else ""
        result.warnings.append(f"each gain searched within ×/÷ {float(factor):g} of the rig's starting gains (and up to "
                               "the shipped ones)" + tied + (f": the fit is {level!r} (docs/tuning.md, \"How far a fit "
                                                              "is trusted\")" if level else ""))
    if compare:
        # the rig's settings (f0, …) stay in all three: they belong to the rig, not to the gains
        sets = {"shipped": result.values["shipped"], "start": start, "tuned": outcome.best_values}
        result.comparison = evaluate_sets(objective, space, sets, config.workers, config.backend, config.scheduler)
        n = PREDICTION_RIGS if predict is None else int(predict)
        if plausible is not None and n > 1:
            result.prediction_set = prediction_set(controller, rig, plausible, space,
                                                   {"shipped": sets["shipped"], "tuned": sets["tuned"]}, n,
                                                   robust_seed + 1, scenarios=scenarios, weights=weights, move=move,
                                                   amplitude=amplitude, offset=offset, config=config,
                                                   source=plausible_source, progress=cal_progress, ties=ties)
    return result


#: the most boxes of ``--param`` whose every corner :func:`check_boxes` prepares (2ⁿ corners); beyond, each end alone
MAX_CORNER_BOXES = 4


def check_boxes(objective: Objective, space: Sequence[Dimension], start: dict[str, float],
                boxes: Sequence[Dimension]) -> None:
    """Refuse ``boxes`` (the user's ``--param``) whose corners make a controller that no run accepts: a box
    of ``m_max`` below the starting ``m_init``, an ``f0`` box over its cap, two boxes that cross. Every corner
    of up to :data:`MAX_CORNER_BOXES` boxes (each end of each box beyond that), the other values at the start,
    is prepared as a trial's runs are (on every rig and scenario of ``objective``), before any trial runs.

    Raises
    ------
    ParameterError
        One line naming the box, the corner and what the run refused there.
    """
    import itertools

    boxes = [d for d in boxes if d.name in start]
    if not boxes:
        return
    if len(boxes) <= MAX_CORNER_BOXES:
        corners = [dict(zip((d.name for d in boxes), ends)) for ends in itertools.product(*((d.lo, d.hi) for d in boxes))]
    else:
        corners = [{d.name: end} for d in boxes for end in (d.lo, d.hi)]
    for corner in corners:
        try:
            objective.plans(0, values_to_overrides(space, {**start, **corner}))
        except ParameterError as exc:
            named = ", ".join(f"--param {d.name}={d.lo:g}:{d.hi:g}" for d in boxes if d.name in corner)
            at = ", ".join(f"{k} = {v:g}" for k, v in corner.items())
            raise ParameterError(f"{named}: no run accepts the controller at {at} (the other values at the rig's "
                                 f"start): {exc}") from None


def prediction_set(controller: str, rig: RigParams, plausible: dict, space: Sequence[Dimension],
                   sets: dict[str, dict[str, float] | None], n: int, seed: int, *,
                   scenarios: Sequence[Any] = DEFAULT_SCENARIOS, weights: Sequence[float] | None = None,
                   move: bool = True, amplitude: float | None = None, offset: float | None = None,
                   config: StudyConfig | None = None, source: Any = None,
                   progress: Callable[[int, int], Any] | None = None, ties: tuple = ()) -> dict[str, Any]:
    """``sets`` (label → values of ``space``) on ``n`` rigs of the fit's plausible set drawn with ``seed`` (the
    fitted ``rig`` first; each calibrated on itself), with the chatter and RMS limits of the rig's starting gains
    on each: ``{"rig_set", "rig_labels", "comparison"}`` (:func:`evaluate_sets`)."""
    config = StudyConfig() if config is None else config
    objective = build_objective(controller, rig, scenarios, weights, n, seed, move=move, progress=progress,
                                plausible=plausible, amplitude=amplitude, offset=offset, reject=True,
                                workers=config.workers, backend=config.backend, scheduler=config.scheduler, ties=ties)
    where = f" ({source})" if source is not None else ""
    note = (f"{n} rigs: the fitted rig and {n - 1} drawn afresh from the fit's plausible set{where} "
            f"(seed {seed}; not the rigs tuned on)")
    return {"rig_set": note, "rig_labels": [objective.rig_label(r) for r in range(len(objective.rigs))],
            "comparison": evaluate_sets(objective, space, sets, config.workers, config.backend, config.scheduler)}
