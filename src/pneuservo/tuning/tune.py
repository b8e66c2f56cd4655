"""``pneuservo tune``: gains for the user's rig, end to end.

1. the rig (the user's ``rig.toml``, or one fitted from their logs by ``pneuservo identify``)
   and, in robust mode, rigs sampled around it (:meth:`~pneuservo.sim.rig_sampling.RobustnessRanges.around`);
2. each rig's deadband calibration with the rig-aware programme
   (:func:`~pneuservo.sim.rig_defaults.calibration_scenario`; the paper's controller only);
3. the scenario set moved to the rig (:func:`~pneuservo.sim.rig_defaults.rig_scenario`) and the
   cost of :mod:`~pneuservo.tuning.objective`;
4. the study (:func:`~pneuservo.tuning.study.run_study`), whose first trials are the rig's
   starting gains and the shipped gains;
5. the shipped, starting and tuned gains run once more on every scenario for the report.

A study on a real rig (``--io``) runs each trial as one bounded experiment through the
real-time runtime (:func:`tune_on_rig`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from ..params import ParameterError
from ..plant.rig_params import RigParams
from .objective import DEFAULT_SCENARIOS, FAIL_COST, Objective, run_cost, tuning_metrics
from .space import CONTROLLERS, Dimension, apply_dimensions, default_space, values_to_overrides
from .study import StudyConfig, StudyOutcome, run_study

__all__ = ["TuneResult", "tuning_scenarios", "tuning_rigs", "calibrate_rigs", "build_objective", "start_values",
           "shipped_values", "evaluate_sets", "tune", "tune_on_rig", "MAX_ROBUST_RIGS"]

#: most rigs one robust study samples (each runs every scenario in every trial)
MAX_ROBUST_RIGS = 256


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


def tuning_scenarios(controller: str, rig: RigParams, names: Sequence[Any] = DEFAULT_SCENARIOS,
                     move: bool = True) -> tuple:
    """The scenario set for ``controller`` on ``rig``.

    Catalogue scenarios given by name are moved to the rig (references and loads as shares of
    its stroke and force: :func:`~pneuservo.sim.rig_defaults.rig_scenario`) unless ``move`` is
    false; scenario files and :class:`~pneuservo.sim.scenario.Scenario` objects run as written
    (their author wrote them for the rig). The rig's starting gains and settings apply to all.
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
        sc = rig_scenario(sc, rig, move and isinstance(n, str) and n in builtin_scenario_names())
        out.append(sc)
    return tuple(out)


def tuning_rigs(rig: RigParams, robust: int = 0, seed: int = 0) -> tuple[RigParams, ...]:
    """``rig`` alone (``robust = 0``), or ``robust`` rigs sampled around it with the robustness study's sampler."""
    from ..sim.rig_sampling import RobustnessRanges, rig_from_sample, sample_rigs

    if isinstance(robust, bool) or not isinstance(robust, int) or not 0 <= robust <= MAX_ROBUST_RIGS:
        raise ParameterError(f"--robust {robust!r}: must be a whole number in [0, {MAX_ROBUST_RIGS}] (0: the rig alone)")
    if robust == 0:
        return (rig,)
    ranges = RobustnessRanges.around(rig)
    return tuple(rig_from_sample(s, base=rig) for s in sample_rigs(robust, seed, ranges))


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


def build_objective(controller: str, rig: RigParams, scenarios: Sequence[Any] = DEFAULT_SCENARIOS,
                    weights: Sequence[float] | None = None, robust: int = 0, robust_seed: int = 0,
                    aggregate: str = "mean", percentile: float = 90.0, move: bool = True,
                    calibrations: Sequence[Any] | None = None,
                    progress: Callable[[int, int], Any] | None = None) -> Objective:
    """The objective of a study on ``rig`` (module docstring, steps 1–3)."""
    scs = tuning_scenarios(controller, rig, scenarios, move)
    rigs = tuning_rigs(rig, robust, robust_seed)
    if calibrations is None:
        calibrations = calibrate_rigs(rigs, progress) if controller == "apc" else (None,) * len(rigs)
    w = tuple(1.0 for _ in scs) if weights is None else tuple(float(x) for x in weights)
    return Objective(controller, scs, w, rigs, tuple(calibrations), aggregate, float(percentile),
                     names=tuple(sc.name for sc in scs))


def _gain_values(controller: str, gains: Any, space: Sequence[Dimension], settings: Any = None) -> dict[str, float]:
    out = {}
    for d in space:
        src = settings if d.section == "settings" else gains
        out[d.name] = float(getattr(src, d.name))
    return out


def start_values(controller: str, rig: RigParams, space: Sequence[Dimension]) -> dict[str, float]:
    """Where a study starts: the rig's starting gains (:func:`~pneuservo.sim.rig_defaults.rig_gains`;
    the baselines' shipped gains), moved into the box of each dimension."""
    from ..control import ApcSettings
    from ..control.baselines import BASELINE_GAINS
    from ..sim.rig_defaults import rig_gains, rig_settings

    if controller == "apc":
        settings = dataclasses.replace(ApcSettings(), **rig_settings(rig))
        v = _gain_values(controller, rig_gains(rig), space, settings)
    else:
        v = _gain_values(controller, BASELINE_GAINS[controller](), space)
    return {d.name: min(max(v[d.name], d.lo), d.hi) for d in space}


def shipped_values(controller: str, space: Sequence[Dimension]) -> dict[str, float]:
    """The shipped gains (tuned for the paper's rig), unclipped."""
    from ..control import ApcGains, ApcSettings
    from ..control.baselines import BASELINE_GAINS

    if controller == "apc":
        return _gain_values(controller, ApcGains(), space, ApcSettings())
    return _gain_values(controller, BASELINE_GAINS[controller](), space)


def evaluate_sets(objective: Objective, space: Sequence[Dimension], sets: dict[str, dict[str, float] | None],
                  workers: int | None = None, backend: str = "local", scheduler: str | None = None
                  ) -> dict[str, dict[str, Any]]:
    """Run each named set of values (None: the scenarios as they are) on the objective.

    Returns ``{label: {"cost", "per_scenario": [{"scenario", "cost", "rms_norm", "rms_error_mm", "chatter",
    "saturation"}, ...]}}``,
    the per-scenario figures averaged over the objective's rigs.
    """
    from ..sim.batch import run_batch

    labels = list(sets)
    variants = []
    for i, label in enumerate(labels):
        over = {"apc": {}, "baseline": {}} if sets[label] is None else values_to_overrides(space, sets[label])
        variants.extend(objective.variants(i, over))
    batch = run_batch(variants, metrics=tuning_metrics, workers=workers, backend=backend, scheduler=scheduler)
    costs = objective.trial_costs(batch.rows)
    out: dict[str, dict[str, Any]] = {}
    for i, label in enumerate(labels):
        per = []
        for s, name in enumerate(objective.names):
            rows = [r for r in batch.rows if r["trial"] == i and r["scenario"] == s]
            rms = [r["rms_norm"] if r.get("finite") else math.inf for r in rows]
            err = [r["rms_error"] * 1e3 if r.get("finite") else math.inf for r in rows]
            per.append({"scenario": name, "cost": sum(run_cost(r) for r in rows) / len(rows),
                        "rms_norm": sum(rms) / len(rms), "rms_error_mm": sum(err) / len(err),
                        "chatter": sum(r.get("chatter", math.nan) for r in rows) / len(rows),
                        "saturation": sum(r.get("saturation", math.nan) for r in rows) / len(rows)})
        out[label] = {"cost": costs[i][0], "per_scenario": per}
    return out


def tune(controller: str = "apc", rig: RigParams | None = None, config: StudyConfig | None = None, *,
         scenarios: Sequence[Any] = DEFAULT_SCENARIOS, weights: Sequence[float] | None = None, robust: int = 0,
         robust_seed: int = 0, aggregate: str = "mean", percentile: float = 90.0,
         params: Sequence[Dimension] = (), move: bool = True, compare: bool = True,
         progress: Callable[[str, int, int, float], Any] | None = None) -> TuneResult:
    """Tune ``controller`` on ``rig`` (default: the paper's rig); the module docstring lists the steps.

    ``progress(stage, done, total, best_cost)`` reports the calibrations (``"calibration"``) and the
    trials (``"trials"``).
    """
    from ..plant.rig_params import default_rig

    rig = default_rig() if rig is None else rig
    config = StudyConfig() if config is None else config
    space = apply_dimensions(default_space(controller, rig), params)
    t0 = time.perf_counter()
    cal_progress = None if progress is None else (lambda d, n: progress("calibration", d, n, math.nan))
    objective = build_objective(controller, rig, scenarios, weights, robust, robust_seed, aggregate, percentile,
                                move, progress=cal_progress)
    cal_s = time.perf_counter() - t0
    start = start_values(controller, rig, space)
    trial_progress = None if progress is None else (lambda d, n, best: progress("trials", d, n, best))
    # the rig's starting gains first, then the shipped ones (a rig close to the paper's may prefer them)
    outcome = run_study(objective, space, config, start=[start, shipped_values(controller, space)],
                        progress=trial_progress)
    result = TuneResult(controller, outcome, tuple(space), objective, objective.names, calibration_seconds=cal_s,
                        config=config, rig=rig)
    result.values = {"shipped": shipped_values(controller, space), "start": start, "tuned": dict(outcome.best_values)}
    if compare:
        # the rig's settings (f0, …) stay in all three: they belong to the rig, not to the gains
        sets = {"shipped": result.values["shipped"], "start": start, "tuned": outcome.best_values}
        result.comparison = evaluate_sets(objective, space, sets, config.workers, config.backend, config.scheduler)
    return result


def tune_on_rig(io_path: Any, calibration: Any, controller: str = "apc", config: StudyConfig | None = None, *,
                scenarios: Sequence[Any] = ("position_adaptive",), params: Sequence[Dimension] = (),
                move: bool = True, rest: float = 2.0,
                progress: Callable[[str, int, int, float], Any] | None = None,
                run: Callable[..., Any] | None = None) -> TuneResult:
    """Tune on the rig of an I/O file: each trial one bounded experiment per scenario through the runtime.

    Every experiment runs under the runtime's safety rules ([io.safety]; the valves go to 5 V at
    the first breach, which costs the trial :data:`~pneuservo.tuning.objective.FAIL_COST`); the
    study never runs more trials than its budget, and an interrupted trial counts against it
    (a real rig's experiment is not repeated behind the user's back). ``rest`` s separates
    experiments (both valves at 5 V). ``run`` replaces :func:`pneuservo.rt.session.run_on_rig`
    (tests).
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
    space = apply_dimensions(default_space(controller, rig), params)
    scs = tuning_scenarios(controller, rig, scenarios, move)
    objective = Objective(controller, scs, tuple(1.0 for _ in scs), (rig,), (calibration,),
                          names=tuple(sc.name for sc in scs))
    runner = run_on_rig if run is None else run

    def evaluate(pairs: list[tuple[int, dict]]) -> dict[int, tuple[float, list]]:
        out = {}
        for trial, over in pairs:
            costs = []
            for sc in scs:
                changes = ({"apc": _merge(sc.apc, over["apc"])} if controller == "apc"
                           else {"baseline": _merge(sc.baseline, over["baseline"])})
                report = runner(sc.replace(**changes), cfg, calibration, None, install_signals=True)
                ok = report.outcome.completed and report.outcome.trip is None and report.result is not None
                costs.append(run_cost(tuning_metrics(report.result, sc)) if ok else FAIL_COST)
                if rest > 0:
                    time.sleep(rest)
            out[trial] = (sum(costs) / len(costs), [costs])
        return out

    trial_progress = None if progress is None else (lambda d, n, best: progress("trials", d, n, best))
    outcome = run_study(objective, space, config, start=start_values(controller, rig, space),
                        progress=trial_progress, evaluate=evaluate, requeue_interrupted=False,
                        context={"io": cfg})  # its safety limits decide which trials trip
    result = TuneResult(controller, outcome, tuple(space), objective, objective.names, config=config,
                        rig_note=f"On the rig of {io_path}, one experiment per trial and scenario.", rig=rig)
    result.values = {"shipped": shipped_values(controller, space), "start": start_values(controller, rig, space),
                     "tuned": dict(outcome.best_values)}
    return result


def _merge(base: dict, over: dict) -> dict:
    from ..params import deep_merge

    return deep_merge(base, over)
