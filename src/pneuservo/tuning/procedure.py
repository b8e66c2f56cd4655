"""Gain tuning on a simulated rig: the paper's §2.8 procedure as budgeted coordinate searches.

The paper tunes by hand, in order: ``G_f, G_v, G_fd`` (force), ``K, Λ, G_s`` (position),
``G_Ψ`` (force tracking with the deadband learning), ``G_Γ`` (position with Θ adapting),
and asks for a "separate gain optimization routine" as future work (§5). This module is
that routine, for any rig model a user can simulate (``rig_base``):

* a :class:`Stage` is a set of gains (each a :class:`Param` with a box, searched in log
  space) and the catalogue scenarios on which they are judged;
* :func:`stage_cost` runs the scenarios through :func:`pneuservo.runs.run`
  and returns the mean of ``rms_norm`` (RMS error over the steady-state window divided by
  the reference's peak-to-peak) plus penalties: valve-command chatter (mean |Δu| per
  sample, V), saturation fraction, and a large constant for a non-finite or diverged run;
* :func:`tune_stage` minimises it by a coordinate search (each gain tried ×/÷ a factor,
  the factor halved when no move helps) under a hard budget of closed-loop runs;
* :func:`apc_stages` and :func:`baseline_stage` are the stages used for the shipped
  defaults (docs/tuning.md), with the same cost and budget for the paper's controller
  and for each baseline.

Only what the controller may know enters a cost: measured tracking errors and commands.
The true valve overlaps are never used (the deadband stage is judged on force tracking
and on whether the learned boundaries settle, as on a real rig).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..params import ParameterError, deep_merge
from .objective import CHATTER_WEIGHT, FAIL_COST, SATURATION_WEIGHT, row_cost, row_failed, tuning_metrics

__all__ = ["Param", "Stage", "Evaluation", "StageResult", "stage_cost", "tune_stage",
           "apc_stages", "baseline_stage", "tune_apc", "apply_values", "BASELINE_PARAMS", "CHATTER_WEIGHT", "SATURATION_WEIGHT",
           "FAIL_COST"]

# CHATTER_WEIGHT, SATURATION_WEIGHT and FAIL_COST are tuning.objective's: one cost for a run, both searches


@dataclass(frozen=True)
class Param:
    """One tuned gain: where it lives, its box, its start value (``None``: the current default).

    ``section`` is ``"gains"`` or ``"settings"`` (the paper's controller, ``scenario.apc``)
    or ``"baseline"`` (``scenario.baseline``).
    """

    name: str
    lo: float
    hi: float
    section: str = "gains"
    start: float | None = None

    def __post_init__(self) -> None:
        if self.section not in ("gains", "settings", "baseline"):
            raise ParameterError(f"Param {self.name!r}: section = {self.section!r}; allowed: 'gains', 'settings', 'baseline'")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and 0.0 < self.lo < self.hi):
            raise ParameterError(f"Param {self.name!r}: need finite 0 < lo < hi (log-space search), got lo = {self.lo!r}, hi = {self.hi!r}")
        if self.start is not None and not self.lo <= self.start <= self.hi:
            raise ParameterError(f"Param {self.name!r}: start = {self.start!r} outside [{self.lo}, {self.hi}]")


@dataclass(frozen=True)
class Stage:
    """A tuning stage: the gains searched and the scenarios (catalogue names or objects) that judge them."""

    name: str
    params: tuple[Param, ...]
    scenarios: tuple[Any, ...]
    fixed: dict = field(default_factory=dict)
    deadband_stage: bool = False

    def __post_init__(self) -> None:
        if not self.params:
            raise ParameterError(f"Stage {self.name!r}: no parameters to tune")
        if not self.scenarios:
            raise ParameterError(f"Stage {self.name!r}: no scenarios to judge the gains on")
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ParameterError(f"Stage {self.name!r}: parameter names repeat: {names}")


@dataclass
class Evaluation:
    values: dict
    cost: float
    parts: list


@dataclass
class StageResult:
    """Outcome of :func:`tune_stage`: best values, their cost, the start cost and every evaluation."""

    stage: str
    best: dict
    best_cost: float
    start: dict
    start_cost: float
    evaluations: list = field(default_factory=list)
    seconds: float = 0.0

    @property
    def n_evaluations(self) -> int:
        return len(self.evaluations)


def _scenario(obj: Any):
    from ..sim.scenario import Scenario, builtin_scenario

    sc = builtin_scenario(obj) if isinstance(obj, str) else obj
    if not isinstance(sc, Scenario):
        raise ParameterError(f"tuning: a scenario must be a Scenario or a built-in name, got {type(obj).__name__}")
    return sc


def apply_values(scenario, values: dict, params: Sequence[Param], fixed: dict | None = None):
    """``scenario`` with the tuned ``values`` (and ``fixed`` overrides) written into its apc/baseline tables."""
    apc = deep_merge(scenario.apc, (fixed or {}).get("apc", {}))
    base = deep_merge(scenario.baseline, (fixed or {}).get("baseline", {}))
    for p in params:
        v = float(values[p.name])
        if p.section == "baseline":
            base[p.name] = v
        else:
            apc = deep_merge(apc, {p.section: {p.name: v}})
    return scenario.replace(apc=apc, baseline=base)


def _deadband_cost(result, scenario, rig) -> tuple[float, dict]:
    """Deadband stage: force RMS of the last segment, plus how far the boundaries moved
    between the end of the first and of the last segment (they should settle), plus chatter."""
    from ..sim.metrics import deadband_learning_metrics

    d = deadband_learning_metrics(result, scenario, rig)
    segs = d["segments"]
    p2p = 2.0 * abs(getattr(scenario.reference, "amplitude", 1.0)) or 1.0
    last = 0.5 * (segs[-1]["rms_f1"] + segs[-1]["rms_f2"]) / p2p
    moved = max(abs(segs[0][k] - segs[-1][k]) for k in ("d_n1", "d_p1", "d_n2", "d_p2"))
    du = 0.5 * (np.mean(np.abs(np.diff(result["u1"]))) + np.mean(np.abs(np.diff(result["u2"]))))
    ok = math.isfinite(last) and last < 1.0
    cost = last + 0.05 * moved + CHATTER_WEIGHT * du if ok else FAIL_COST
    return float(cost), {"scenario": scenario.name, "rms_norm_last": float(last), "moved": float(moved),
                         "chatter": float(du), "ok": bool(ok)}


def stage_cost(stage: Stage, values: dict, rig_base=None, calibration=None) -> tuple[float, list]:
    """Mean cost of ``values`` over the stage's scenarios (one closed-loop run each)."""
    from ..runs import run
    from ..sim.plan import prepare

    total, parts = 0.0, []
    for obj in stage.scenarios:
        sc = apply_values(_scenario(obj), values, stage.params, stage.fixed)
        try:
            if stage.deadband_stage:  # the learning scenario itself, from the initial deadband guess
                plan = prepare(sc, rig=rig_base, rig_defaults=False)
                res = run(plan)
                c, part = _deadband_cost(res, sc, plan.rig)
            else:
                res = run(prepare(sc, rig=rig_base, rig_defaults=False, calibration=calibration))
                row = tuning_metrics(res, sc)
                c = row_cost(row)
                part = {"scenario": sc.name, "rms_norm": row["rms_norm"], "rms": row["rms_error"],
                        "chatter": row["chatter"], "saturation": row["saturation"], "ok": not row_failed(row)}
        except (FloatingPointError, ZeroDivisionError, ValueError) as exc:  # a diverged run is a bad candidate
            c, part = FAIL_COST, {"scenario": sc.name, "error": str(exc), "ok": False}
        total += c
        parts.append(part)
    return total / len(stage.scenarios), parts


def _start_values(stage: Stage, start: dict | None) -> dict:
    from ..control import ApcGains, ApcSettings

    vals = {}
    for p in stage.params:
        if start and p.name in start:
            v = float(start[p.name])
        elif p.start is not None:
            v = p.start
        elif p.section == "gains":
            v = float(getattr(ApcGains(), p.name))
        elif p.section == "settings":
            v = float(getattr(ApcSettings(), p.name))
        else:
            raise ParameterError(f"Param {p.name!r}: a baseline parameter needs a start value")
        vals[p.name] = min(max(v, p.lo), p.hi)
    return vals


def tune_stage(stage: Stage, budget: int = 40, start: dict | None = None, factor: float = 2.0,
               min_factor: float = 1.05, rig_base=None, calibration=None,
               progress: Callable[[Evaluation], Any] | None = None) -> StageResult:
    """Coordinate search in log space under a budget of ``budget`` cost evaluations.

    Each gain in turn is multiplied and divided by ``factor`` (clipped to its box); a move
    is kept if it lowers the cost. After a sweep with no improvement the factor is
    square-rooted, down to ``min_factor``. Returns the best values found.

    Raises
    ------
    ParameterError
        If ``budget < 1``, ``factor <= 1`` or ``min_factor`` not in (1, factor].
    """
    if not isinstance(stage, Stage):
        raise ParameterError(f"tune_stage: stage must be a Stage, got {type(stage).__name__}")
    if not (isinstance(budget, int) and budget >= 1):
        raise ParameterError(f"tune_stage: budget = {budget!r}: must be an integer ≥ 1 (closed-loop evaluations)")
    if not (math.isfinite(factor) and factor > 1.0):
        raise ParameterError(f"tune_stage: factor = {factor!r}: must be > 1")
    if not (1.0 < min_factor <= factor):
        raise ParameterError(f"tune_stage: min_factor = {min_factor!r}: must lie in (1, factor]")
    t0 = time.time()
    evals: list[Evaluation] = []
    cache: dict = {}

    def cost(vals: dict) -> float:
        key = tuple(round(math.log(vals[p.name]), 9) for p in stage.params)
        if key in cache:
            return cache[key]
        c, parts = stage_cost(stage, vals, rig_base, calibration)
        ev = Evaluation(dict(vals), c, parts)
        evals.append(ev)
        if progress is not None:
            progress(ev)
        cache[key] = c
        return c

    x = _start_values(stage, start)
    fx = cost(x)
    start_vals, start_cost = dict(x), fx
    f = factor
    while len(evals) < budget and f >= min_factor:
        improved = False
        for p in stage.params:
            for mult in (f, 1.0 / f):
                if len(evals) >= budget:
                    break
                cand = _moved(x, p, mult)
                if cand is None:
                    continue
                fc = cost(cand)
                if fc < fx:
                    x, fx, improved = cand, fc, True
                    # keep going in the same direction while it helps
                    while len(evals) < budget:
                        nxt = _moved(x, p, mult)
                        if nxt is None:
                            break
                        fn = cost(nxt)
                        if fn < fx:
                            x, fx = nxt, fn
                        else:
                            break
                    break
        if not improved:
            f = math.sqrt(f)
    return StageResult(stage.name, x, fx, start_vals, start_cost, evals, time.time() - t0)


def _moved(x: dict, p: Any, mult: float) -> dict | None:
    """The values ``x`` with gain ``p`` multiplied by ``mult`` and clipped to its box; None if that leaves it
    where it is (at a bound of its box)."""
    moved = dict(x)
    moved[p.name] = min(max(x[p.name] * mult, p.lo), p.hi)
    return None if moved[p.name] == x[p.name] else moved


# --------------------------------------------------------------------------- stages used for the defaults


def _no_cal(name: str, **changes):
    from ..sim.scenario import Calibration, builtin_scenario

    return builtin_scenario(name).replace(calibration=Calibration.NONE, **changes)


def apc_stages() -> list[Stage]:
    """The paper's §2.8 order on the catalogue scenarios (docs/tuning.md).

    1. force: ``G_f, G_fd`` on the blocked-rod 1 Hz and 3 Hz sines (deadband at its
       nominal 0.45 V, frozen — nothing learned yet). ``G_f`` is boxed at 0.42 V/(N·m)
       (g = 150 /s): at the overlap edge the spline inverse has ≈ 3× the slope of the real
       valve, so the blocked-rod optimum (≈ 1.2) limit-cycles there and chatters in
       position mode (docs/tuning.md);
    2. position: ``G_v, K, Λ, G_s`` with Θ frozen on the 1 Hz sine and the 5 Hz sine
       (the paper tunes ``G_v`` with the rod moving; in simulation the moving rod is the
       position run); the search starts from K = 10 N·s/m, Λ = 100 /s, because the
       paper-derived K = 40, Λ = 300 chatters and a local search cannot leave that plateau;
    3. deadband: ``G_Ψ`` (b0, d_n, d_p) on the deadband-learning run;
    4. model: ``G_Γ`` (m, c, k, η) on the adaptive 1 Hz sine, unloaded and loaded.
    """
    g = "gains"
    return [
        Stage("force", (Param("g_f", 0.02, 0.42, g), Param("g_fd", 2e-4, 2e-2, g)),
              (_no_cal("force_sine_1hz"), _no_cal("force_sine_3hz"))),
        Stage("position", (Param("g_v", 1e-4, 1e-2, g), Param("k", 1.0, 200.0, g, 10.0), Param("lam", 10.0, 1000.0, g, 100.0),
                           Param("g_s", 0.05, 50.0, g)),
              (_no_cal("position_no_adapt"), _no_cal("position_sine_5hz", adapt_theta=False))),
        Stage("deadband", (Param("gpsi_b0", 1e-4, 0.1, g), Param("gpsi_dn", 1e-5, 3e-2, g),
                           Param("gpsi_dp", 1e-5, 3e-2, g)),
              ("deadband_learning",), deadband_stage=True),
        Stage("model", (Param("ggamma_m", 1e-4, 10.0, g), Param("ggamma_c", 1e-3, 1e3, g),
                        Param("ggamma_k", 1.0, 1e6, g), Param("ggamma_eta", 0.1, 1e4, g)),
              ("position_adaptive", "position_loaded")),
    ]


#: Tuned gains, box and start (the pre-tuning default) of each baseline.
BASELINE_PARAMS: dict[str, tuple[Param, ...]] = {
    "pid": (Param("kp", 1.0, 2000.0, "baseline", 40.0), Param("ki", 1.0, 1e5, "baseline", 400.0),
            Param("kd", 1e-4, 1.0, "baseline", 0.01)),
    "pid_deadband": (Param("kp", 1.0, 2000.0, "baseline", 40.0), Param("ki", 1.0, 1e5, "baseline", 400.0),
                     Param("kd", 1e-4, 1.0, "baseline", 0.01)),
    "smc": (Param("lam", 5.0, 1000.0, "baseline", 130.0), Param("switching_gain", 0.01, 5.0, "baseline", 3.0),
            Param("boundary_layer", 1.0, 1e6, "baseline", 800.0)),
}


def baseline_stage(kind: str, scenarios: Iterable[Any] = ("position_adaptive", "position_sine_5hz")) -> Stage:
    """The position stage of a baseline: same scenarios, cost and budget as the APC's position stage."""
    from ..sim.scenario import ControllerKind

    if kind not in BASELINE_PARAMS:
        raise ParameterError(f"baseline_stage: kind = {kind!r}; allowed: {', '.join(map(repr, BASELINE_PARAMS))}")
    scs = tuple(_scenario(s).replace(controller=ControllerKind(kind)) for s in scenarios)
    return Stage(kind, BASELINE_PARAMS[kind], scs)


def tune_apc(budget: int = 40, stages: Sequence[Stage] | None = None, rig_base=None,
             progress: Callable[[str, Evaluation], Any] | None = None) -> list[StageResult]:
    """Run the stages in order; each stage starts from, and keeps, the previous stages' results.

    Before the ``model`` stage (and any later one) the deadband is learned once with the
    gains found so far (the paper freezes the learned deadband for position tracking).
    Returns one :class:`StageResult` per stage; the union of their ``best`` dicts is the
    tuned :class:`~pneuservo.control.apc.ApcGains` (``section="gains"``) and settings.
    """
    from ..runs import run
    from ..sim.plan import prepare_learning
    from ..sim.scenario import builtin_scenario

    stages = list(apc_stages() if stages is None else stages)
    fixed: dict = {"apc": {}}
    results: list[StageResult] = []
    calibration = None
    for st in stages:
        if any(isinstance(s, str) and builtin_scenario(s).calibration.value == "learn" for s in st.scenarios) \
                and not st.deadband_stage:
            learn = apply_values(builtin_scenario("deadband_learning"), {}, (), fixed)
            calibration = run(prepare_learning(rig_base, learn)).final.calibration
        st = dataclasses.replace(st, fixed=deep_merge(fixed, st.fixed))
        cb = None if progress is None else (lambda ev, name=st.name: progress(name, ev))
        res = tune_stage(st, budget=budget, rig_base=rig_base, calibration=calibration, progress=cb)
        results.append(res)
        for p in st.params:
            if p.section != "baseline":
                fixed = deep_merge(fixed, {"apc": {p.section: {p.name: res.best[p.name]}}})
    return results
