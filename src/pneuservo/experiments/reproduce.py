"""The paper's experiment programme, end to end: calibrate, run, measure, compare, report.

:func:`reproduce` runs, as the paper does (§4), the deadband-learning calibration
first (Fig. 4), freezes the learned deadband, then runs every other experiment of the
built-in catalogue with it, each position experiment also with the baseline
controllers. It measures every run (:func:`~pneuservo.sim.metrics.scenario_metrics`), checks each claim of
the paper with a number (:func:`check_claims`), and, given an output folder, writes one
PNG per paper figure, a comparison figure per position experiment, ``report.md`` and
``metrics.json``.

Every claim is judged over noise seeds (``seeds``, default :data:`DEFAULT_SEEDS`): seed index
k runs the whole programme, calibration included, with each scenario's seed + k. Index 0 is
the shipped seeds (the runs the figures and the run tables show); the others run as
vectorised batches, metrics only. A claim reports its median, range and the share of seeds
it holds on, and passes only when it holds on every seed. :func:`~pneuservo.experiments.report.render_readme_blocks`
renders the README's generated tables (the marked ``<!-- reproduce:NAME:begin -->`` blocks).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from ..params import ParameterError, check_count, to_dict
from ..runs import run
from ..sim.metrics import deadband_learning_metrics, scenario_metrics
from ..sim.plan import RunPlan, prepare, prepare_learning
from ..sim.result import SimResult
from ..sim.scenario import ControllerKind, Mode, Scenario, builtin_scenario, builtin_scenario_names, with_gains

__all__ = ["Claim", "Reproduction", "SeedRuns", "reproduce", "check_claims", "DEFAULT_SEEDS", "MAX_SEEDS", "CONTROLLER_LABELS", "run_variant", "variant_plan", "plan_runs",
           "PAPER_DEADBAND", "learned_boundaries", "paper_deadband_errors"]

CALIBRATION = "deadband_learning"

#: the deadband boundaries the paper learned on its hardware (Eq. 32), V: key → value, keys as in the
#: learning run's segments (``d_n1``: valve 1 = base side, negative boundary)
PAPER_DEADBAND: dict[str, float] = {"d_n1": 0.515, "d_p1": 0.354, "d_n2": 0.389, "d_p2": 0.549}

#: the controllers every position experiment is run with: label → scenario changes
CONTROLLER_LABELS: dict[str, dict[str, Any]] = {
    "apc": {},
    "apc_no_model": {"adapt_theta": False},
    "pid": {"controller": ControllerKind.PID},
    "pid_deadband": {"controller": ControllerKind.PID_DEADBAND},
    "smc": {"controller": ControllerKind.SMC},
}


#: noise seeds every claim is judged over by default, and the most ``reproduce`` accepts
DEFAULT_SEEDS = 10
MAX_SEEDS = 100


@dataclass(frozen=True)
class Claim:
    """One claim of the paper turned into a measured check, judged over noise seeds.

    ``values`` and ``holds`` are per seed (seed index 0 first: the shipped seeds, the runs the
    figures show); ``value`` is their median. The claim passes when it holds on at least
    ``required_share`` of the seeds (1: on every seed). ``threshold_source`` says whether the
    threshold is the paper's or chosen here, and why.
    """

    id: str
    text: str
    measured: str
    value: float
    threshold: float
    passed: bool
    figure: str = ""
    values: tuple[float, ...] = ()
    holds: tuple[bool, ...] = ()
    required_share: float = 1.0
    threshold_source: str = ""

    @property
    def minimum(self) -> float:
        return float(np.nanmin(self.values)) if self.values and np.isfinite(self.values).any() else self.value

    @property
    def maximum(self) -> float:
        return float(np.nanmax(self.values)) if self.values and np.isfinite(self.values).any() else self.value

    @property
    def share(self) -> float:
        """Share of the seeds on which the claim holds (0–1)."""
        return float(np.mean(self.holds)) if self.holds else float(self.passed)


@dataclass
class Reproduction:
    """Everything :func:`reproduce` measured."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)
    calibration: Any = None
    deadband: dict[str, Any] = field(default_factory=dict)
    results: dict[tuple[str, str], SimResult] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    #: the runs of seed indices 1, 2, … (``rows``/``deadband`` above are seed index 0's)
    extra_seeds: list[Any] = field(default_factory=list)

    @property
    def n_seeds(self) -> int:
        return 1 + len(self.extra_seeds)

    def seed_runs(self) -> list[Any]:
        """Every seed's runs (:class:`SeedRuns`), seed index 0 first."""
        return [SeedRuns(0, self.rows, self.deadband), *self.extra_seeds]

    def row(self, scenario: str, controller: str = "apc") -> dict[str, Any]:
        for r in self.rows:
            if r["scenario"] == scenario and r["controller"] == controller:
                return r
        raise KeyError(f"no run {scenario!r} with {controller!r}")

    def to_json(self) -> dict[str, Any]:
        return {
            "seeds": self.n_seeds,
            "runs": self.rows,
            "claims": [{**dataclasses.asdict(c), "share": c.share, "min": c.minimum, "max": c.maximum}
                       for c in self.claims],
            "seed_runs": [{"index": s.index, "runs": s.rows, "deadband": s.deadband} for s in self.extra_seeds],
            "deadband": self.deadband,
            "calibration": None if self.calibration is None else to_dict(self.calibration),
        }


def plan_runs(only: Iterable[str] | None = None, baselines: bool = True) -> list[tuple[str, str]]:
    """The (scenario, controller) pairs :func:`reproduce` will run, in order."""
    names = [n for n in builtin_scenario_names() if n != CALIBRATION]
    if only:
        only = list(only)
        unknown = [o for o in only if o not in names and o != CALIBRATION]
        if unknown:
            raise ParameterError(f"--only {unknown[0]!r}: not a catalogue experiment; available: "
                                 f"{', '.join([CALIBRATION, *names])}")
        names = [n for n in names if n in only]
    plan = []
    for name in names:
        sc = builtin_scenario(name)
        plan.append((name, "apc"))
        # the no-adaptation experiment (Fig. 10) is itself the paper's own baseline
        if baselines and sc.mode is Mode.POSITION and sc.adapt_theta:
            plan.extend((name, label) for label in CONTROLLER_LABELS if label != "apc")
    return plan


def variant_scenario(name: str, label: str, gains: Any = None, seed_index: int = 0) -> Scenario:
    """Catalogue experiment ``name`` with controller ``label``, the gains of ``gains`` (a
    :class:`~pneuservo.control.gains_file.GainsFile`) if they are for its controller, and noise
    seed = the scenario's seed + ``seed_index``."""
    sc = builtin_scenario(name)
    sc = dataclasses.replace(sc, seed=sc.seed + seed_index, **CONTROLLER_LABELS[label])
    if gains is not None and gains.controller == sc.controller.value:
        sc = with_gains(sc, gains)
    return sc


def variant_plan(name: str, label: str, calibration: Any, gains: Any = None, seed_index: int = 0,
                 description: dict | None = None) -> RunPlan:
    """The plan of catalogue experiment ``name`` with controller ``label`` (:func:`variant_scenario`) on the
    paper's rig: the paper's controller runs with the given deadband, a baseline without one."""
    sc = variant_scenario(name, label, gains, seed_index)
    return prepare(sc, calibration=calibration if sc.controller is ControllerKind.APC else None,
                   description=description)


def run_variant(name: str, label: str, calibration: Any, progress: Callable[[int], Any] | None = None,
                gains: Any = None) -> tuple[Scenario, SimResult]:
    """Run catalogue experiment ``name`` with controller ``label`` and the given deadband
    (:func:`variant_plan`); a gains file (:class:`~pneuservo.control.gains_file.GainsFile`) replaces
    the gains of its controller's runs. Returns the scenario as run and its result."""
    plan = variant_plan(name, label, calibration, gains)
    return plan.scenario, run(plan, progress=progress)


def _claim(id_: str, text: str, measured: str, value: float, threshold: float, passed: bool, fig: str) -> Claim:
    return Claim(id_, text, measured, float(value), float(threshold), bool(passed and math.isfinite(value)), fig)


def _claims_of_one_seed(rep: Any) -> list[Claim]:
    """Each claim as a number with holds / does not hold, on one seed's runs (``rep.row``, ``rep.deadband``)."""
    claims: list[Claim] = []
    db = rep.deadband
    if db:
        first, last = db["first_period_rms_f1"], db["last_period_rms_f1"]
        claims.append(_claim("deadband_error_falls", "Force RMS error falls as the deadband is learned",
                             "last / first period RMS of f̃1 in the learning run", last / first, 0.5,
                             last / first < 0.5, "Fig. 4"))
        s0, s5 = db["segments"][0], db["segments"][-1]
        diff = max(abs(s0[k] - s5[k]) for k in ("d_n1", "d_p1", "d_n2", "d_p2"))
        claims.append(_claim("deadband_returns", "Boundaries return to similar values when 1 Hz comes back",
                             "max |d(end of first 1 Hz) − d(end of last 1 Hz)| over d_n, d_p of both valves [V]",
                             diff, 0.05, diff <= 0.05, "Fig. 4"))
        worst = max(abs(db["comparison"][v][f"abs_error_{k}"]) for v in ("valve1", "valve2") for k in ("n", "p"))
        claims.append(_claim("deadband_truth", "Learned deadband close to the simulated valve's true overlap",
                             "max |((n−1)/n)·d − true overlap| over both boundaries of both valves [V]",
                             worst, 0.1, worst <= 0.1, "Fig. 4"))
        off = max(abs(e) for e in paper_deadband_errors(db).values())
        claims.append(_claim("deadband_paper", "The calibration learns the paper's own deadband boundaries",
                             "max |d − d(Eq. 32)| / d(Eq. 32) over d_n, d_p of both valves, learned calibration [%]",
                             off, 5.0, off <= 5.0, "Eq. 32"))

    def get(s: str, c: str = "apc") -> dict | None:
        try:
            return rep.row(s, c)
        except KeyError:
            return None

    f1, f5 = get("force_sine_1hz"), get("force_sine_5hz")
    if f1:
        claims.append(_claim("force_phase_1hz", "Accurate phase at 1 Hz force tracking",
                             "|phase lag| of f1 at 1 Hz [deg]", abs(f1["phase_lag_deg"]), 10.0,
                             abs(f1["phase_lag_deg"]) <= 10.0, "Fig. 5"))
    if f1 and f5:
        claims.append(_claim("force_degrades_5hz", "Force tracking degrades from 1 to 5 Hz",
                             "normalised RMS error at 5 Hz / at 1 Hz", f5["rms_norm"] / f1["rms_norm"], 1.0,
                             f5["rms_norm"] > f1["rms_norm"], "Fig. 7"))
    pa, pn = get("position_adaptive"), get("position_adaptive", "apc_no_model")
    pna = get("position_no_adapt")
    no_model = pn or pna
    if pa and no_model:
        ratio = pa["rms_error"] / no_model["rms_error"]
        claims.append(_claim("model_adaptation_helps", "Model adaptation clearly improves position tracking",
                             "RMS position error with Θ adapting / without (1 Hz sine)", ratio, 0.8, ratio < 0.8,
                             "Fig. 10 vs 11"))
    if pa and no_model and "rms_force_error_base" in pa:
        with_theta = pa["rms_force_error_base"] + pa["rms_force_error_rod"]
        without = no_model["rms_force_error_base"] + no_model["rms_force_error_rod"]
        claims.append(_claim("model_adaptation_helps_forces",
                             "Model adaptation clearly improves chamber force tracking too",
                             "sum of base and rod chamber-force RMS errors with Θ adapting / without (1 Hz sine)",
                             with_theta / without, 0.8, with_theta / without < 0.8, "Fig. 10 vs 11"))
    pl = get("position_loaded")
    if pa and pl:
        ratio = pl["rms_error"] / pa["rms_error"]
        claims.append(_claim("loaded_similar", "Loaded (16.9 N, vertical) tracking is similar to unloaded",
                             "RMS position error loaded / unloaded", ratio, 1.5, ratio < 1.5, "Fig. 12"))
    p5 = get("position_sine_5hz")
    if pa and p5 and "phase_lag_deg" in p5:
        claims.append(_claim("position_lag_5hz", "Position phase lag increases at 5 Hz",
                             "phase lag at 5 Hz − at 1 Hz [deg]", p5["phase_lag_deg"] - pa["phase_lag_deg"], 0.0,
                             p5["phase_lag_deg"] > pa["phase_lag_deg"], "Fig. 13"))
    ps = get("position_step_load")
    if ps and "periods_to_recover" in ps:
        claims.append(_claim("step_load_recovery", "After a step load the error returns to pre-load levels within 3 periods",
                             "periods until the one-period moving RMS error is back within 1.5× its pre-load value",
                             ps["periods_to_recover"], 3.0, ps["recovered"] and ps["periods_to_recover"] <= 3.0,
                             "Fig. 17"))
    pi = get("position_impacts")
    if pi and "rms_after_impacts" in pi:
        ratio = pi["rms_after_impacts"] / pi["rms_before_impacts"]
        claims.append(_claim("impacts_stable", "No impact causes instability",
                             "RMS error over the last period of the run (after all impacts) / over the period just before the first",
                             ratio, 2.0,
                             pi["finite"] and ratio < 2.0, "Fig. 16"))
    if pa:
        for label in ("pid", "pid_deadband", "smc"):
            b = get("position_adaptive", label)
            if b:
                ratio = pa["rms_error"] / b["rms_error"]
                claims.append(_claim(f"apc_vs_{label}", f"The paper's controller tracks better than {label}",
                                     f"RMS position error APC / {label} (1 Hz sine)", ratio, 1.0, ratio < 1.0,
                                     "Fig. 11"))
    return claims


#: where each claim's threshold comes from, and the share of seeds it must hold on (1: every seed).
#: The paper states most claims in words; a threshold "chosen" here turns the words into a number.
THRESHOLDS: dict[str, str] = {
    "deadband_error_falls": "chosen: the paper says the error 'falls exponentially'; at least halved",
    "deadband_returns": "chosen: the paper says 'similar values'; 0.05 V is a tenth of the smallest boundary",
    "deadband_truth": "chosen: simulation only (the paper cannot know its valves' overlaps); 0.1 V",
    "deadband_paper": "chosen: Eq. 32 gives the paper's learned values without a tolerance; within 5 % of each",
    "force_phase_1hz": "chosen: the paper says 'accurate phase'; 10° is 1/36 of a period",
    "force_degrades_5hz": "paper: it says 'degrades' (any increase)",
    "model_adaptation_helps": "chosen: the paper says 'clearly'; at least 20 % lower",
    "model_adaptation_helps_forces": "chosen: the paper says 'poor' without adaptation; at least 20 % lower",
    "loaded_similar": "chosen: the paper says 'similar'; within 1.5×",
    "position_lag_5hz": "paper: it says 'increases' (any increase)",
    "step_load_recovery": "paper: it says 'within 3 periods' (the 1.5× pre-load level is chosen)",
    "impacts_stable": "chosen: the paper says 'no instability'; the final error below 2× the pre-impact one",
    "apc_vs_": "project: the paper has no baselines (they are this project's); 'better' is any ratio below 1",
}
#: Every claim must hold on every seed: none of the paper's statements is about an average, and a
#: claim that holds on some seeds only is within noise. (A share below 1 would be stated here.)
REQUIRED_SHARE: dict[str, float] = {}


#: how each claim's value is compared with its threshold
SENSE: dict[str, str] = {
    "deadband_error_falls": "<", "deadband_returns": "≤", "deadband_truth": "≤", "deadband_paper": "≤",
    "force_phase_1hz": "≤",
    "force_degrades_5hz": ">", "model_adaptation_helps": "<", "model_adaptation_helps_forces": "<",
    "loaded_similar": "<", "position_lag_5hz": ">", "step_load_recovery": "≤", "impacts_stable": "<",
    "apc_vs_": "<",
}


def _by_id(table: dict[str, str], claim_id: str, default: str) -> str:
    for key, text in table.items():
        if claim_id == key or (key.endswith("_") and claim_id.startswith(key)):
            return text
    return default


def learned_boundaries(calibration: Any) -> dict[str, float]:
    """The boundaries of a learned calibration (V), keyed as :data:`PAPER_DEADBAND`."""
    v1, v2 = calibration.valve1, calibration.valve2
    return {"d_n1": float(v1.d_n), "d_p1": float(v1.d_p), "d_n2": float(v2.d_n), "d_p2": float(v2.d_p)}


def paper_deadband_errors(deadband: dict[str, Any]) -> dict[str, float]:
    """Each learned boundary's deviation from paper Eq. 32 (:data:`PAPER_DEADBAND`), % of the paper's
    value. ``deadband`` is a learning run's :func:`~pneuservo.sim.metrics.deadband_learning_metrics`
    with the calibration it ended with under ``"learned"`` (:func:`learned_boundaries`): the deadband
    the runs freeze, as the paper freezes the end of its final 1 Hz segment. Within a 1 Hz period the
    boundaries still move by about 2 %, so the end of the run and the end of the final segment differ."""
    learned = deadband["learned"]
    return {k: 100.0 * (learned[k] - d) / d for k, d in PAPER_DEADBAND.items()}


def threshold_text(claim: Claim) -> str:
    """``"< 0.5"``: the comparison a claim's value must pass."""
    return f"{_by_id(SENSE, claim.id, '')} {claim.threshold:.3g}".strip()


def threshold_source(claim_id: str) -> str:
    """Where the threshold of ``claim_id`` comes from (:data:`THRESHOLDS`)."""
    return _by_id(THRESHOLDS, claim_id, "chosen")


@dataclass
class SeedRuns:
    """The runs of one noise seed: seed index ``index`` (each scenario's seed + index)."""

    index: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    deadband: dict[str, Any] = field(default_factory=dict)

    def row(self, scenario: str, controller: str = "apc") -> dict[str, Any]:
        for r in self.rows:
            if r["scenario"] == scenario and r["controller"] == controller:
                # a run that diverged has no metrics: its figures read as NaN, so its claims do not hold
                return r if r.get("finite", True) else collections.defaultdict(lambda: math.nan, r)
        raise KeyError(f"no run {scenario!r} with {controller!r} for seed index {self.index}")


def check_claims(rep: Reproduction) -> list[Claim]:
    """Each claim of the paper (README, "What pneuservo reproduce measures") judged over every seed
    of ``rep`` (for the runs that were made): median value, per-seed values, share that holds."""
    per_seed = [{c.id: c for c in _claims_of_one_seed(s)} for s in rep.seed_runs()]
    out = []
    for c in per_seed[0].values():
        # a claim a seed's runs could not measure (a run that diverged) has no value there and does not hold
        values = tuple(claims[c.id].value if c.id in claims else math.nan for claims in per_seed)
        holds = tuple(c.id in claims and claims[c.id].passed for claims in per_seed)
        share = REQUIRED_SHARE.get(c.id, 1.0)
        passed = sum(holds) >= share * len(per_seed) - 1e-9
        finite = [v for v in values if math.isfinite(v)]
        out.append(dataclasses.replace(c, value=float(np.median(finite)) if finite else math.nan, passed=bool(passed),
                                       values=values, holds=holds, required_share=share,
                                       threshold_source=threshold_source(c.id)))
    return out


def reproduce(out: Path | None = None, only: Iterable[str] | None = None, baselines: bool = True,
              overwrite: bool = False, progress: Callable[[str, int], Any] | None = None,
              keep_results: bool = False, gains: Any = None, seeds: int = DEFAULT_SEEDS) -> Reproduction:
    """Run the paper's experiments; write figures and the report to ``out`` if given.

    Parameters
    ----------
    out : Path, optional
        Output folder for PNGs, ``report.md`` and ``metrics.json``. Existing files are
        not replaced unless ``overwrite``.
    only : iterable of str, optional
        Catalogue experiments to run (the calibration always runs first).
    baselines : bool
        Also run each position experiment with the baseline controllers.
    progress : callable, optional
        ``progress(label, samples_done)`` after each chunk of every run.
    keep_results : bool
        Keep every run's full :class:`SimResult` in ``Reproduction.results``.
    gains : GainsFile, optional
        Gains from ``pneuservo tune`` for the runs of its controller (the calibration keeps
        the shipped gains, as the study's own calibration did).
    seeds : int
        Noise seeds every claim is judged over (1–:data:`MAX_SEEDS`): seed index k runs the
        whole programme (calibration included) with each scenario's seed + k. Index 0 (the
        shipped seeds) runs first and alone, and is what the figures and run tables show; the
        others run as vectorised batches (:func:`~pneuservo.runs.run` of their plans), metrics only.
    """
    from ..plant.rig_params import default_rig

    check_seeds(seeds)
    plan = plan_runs(only, baselines)
    if out is not None:
        out = Path(out)
        _check_outputs(out, plan, overwrite)
    rep = Reproduction()
    cb = (lambda label: (lambda n: progress(label, n))) if progress else (lambda label: None)
    cal_sc = builtin_scenario(CALIBRATION)
    cal_result = run(prepare_learning(), progress=cb(f"{CALIBRATION} / apc"))
    cal = cal_result.final.calibration
    rep.calibration = cal
    rep.deadband = {**deadband_learning_metrics(cal_result, cal_sc, default_rig()), "learned": learned_boundaries(cal)}
    rep.rows.append({"scenario": CALIBRATION, "controller": "apc", "figure": cal_sc.paper_figure,
                     "seed": cal_sc.seed, **scenario_metrics(cal_result, cal_sc)})
    rep.results[(CALIBRATION, "apc")] = cal_result
    for name, label in plan:
        sc, res = run_variant(name, label, cal, cb(f"{name} / {label}"), gains)
        row = {"scenario": name, "controller": label, "figure": sc.paper_figure, "seed": sc.seed,
               **scenario_metrics(res, sc)}
        rep.rows.append(row)
        rep.results[(name, label)] = res
    rep.extra_seeds = run_extra_seeds(plan, seeds, gains, progress)
    rep.claims = check_claims(rep)
    if out is not None:  # the figures and the report whole or none
        from ..files import output_set

        with output_set(out, "reproduce", overwrite) as outputs:
            staged = write_outputs(rep, outputs.folder, overwrite)
        rep.files = [outputs.final(p) for p in staged]
    if not keep_results:
        rep.results = {}
    return rep


def check_seeds(seeds: Any) -> int:
    """``seeds`` if it is a whole number in [1, :data:`MAX_SEEDS`]; else :class:`ParameterError`."""
    return check_count("--seeds", seeds, 1, MAX_SEEDS, "noise seeds")


def run_extra_seeds(plan: list[tuple[str, str]], seeds: int, gains: Any = None,
                    progress: Callable[[str, int], Any] | None = None) -> list[SeedRuns]:
    """The programme of ``plan`` for seed indices 1 … ``seeds`` − 1, metrics only: each index's
    calibration run (a learning plan, whose run the claims measure too), then every run with that
    index's deadband as one batch of plans (:func:`~pneuservo.runs.run`, in this process)."""
    from ..plant.rig_params import default_rig

    indices = list(range(1, seeds))
    if not indices:
        return []
    cal_sc = builtin_scenario(CALIBRATION)
    runs: dict[int, SeedRuns] = {}
    calibrations: dict[int, Any] = {}
    rig = default_rig()
    for k in indices:
        learning = prepare_learning(None, dataclasses.replace(cal_sc, seed=cal_sc.seed + k))
        res, sc = run(learning), learning.scenario
        calibrations[k] = res.final.calibration
        runs[k] = SeedRuns(k, [{"scenario": CALIBRATION, "controller": "apc", "figure": sc.paper_figure,
                                "seed": sc.seed, **scenario_metrics(res, sc)}],
                           {**deadband_learning_metrics(res, sc, rig), "learned": learned_boundaries(calibrations[k])})
        if progress:
            progress(f"{CALIBRATION} / apc, seed index {k}", learning.n_samples)
    plans = [variant_plan(name, label, calibrations[k], gains, k,
                          description={"seed_index": k, "scenario": name, "controller": label})
             for k in indices for name, label in plan]
    samples = [p.n_samples for p in plans]
    done = [0]

    def advance(finished: int, total: int) -> None:  # the batch counts runs; the bar counts samples
        n = sum(samples[:finished]) - done[0]
        done[0] += n
        if progress:
            progress(f"{len(indices)} more seeds ({finished}/{total} runs)", n)

    batch = run(plans, workers=1, progress=advance)
    for p, row in zip(plans, batch.rows):
        d = p.description
        runs[d["seed_index"]].rows.append({"scenario": d["scenario"], "controller": d["controller"],
                                          "figure": p.scenario.paper_figure, "seed": p.scenario.seed,
                                          **{k: val for k, val in row.items() if k not in ("variant", *d)}})
    return [runs[k] for k in indices]


def _figure_names(plan: list[tuple[str, str]]) -> list[str]:
    names = ["fig04_deadband_learning.png"]
    for name, label in plan:
        if label != "apc":
            continue
        fig = builtin_scenario(name).paper_figure.replace("Fig. ", "")
        names.append(f"fig{int(fig):02d}_{name}.png")
        if builtin_scenario(name).mode is Mode.POSITION:
            names.append(f"compare_{name}.png")
    return names + ["report.md", "metrics.json"]


def _check_outputs(out: Path, plan, overwrite: bool) -> None:
    from ..files import REPLACE_HINT, OutputExistsError

    if overwrite:
        return
    existing = [n for n in _figure_names(plan) if (out / n).exists()]
    if existing:
        raise OutputExistsError(f"{out / existing[0]} already exists ({len(existing)} of the outputs do); "
                                f"choose another folder, or {REPLACE_HINT}")


def write_outputs(rep: Reproduction, out: Path, overwrite: bool = False) -> list[Path]:
    """Figures (one per paper figure, one comparison per position experiment), report and JSON."""
    from ..files import save_figure, write_json, write_text
    from . import figures as F

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    db = rep.deadband
    n_over = db["model_zero_flow_fraction"]
    truth = {k: v / n_over for k, v in db["true_overlap"].items()}
    fig, _ = F.plot_deadband_learning(rep.results[(CALIBRATION, "apc")], np.array(db["period_t"]),
                                      np.array(db["period_rms_f1"]), truth)
    files.append(save_figure(fig, out / "fig04_deadband_learning.png", overwrite))
    by_scenario: dict[str, list[tuple[str, SimResult]]] = {}
    for (name, label), res in rep.results.items():
        if name == CALIBRATION:
            continue
        by_scenario.setdefault(name, []).append((label, res))
    for name, runs in by_scenario.items():
        sc = builtin_scenario(name)
        num = int(sc.paper_figure.replace("Fig. ", ""))
        apc = dict(runs)["apc"]
        fig, _ = F.plot_result(apc)
        files.append(save_figure(fig, out / f"fig{num:02d}_{name}.png", overwrite))
        if sc.mode is Mode.POSITION and len(runs) > 1:
            fig, _ = F.plot_comparison(runs)
            files.append(save_figure(fig, out / f"compare_{name}.png", overwrite))
    from .report import render_report

    files.append(write_text(out / "report.md", render_report(rep), overwrite))
    files.append(write_json(out / "metrics.json", rep.to_json(), overwrite))
    return files
