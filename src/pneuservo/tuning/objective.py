"""What a tuning study minimises: a weighted cost over a set of scenarios, on one rig or many.

Each trial's gains run every scenario of the set (default: the 1 Hz and 5 Hz sines, the loaded
vertical case and the step load, moved to the user's rig by
:func:`pneuservo.sim.rig_defaults.rig_scenario`) on each rig of the objective, with the deadband
calibration of that rig (learned once, before the study, with the rig-aware programme). The
cost of one run is

    rms_norm + CHATTER_WEIGHT · chatter + SATURATION_WEIGHT · saturation

(``rms_norm``: RMS tracking error over the steady-state window / the reference's peak-to-peak;
``chatter``: mean |Δu| per sample of both valve commands in the window, V — a limit cycle or a
chattering valve shows there; ``saturation``: fraction of samples with a valve at 0 or 10 V),
and a run that diverged, stopped, or whose error exceeds the reference's peak-to-peak costs
:data:`FAIL_COST` (instability). A rig's cost is the weighted mean over the scenarios; the
trial's cost is the mean over the rigs or, in robust mode, a high percentile of them.

Rejection: a trial with one failed run, or one run whose chatter or RMS error exceeds that run's limit
(:attr:`Objective.chatter_limits`, :func:`chatter_limit` of the starting gains' chatter and saturation
on the same rig and scenario; :attr:`Objective.rms_limits`, :func:`rms_limit`: 1.1 × the starting gains'
RMS error), costs :data:`FAIL_COST` as a whole: gains that fail on any rig of the set are
not averaged into an acceptable mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..params import ParameterError
from ..sim.plan import RunPlan, prepare

__all__ = ["Objective", "tuning_metrics", "row_cost", "row_failed", "chatter_limit", "DEFAULT_SCENARIOS", "FAIL_COST",
           "CHATTER_WEIGHT", "SATURATION_WEIGHT", "AGGREGATES", "CHATTER_LIMIT_FACTOR", "CHATTER_LIMIT_MARGIN",
           "CHATTER_LIMIT_FLOOR", "REFERENCE_SATURATION_MAX", "RMS_LIMIT_FACTOR", "rms_limit"]

#: the default scenario set (catalogue names, moved to the user's rig)
DEFAULT_SCENARIOS = ("position_adaptive", "position_sine_5hz", "position_loaded", "position_step_load")
#: cost weight of the mean |Δu| per sample (V): 1 V/sample of chatter costs as much as 5 % RMS error
CHATTER_WEIGHT = 0.05
#: cost weight of the fraction of samples with a saturated valve
SATURATION_WEIGHT = 0.2
#: cost of a run that diverged or whose error exceeds the reference's peak-to-peak
FAIL_COST = 10.0
#: how the rigs' costs combine
AGGREGATES = ("mean", "percentile")
#: a run's chatter limit: this factor times the starting gains' chatter on the same rig and scenario …
CHATTER_LIMIT_FACTOR = 1.5
#: … or that chatter plus this margin, V per sample, whichever is larger (docs/tuning.md: a smooth run
#: chatters 0.002–0.03 V per sample, the force loop's limit cycle 0.09–1.4 V)
CHATTER_LIMIT_MARGIN = 0.02
#: … and never below this, V per sample: a reference run that hardly moves its valves (pinned at a stop,
#: or resting) would otherwise reject every smooth trial (a smooth run chatters up to ≈ 0.03 V)
CHATTER_LIMIT_FLOOR = 0.04
#: a reference run with a valve saturated in more than this share of its samples sets no chatter limit:
#: its valves could not follow the reference (or the rod sat pinned at a stop), so its chatter is no
#: measure of a smooth run
REFERENCE_SATURATION_MAX = 0.2
#: a run's RMS limit: this factor times the starting gains' RMS error on the same rig and scenario (a trial
#: that buys one scenario with another, e.g. the 5 Hz sine with the 1 Hz one, is rejected)
RMS_LIMIT_FACTOR = 1.10


def tuning_metrics(result: Any, scenario: Any) -> dict[str, Any]:
    """The figures of one run a tuning cost needs (a ``metrics`` function of :func:`~pneuservo.runs.run`)."""
    from ..sim.metrics import scenario_metrics

    m = scenario_metrics(result, scenario)
    w = result.t >= scenario.metrics_start
    du = 0.5 * (np.mean(np.abs(np.diff(result["u1"][w]))) + np.mean(np.abs(np.diff(result["u2"][w]))))
    return {"finite": m["finite"], "rms_norm": float(m["rms_norm"]), "rms_error": float(m["rms_error"]),
            "chatter": float(du), "saturation": float(m.get("saturation_fraction", 0.0))}


def row_failed(row: dict[str, Any]) -> bool:
    """True when a run diverged, stopped, or its RMS error reached the reference's peak-to-peak."""
    rms = row.get("rms_norm", math.nan)
    ok = bool(row.get("finite", False)) and math.isfinite(rms) and rms < 1.0 and math.isfinite(row.get("chatter", math.nan))
    return not ok


def row_cost(row: dict[str, Any]) -> float:
    """Cost of one run from its :func:`tuning_metrics` row (module docstring)."""
    if row_failed(row):
        return FAIL_COST
    return float(row["rms_norm"] + CHATTER_WEIGHT * row["chatter"] + SATURATION_WEIGHT * row["saturation"])


def chatter_limit(reference: float, saturation: float = 0.0) -> float:
    """The chatter a run may reach, V per sample, given the starting gains' chatter ``reference`` (V per
    sample) and saturated share ``saturation`` on the same rig and scenario:
    ``max(1.5·reference, reference + 0.02 V, 0.04 V)``. No limit (inf) where the reference run failed
    (its figure is no reference; such a run is rejected anyway when it fails again) or had a valve
    saturated in more than :data:`REFERENCE_SATURATION_MAX` of its samples (the valves could not follow,
    or the rod sat at a stop with the valves at a rail: its chatter says nothing of a smooth run's)."""
    if not math.isfinite(reference) or reference < 0.0:
        return math.inf
    if not math.isfinite(saturation) or saturation > REFERENCE_SATURATION_MAX:
        return math.inf
    return float(max(CHATTER_LIMIT_FACTOR * reference, reference + CHATTER_LIMIT_MARGIN, CHATTER_LIMIT_FLOOR))


def rms_limit(reference: float) -> float:
    """The ``rms_norm`` a run may reach given the starting gains' ``reference`` (RMS error / peak-to-peak) on the
    same rig and scenario: :data:`RMS_LIMIT_FACTOR` × reference; no limit (inf) where the reference run failed."""
    if not math.isfinite(reference) or reference < 0.0 or reference >= 1.0:
        return math.inf
    return float(RMS_LIMIT_FACTOR * reference)


def tied_gains(apc: dict, ties: Sequence[tuple[str, str, float]], given: dict | None = None) -> dict:
    """``apc`` (a scenario's ``[apc]`` tables) with each tied gain set to ``ratio × source`` (``ties``:
    ``(target, source, ratio)``), for the ties whose source ``given`` sets (all, when ``given`` is None).

    Why: Eq. 23 makes the velocity feedforward ``G_v`` and the force-rate feedforward ``G_fd`` two
    faces of one chamber model; a search on a model it should not trust far (docs/tuning.md, "How far
    a fit is trusted") moves them together, at the rig's starting ratio, instead of trading one
    against the other where the model is wrong."""
    if not ties:
        return apc
    gains = dict(apc.get("gains", {}))
    for target, source, ratio in ties:
        if source in gains and (given is None or source in given):
            gains[target] = float(ratio) * float(gains[source])
    return {**apc, "gains": gains}


@dataclass(frozen=True)
class Objective:
    """The scenarios, weights and rigs a trial is judged on.

    Attributes
    ----------
    controller : str
        ``apc`` (the paper's controller) or a baseline (``pid``, ``pid_deadband``, ``smc``).
    scenarios : tuple of Scenario
        Already moved to the rig(s) (:func:`~pneuservo.sim.rig_defaults.rig_scenario`).
    weights : tuple of float
        One per scenario, ≥ 0, not all 0.
    rigs : tuple of RigParams
        The rig, or rigs sampled around it (robust mode).
    calibrations : tuple
        One deadband calibration per rig (None for the baselines).
    aggregate : str
        ``mean`` or ``percentile`` over the rigs.
    percentile : float
        The percentile of ``aggregate = "percentile"``, in (0, 100].
    names : tuple of str
        The scenarios' names (reports).
    chatter_limits : tuple of tuple of float, optional
        Per rig, per scenario: the chatter (V per sample) above which a run rejects its trial
        (:func:`chatter_limit`); None: no chatter rejection (failed runs still reject).
    rig_labels : tuple of str
        A label per rig for the reports (``fitted``, ``plausible 1``, …); default ``rig 0``, ``rig 1``, ….
    rms_limits : tuple of tuple of float, optional
        Per rig, per scenario: the ``rms_norm`` above which a run rejects its trial (:func:`rms_limit` of the
        starting gains'); None: no such rejection.
    ties : tuple of (str, str, float)
        Gains of the paper's controller that follow another: ``(target, source, ratio)`` sets
        ``target = ratio × source`` in every run whose trial sets ``source`` (:func:`tied_gains`).
    """

    controller: str
    scenarios: tuple
    weights: tuple
    rigs: tuple
    calibrations: tuple
    aggregate: str = "mean"
    percentile: float = 90.0
    names: tuple = field(default=())
    chatter_limits: tuple | None = None
    rig_labels: tuple = field(default=())
    rms_limits: tuple | None = None
    ties: tuple = field(default=())

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ParameterError("tuning objective: no scenarios")
        if len(self.weights) != len(self.scenarios):
            raise ParameterError(f"tuning objective: {len(self.weights)} weights for {len(self.scenarios)} scenarios")
        if any(not (math.isfinite(w) and w >= 0) for w in self.weights) or sum(self.weights) <= 0:
            raise ParameterError(f"tuning objective: weights = {list(self.weights)}: each ≥ 0, not all 0")
        if not self.rigs or len(self.calibrations) != len(self.rigs):
            raise ParameterError("tuning objective: one calibration per rig")
        if self.aggregate not in AGGREGATES:
            raise ParameterError(f"--aggregate {self.aggregate!r}: allowed values are {', '.join(AGGREGATES)}")
        if not (math.isfinite(self.percentile) and 0 < self.percentile <= 100):
            raise ParameterError(f"--percentile {self.percentile!r}: must lie in (0, 100]")
        if self.chatter_limits is not None:
            shape_ok = len(self.chatter_limits) == len(self.rigs) and all(
                len(row) == len(self.scenarios) for row in self.chatter_limits)
            if not shape_ok or any(not (x > 0) for row in self.chatter_limits for x in row):
                raise ParameterError("tuning objective: chatter_limits needs one positive limit (V per sample) per rig "
                                     "and scenario")
        if self.rms_limits is not None:
            shape_ok = len(self.rms_limits) == len(self.rigs) and all(
                len(row) == len(self.scenarios) for row in self.rms_limits)
            if not shape_ok or any(not (x > 0) for row in self.rms_limits for x in row):
                raise ParameterError("tuning objective: rms_limits needs one positive limit per rig and scenario")
        if self.rig_labels and len(self.rig_labels) != len(self.rigs):
            raise ParameterError("tuning objective: one label per rig")
        for tie in self.ties:
            if not (len(tie) == 3 and math.isfinite(tie[2]) and tie[2] > 0):
                raise ParameterError(f"tuning objective: tie {tie!r}: expected (target, source, ratio > 0)")

    def rig_label(self, r: int) -> str:
        """The report's name of rig ``r``."""
        return self.rig_labels[r] if self.rig_labels else f"rig {r}"

    def rejection(self, row: dict[str, Any]) -> str | None:
        """Why one run (a batch row with ``rig`` and ``scenario``) rejects its trial, or None."""
        if row_failed(row):
            return "failed"
        if self.chatter_limits is not None:
            limit = self.chatter_limits[row["rig"]][row["scenario"]]
            if row["chatter"] > limit:
                return f"chatter {row['chatter']:.3g} V > limit {limit:.3g} V"
        if self.rms_limits is not None:
            limit = self.rms_limits[row["rig"]][row["scenario"]]
            if row["rms_norm"] > limit:
                return (f"RMS {100 * row['rms_norm']:.3g} % of p-p > limit {100 * limit:.3g} % ({RMS_LIMIT_FACTOR:g} × "
                        "the starting gains')")
        return None

    @property
    def runs_per_trial(self) -> int:
        return len(self.scenarios) * len(self.rigs)

    @property
    def simulated_seconds_per_trial(self) -> float:
        return len(self.rigs) * sum(sc.duration for sc in self.scenarios)

    def plans(self, trial: int, overrides: dict[str, dict]) -> list[RunPlan]:
        """The runs of one trial: every scenario on every rig, with the trial's gains (each scenario
        runs as it is written on its rig: it was moved to the rig when the objective was built)."""
        from ..params import deep_merge

        out = []
        for r, (rig, cal) in enumerate(zip(self.rigs, self.calibrations)):
            for s, sc in enumerate(self.scenarios):
                changes: dict[str, Any] = {}
                if self.controller == "apc":
                    changes["apc"] = tied_gains(deep_merge(sc.apc, overrides["apc"]), self.ties,
                                                overrides["apc"].get("gains", {}))
                else:
                    changes["baseline"] = deep_merge(sc.baseline, overrides["baseline"])
                out.append(prepare(sc.replace(**changes), rig=rig, rig_defaults=False, calibration=cal,
                                   description={"trial": trial, "rig": r, "scenario": s}))
        return out

    def trial_costs(self, rows: Sequence[dict[str, Any]]) -> dict[int, tuple[float, list[list[float]]]]:
        """Each trial's cost and its per-rig, per-scenario run costs, from the batch's rows.

        A trial with a run that rejects it (:meth:`rejection`; a missing run counts as failed) costs
        :data:`FAIL_COST`; else the aggregate over the rigs of each rig's weighted mean."""
        by_trial: dict[int, np.ndarray] = {}
        rejected: set[int] = set()
        for row in rows:
            grid = by_trial.setdefault(row["trial"], np.full((len(self.rigs), len(self.scenarios)), np.nan))
            grid[row["rig"], row["scenario"]] = row_cost(row)
            if self.rejection(row) is not None:
                rejected.add(row["trial"])
        w = np.asarray(self.weights, dtype=float)
        out = {}
        for trial, grid in by_trial.items():
            if not np.isfinite(grid).all():
                rejected.add(trial)
            grid = np.where(np.isfinite(grid), grid, FAIL_COST)
            per_rig = grid @ w / w.sum()
            cost = float(per_rig.mean() if self.aggregate == "mean" else np.percentile(per_rig, self.percentile))
            out[trial] = (FAIL_COST if trial in rejected else cost, grid.tolist())
        return out
