"""``pneuservo tune --io``: tuning on the real rig, and commissioning gains tuned on a model of it.

Each trial is one bounded experiment per scenario through the real-time runtime
(:func:`tune_on_rig`), on the rig as its I/O file sets it up and on any more set-ups of it (``setups``: the rig
carrying its payload, each through its own I/O file). With given gains (``--gains``, e.g. tuned on a fitted model) the study
refines them in a trust region (:func:`trust_space`) and keeps the best measured candidate that
is nowhere more than 10 % worse in RMS than the shipped gains measured in the same study (and chatters no more) (:func:`commission_objections`,
:func:`commission_bar`) and, on the scenarios of the model's study it did not measure (a load needs the user's
set-up), is not rejected on any rig of the set the given gains were tuned on (:func:`model_beside`,
:func:`model_objections`): docs/tuning.md, "From a fitted model to gains on your rig".
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..params import ParameterError
from ..plant.rig_params import RigParams
from .objective import FAIL_COST, Objective, row_cost, row_failed, tied_gains, tuning_metrics
from .space import Dimension, apply_dimensions, default_space
from .study import StudyConfig, check_resumable, run_study
from .tune import TuneResult, check_boxes, start_values, tuning_scenarios

__all__ = ["tune_on_rig", "check_rig_study", "trust_space", "gains_values", "measured_figures", "commission_objections",
           "commission_bar", "model_beside", "model_objections", "ModelCheck", "MODEL_RIG_FILE", "MODEL_SET_FILE",
           "TRUST_FACTOR", "IO_SCENARIOS", "COMMISSION_RMS_FACTOR", "COMMISSION_PATH",
           "COMMISSION_COULOMB_RUNGS"]

#: a refinement on the real rig searches each value within this factor either side of the given gains
TRUST_FACTOR = 1.5
#: the scenarios a study on the rig (``--io``) judges by default: those a rig runs as set up (a load needs the
#: user's own set-up)
IO_SCENARIOS = ("position_adaptive", "position_sine_5hz")
#: commissioning: a candidate whose RMS error exceeds this factor × the shipped gains' on any scenario is not kept
COMMISSION_RMS_FACTOR = 1.10
#: commissioning given gains: after them, the study's first trials are the points this share of the way
#: from the shipped gains to the given ones (geometric in log boxes, linear in linear ones), and the boxes reach the
#: shipped values too
COMMISSION_PATH = (0.5, 0.25, 0.75)
#: commissioning given gains: after the way from the shipped gains (:data:`COMMISSION_PATH`, which walks the
#: Coulomb-friction rate ``ggamma_fc`` from the given value down to the shipped 0), the given gains with that rate at each
#: of these shares of its box (0–10·G_Γ[η]) that lies above the given rate. The term is the largest single lever
#: measured on rigs with standard seals, and a model that lacks their friction is a poor guide to its rate
#: (docs/tuning.md, "An adaptive Coulomb term"); a linear box has no trust region to walk
COMMISSION_COULOMB_RUNGS = (0.5, 1.0 / 6.0)
#: the rig a simulated study tuned on, written beside its gains (tuning/report.py) for commissioning's model check
MODEL_RIG_FILE = "model_rig.toml"
#: the other rigs that study judged every trial on (a fit's plausible set: ``[[rig]]`` tables, in the study's order;
#: none for a study on one rig), written beside its gains too; commissioning's model check judges on all of them
MODEL_SET_FILE = "model_rig_set.toml"


@dataclasses.dataclass(frozen=True)
class ModelCheck:
    """The model the given gains were tuned on: its rig and the scenarios of that study (names)."""

    rig: RigParams
    scenarios: tuple[str, ...]
    source: str = ""
    #: the study's other rigs (its plausible set after the fitted one); empty: the study judged on ``rig`` alone
    others: tuple[RigParams, ...] = ()

    @property
    def rigs(self) -> tuple[RigParams, ...]:
        """Every rig the study judged on, ``rig`` first."""
        return (self.rig, *self.others)

    def unmeasured(self, measured: Sequence[str]) -> tuple[str, ...]:
        """The scenarios of the study (names, in its order) that are not in ``measured``: what the check simulates."""
        return tuple(n for n in self.scenarios if n not in set(measured))


def model_beside(gains_path: Any) -> ModelCheck | None:
    """The model a gains file of ``pneuservo tune`` was tuned on, from its folder: :data:`MODEL_RIG_FILE`,
    ``tune_summary.json`` (its scenarios) and :data:`MODEL_SET_FILE` (the other rigs of its set, when it judged on
    more than one); None when the first two are not both there (a gains file written by hand, or by an older
    version). A file that is there but unreadable is a :class:`~pneuservo.params.ParameterError`."""
    import json

    from ..plant.rig_params import load_rig, load_rigs

    folder = Path(gains_path).parent
    rig_file, summary_file = folder / MODEL_RIG_FILE, folder / "tune_summary.json"
    if not (rig_file.is_file() and summary_file.is_file()):
        return None
    try:
        names = json.loads(summary_file.read_text(encoding="utf-8")).get("scenarios")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError) as exc:
        raise ParameterError(f"{summary_file}: not a tune summary ({exc})") from None
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        raise ParameterError(f"{summary_file}: 'scenarios' must be a list of scenario names")
    set_file = folder / MODEL_SET_FILE
    return ModelCheck(load_rig(rig_file), tuple(names), str(rig_file), load_rigs(set_file) if set_file.is_file() else ())


def model_objections(controller: str, model: ModelCheck, measured: Sequence[str], space: Sequence[Dimension],
                     candidates: dict[str, dict[str, float]], gains: Any, *, move: bool = True,
                     amplitude: float | None = None, offset: float | None = None, workers: int | None = None,
                     ties: tuple = ()) -> tuple[dict[str, list[str]], tuple[str, ...]]:
    """Why each candidate (label → values of ``space``, run with the given ``gains`` file's other values) is
    rejected on ``model``'s rigs (the fitted one and the rest of the study's set) in the scenarios of its study that
    were not ``measured`` on the real rig: by the rules of the simulated study
    (:meth:`~pneuservo.tuning.objective.Objective.rejection` on every rig: a failure, chatter over its limit or RMS
    over 1.1 × the rig's starting gains', both measured on that rig of the model). Returns (label → reasons, each
    ending "(simulated on the model, not measured)"; the scenarios checked). No scenario left: nothing checked."""
    from ..sim.scenario import with_gains
    from .tune import build_objective, evaluate_sets

    unmeasured = model.unmeasured(measured)
    if not unmeasured or not candidates:
        return {k: [] for k in candidates}, ()
    objective = build_objective(controller, model.rig, unmeasured, move=move, amplitude=amplitude, offset=offset,
                                reject=True, workers=workers, ties=ties, rigs=model.rigs if model.others else None)
    if gains is not None:
        objective = dataclasses.replace(objective, scenarios=tuple(with_gains(sc, gains) for sc in objective.scenarios))
    figures = evaluate_sets(objective, space, dict(candidates), workers)
    return ({k: [f"{why} (simulated on the model, not measured)" for why in v["rejected"]] for k, v in figures.items()},
            unmeasured)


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
        if not v > 0.0 or not d.log:  # a value of 0 has no ×/÷ neighbourhood, a linear box none of scale: keep it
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
    """One experiment's figures for commissioning: ``cost`` (:func:`~pneuservo.tuning.objective.row_cost`, or
    :data:`~pneuservo.tuning.objective.FAIL_COST`), ``failed``, ``rms_norm``, ``rms_error_mm``, ``chatter`` (V per
    sample), ``saturation`` (share of samples); a run that tripped, stopped or diverged is ``failed`` with NaN figures."""

    ok = report.outcome.completed and report.outcome.trip is None and report.result is not None
    if not ok:
        return {"failed": True, "cost": FAIL_COST, "rms_norm": math.nan, "rms_error_mm": math.nan,
                "chatter": math.nan, "saturation": math.nan}
    m = tuning_metrics(report.result, scenario)
    failed = row_failed(m)
    return {"failed": failed, "cost": FAIL_COST if failed else row_cost(m), "rms_norm": float(m["rms_norm"]),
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


def check_rig_study(io_path: Any, calibration: Any, controller: str = "apc", *,
                    scenarios: Sequence[Any] = IO_SCENARIOS, move: bool = True, rest: float = 2.0,
                    amplitude: float | None = None, offset: float | None = None,
                    setups: Sequence[tuple[Any, Sequence[Any]]] = ()) -> list[str]:
    """The checks of :func:`tune_on_rig` on its I/O files, calibration, ``rest`` (s) and scenarios, before anything
    runs: a ParameterError naming what is wrong (``tune --io`` calls it before it shows its progress). Returns the
    notes on what the study will run (:func:`~pneuservo.sim.rig_defaults.payload_note`: a scenario's weight that
    the rig file of an I/O file naming one does not state as its payload)."""
    from ..sim.rig_defaults import payload_note

    _, _, scs, rigs, configs, _, _ = _rig_study_scenarios(io_path, calibration, controller, scenarios, move, rest,
                                                          amplitude, offset, setups)
    notes = [payload_note(sc, r) for sc, r, c in zip(scs, rigs, configs) if c.rig]
    return [n for n in dict.fromkeys(notes) if n]


def _rig_study_scenarios(io_path, calibration, controller, scenarios, move, rest, amplitude, offset, setups):
    """The I/O configuration, its rig, the scenarios as measured (those of every set-up after the rig's own), the
    rig each was moved to and the I/O configuration each runs through, their names in the report and the names as
    given; ParameterError when a check fails."""
    from ..plant.rig_params import default_rig, load_rig
    from ..rt.config import load_io_config

    cfg = load_io_config(io_path)
    rig = load_rig(cfg.rig) if cfg.rig else default_rig()
    if controller == "apc" and calibration is None:
        raise ParameterError("tune --io: the paper's controller needs --calibration FILE (learn it on the rig first: "
                             "`pneuservo calibrate --io IO.toml`, rod clamped at mid-stroke)")
    if not (math.isfinite(rest) and 0.0 <= rest <= 600.0):
        raise ParameterError(f"--rest {rest!r} s: must lie in [0, 600]")
    reference_scs = tuning_scenarios(controller, rig, scenarios, move, amplitude, offset)
    # the I/O configuration each scenario runs through, and its name in the report
    configs = [cfg] * len(reference_scs)
    rigs = [rig] * len(reference_scs)
    labels = [sc.name for sc in reference_scs]
    measured_names = [getattr(sc, "name", sc) for sc in scenarios]
    for setup_path, setup_scenarios in setups:
        if not setup_scenarios:
            raise ParameterError(f"--setup {setup_path}: name at least one scenario (FILE:SCENARIO)")
        setup_cfg = load_io_config(setup_path)
        # moved to the set-up's own rig file (its payload sets the mass estimate's start), as `run --io` moves them
        setup_rig = load_rig(setup_cfg.rig) if setup_cfg.rig else rig
        extra = tuning_scenarios(controller, setup_rig, setup_scenarios, move, amplitude, offset,
                                 option=f"--setup {setup_path}")
        reference_scs = (*reference_scs, *extra)
        configs += [setup_cfg] * len(extra)
        rigs += [setup_rig] * len(extra)
        labels += [f"{sc.name} ({Path(setup_path).name})" for sc in extra]
        measured_names += [getattr(sc, "name", sc) for sc in setup_scenarios]
    if len(set(labels)) != len(labels):
        raise ParameterError(f"a scenario is measured twice on the same set-up ({', '.join(labels)})")
    return cfg, rig, reference_scs, tuple(rigs), configs, labels, measured_names


def tune_on_rig(io_path: Any, calibration: Any, controller: str = "apc", config: StudyConfig | None = None, *,
                scenarios: Sequence[Any] = IO_SCENARIOS, params: Sequence[Dimension] = (),
                move: bool = True, rest: float = 2.0, amplitude: float | None = None, offset: float | None = None,
                gains: Any = None, trust: float = TRUST_FACTOR, model: ModelCheck | None = None,
                setups: Sequence[tuple[Any, Sequence[Any]]] = (),
                progress: Callable[[str, int, int, float], Any] | None = None,
                run: Callable[..., Any] | None = None) -> TuneResult:
    """Tune on the rig of an I/O file: each trial one bounded experiment per scenario through the runtime.

    Every experiment runs under the runtime's safety rules ([io.safety]; the valves go to 5 V at
    the first breach, which costs the trial :data:`~pneuservo.tuning.objective.FAIL_COST`); the
    study never runs more trials than its budget, and an interrupted trial counts against it
    (a real rig's experiment is not repeated behind the user's back). ``rest`` s separates
    experiments (both valves at 5 V). ``amplitude``, ``offset``: :func:`tuning_scenarios`. ``run``
    replaces the runtime's run of one experiment, ``run(scenario, io, calibration, None, install_signals=True)``
    (tests).

    With ``gains`` (a :class:`~pneuservo.control.gains_file.GainsFile`, e.g. tuned on a model of the
    rig) the study refines them: the scenarios run with the file's gains and settings, every box is
    ``trust`` ×/÷ about the file's value (:func:`trust_space`; ``params`` still replace boxes) and the
    first trials are the file's gains, the points on the way to them from the shipped gains
    (:data:`COMMISSION_PATH`) and the file's gains with the Coulomb rate at each rung above theirs
    (:data:`COMMISSION_COULOMB_RUNGS`).

    The guarantee (commissioning): before the study the **shipped gains** — the scenarios exactly as a
    plain ``pneuservo run`` runs them on this rig (the rig's starting gains) — are measured once on
    every scenario (not a trial of the budget). The gains kept (``result.values["tuned"]``, the gains
    file written) are the lowest mean measured cost among the candidates that qualify against them
    (:func:`commission_objections`: on no scenario worse by more than 10 % RMS, failing where they did
    not, or chattering more), the shipped gains included: so the file is never worse on the rig than
    the shipped gains as measured in the same study. ``result.measured`` records the per-scenario
    figures of both, which was kept, and why each other candidate did not qualify. The study's sampler is
    told :data:`~pneuservo.tuning.objective.FAIL_COST` for a trial that does not qualify against the shipped
    gains, so its later trials search where candidates can be kept; ``result.outcome`` (its history and best
    trial) holds the costs measured.

    ``model`` (:func:`model_beside` of the given gains file): the scenarios of the model's study not
    measured here (by default the loaded and step-load ones) are simulated on the model's rig for every
    candidate, which must pass them as the simulated study's trials did (:func:`model_objections`): a
    refinement that buys the measured sines with a limit cycle under a load nobody measured is not kept.

    ``setups``: more set-ups of the same rig, each ``(io_path, scenarios)`` (e.g. the rig carrying its payload, with
    ``position_loaded``): their scenarios are measured too, each through its own I/O file and moved to its rig file
    (as ``run --io`` moves them: a payload it states starts the mass estimate there; the main rig when it names
    none), in every trial and for the shipped gains, and count as the others do (named ``"<scenario> (<file
    name>)"``); the model check does not simulate what the set-ups measure.
    """
    from ..rt.session import RunOutput, play
    from ..sim.plan import prepare

    cfg, rig, reference_scs, scenario_rigs, configs, labels, measured_names = _rig_study_scenarios(
        io_path, calibration, controller, scenarios, move, rest, amplitude, offset, setups)
    config = StudyConfig(trials=20, population=1) if config is None else dataclasses.replace(config, population=1)
    space = default_space(controller, rig)
    # the shipped gains' values as run: the rig's starting gains and settings (unclipped: they need not lie in a box)
    shipped = start_values(controller, rig, space, clip=False)
    scs = reference_scs
    given = None
    if gains is not None:
        from ..sim.scenario import with_gains

        given = gains_values(controller, rig, gains, space)
        space = trust_space(controller, space, given, trust, include=shipped if COMMISSION_PATH else None)
        scs = tuple(with_gains(sc, gains) for sc in scs)
    ties: tuple = ()
    if given is not None and controller == "apc" and given.get("g_fd", 0.0) > 0.0:
        # G_v follows G_fd at the given gains' ratio (objective.tied_gains): the measured sines cannot tell
        # whether another ratio holds under a load nobody measured (on plant B of tests/transfer it did not)
        ties = (("g_v", "g_fd", given["g_v"] / given["g_fd"]),)
        space = tuple(d for d in space if d.name != "g_v")
    space = apply_dimensions(space, params)
    # a dimension --param adds (a setting such as c_init) has a shipped and a given value too: the report's gains
    # table and the trial equal to the shipped gains need one for every dimension searched
    shipped.update({k: v for k, v in start_values(controller, rig, space, clip=False).items() if k not in shipped})
    if given is not None:
        given.update({k: v for k, v in gains_values(controller, rig, gains, space).items() if k not in given})
    if any(d.name == "g_v" for d in space):  # the user's own box for G_v
        ties = ()
    names = tuple(labels)
    objective = Objective(controller, scs, tuple(1.0 for _ in scs), (rig,), (calibration,), names=names, ties=ties)
    # before the rig moves; whether a controller is accepted does not depend on its deadband calibration
    from ..sim.scenario import Calibration

    unlearned = tuple(sc.replace(calibration=Calibration.NONE) for sc in scs)
    check_boxes(dataclasses.replace(objective, scenarios=unlearned, calibrations=(None,)), space,
                given if given is not None else shipped, params)

    def on_rig(sc: Any, io: Any, cal: Any, out_dir: Any, install_signals: bool = True) -> Any:
        # the scenario as tuning_scenarios built it, on the rig of the [io] table
        plan = prepare(sc, rig=io.rig or None, calibration=cal, io=io, rig_defaults=False)
        return play(plan, RunOutput(dir=out_dir, install_signals=install_signals))

    runner = on_rig if run is None else run

    def experiment(i: int, sc: Any) -> dict[str, Any]:
        report = runner(sc, configs[i], calibration, None, install_signals=True)
        if rest > 0:
            time.sleep(rest)
        return measured_figures(report, sc)

    measured_trials: dict[int, tuple[dict[str, float], list[dict]]] = {}

    def evaluate(pairs: list[tuple[int, dict]]) -> dict[int, tuple[float, list]]:
        out = {}
        for trial, over in pairs:
            figs = []
            for i, sc in enumerate(scs):
                changes = ({"apc": tied_gains(_merge(sc.apc, over["apc"]), ties, over["apc"].get("gains", {}))}
                           if controller == "apc"
                           else {"baseline": _merge(sc.baseline, over["baseline"])})
                figs.append(experiment(i, sc.replace(**changes)))
            costs = [f["cost"] for f in figs]
            measured_trials[trial] = (_overrides_to_values(space, over), figs)
            # the sampler learns where candidates cannot be kept (worse than the shipped gains on a scenario, or
            # chattering more): told a failure's cost there, it searches the region that qualifies; the summary
            # and the choice of the kept gains use the measured cost
            values = measured_trials[trial][0]
            refused = not _same_values(values, shipped) and commission_objections(figs, reference, names)
            out[trial] = (FAIL_COST if refused else sum(costs) / len(costs), [costs])
        return out

    context = {"io": cfg, **({"setups": configs} if setups else {})}
    # a journal whose study was made for other parameters: refused before the rig runs anything
    check_resumable(objective, space, config, context)
    # the reference the kept gains must not be worse than: the scenarios as `pneuservo run` runs them
    reference = [experiment(i, sc) for i, sc in enumerate(reference_scs)]
    reference_cost = sum(f["cost"] for f in reference) / len(reference)
    searched = {d.name for d in space}
    start: Any = ({k: v for k, v in given.items() if k in searched} if given is not None
                  else start_values(controller, rig, space))
    if given is not None and COMMISSION_PATH:  # then points on the way from the shipped gains, and the Coulomb rungs
        rate = next((d for d in space if d.name == "ggamma_fc"), None)
        rates = [] if rate is None else [rate.lo + share * (rate.hi - rate.lo) for share in COMMISSION_COULOMB_RUNGS]
        # the rungs above the given rate: the way below walks the rates under it
        rungs = [{**start, "ggamma_fc": r} for r in rates if r > given.get("ggamma_fc", 0.0)]
        way = [{d.name: _on_the_way(d, shipped[d.name], given[d.name], t) for d in space} for t in COMMISSION_PATH]
        points = [start]
        for point in way + rungs:
            if not any(_same_values(point, q) for q in points):  # given gains equal to the shipped: no way to walk
                points.append(point)
        start = points
    trial_progress = None if progress is None else (lambda d, n, best: progress("trials", d, n, best))
    outcome = run_study(objective, space, config, start=start, progress=trial_progress, evaluate=evaluate,
                        requeue_interrupted=False,  # the I/O files' safety limits decide which trials trip
                        context=context)
    outcome = _measured_outcome(outcome, measured_trials)
    result = TuneResult(controller, outcome, tuple(space), objective, objective.names, config=config,
                        rig_note=f"On the rig of {io_path}, one experiment per trial and scenario.", rig=rig,
                        scenario_rigs=scenario_rigs)
    kept_label, kept_values, kept_cost, kept_figs = "shipped", dict(shipped), reference_cost, reference
    on_model: dict[str, list[str]] = {}
    checked: tuple[str, ...] = ()
    if model is not None and gains is not None:
        labels = {f"trial {t}": v for t, (v, _) in measured_trials.items() if not _same_values(v, shipped)}
        on_model, checked = model_objections(controller, model, measured_names, space,
                                             labels, gains, move=move, amplitude=amplitude, offset=offset,
                                             workers=config.workers, ties=ties)
    given_figs = None
    if given is not None:
        first = [t for t, (v, _) in measured_trials.items() if _same_values(v, given)]
        # given gains the model rejects under an unmeasured load raise no bar: what they buy is not theirs to keep
        given_figs = measured_trials[min(first)][1] if first and not on_model.get(f"trial {min(first)}") else None
    bar = commission_bar(reference, given_figs)
    candidates = []
    for trial in sorted(measured_trials):
        values, figs = measured_trials[trial]
        cost = sum(f["cost"] for f in figs) / len(figs)
        if _same_values(values, shipped):  # the shipped gains themselves (last-bit differences of a box's ends)
            why = []
        else:
            why = commission_objections(figs, reference, names)
            why += [w for w in commission_objections(figs, bar, names) if w not in why]
            why += on_model.get(f"trial {trial}", [])
        candidates.append({"trial": trial, "cost": cost, "qualifies": not why, "objections": why,
                           "figures": [{"scenario": n, **{k: f[k] for k in ("failed", "rms_error_mm", "chatter",
                                                                            "saturation")}}
                                       for n, f in zip(names, figs)]})
        if not why and cost < kept_cost:
            kept_label, kept_values, kept_cost, kept_figs = f"trial {trial}", values, cost, figs
    if kept_label == "shipped":
        # the file written must be what `pneuservo run` ran: the scenarios without the given file's values
        result.objective = dataclasses.replace(objective, scenarios=reference_scs, ties=())
    result.values = {"shipped": shipped, "start": dict(given if given is not None else start), "tuned": kept_values}
    result.measured = {
        "shipped_cost": reference_cost, "best_trial_cost": outcome.best_cost, "kept_cost": kept_cost,
        "written": "shipped" if kept_label == "shipped" else "tuned", "kept": kept_label,
        "rms_factor": COMMISSION_RMS_FACTOR, "trust_factor": float(trust) if given is not None else None,
        "per_scenario": [{"scenario": n, "shipped": r, "kept": k} for n, r, k in zip(names, reference, kept_figs)],
        "candidates": candidates,
        "qualified": sum(c["qualifies"] for c in candidates),
        "model_check": None if not checked else {"rig": model.source, "rigs": len(model.rigs), "scenarios": list(checked),
                                                 "rejected": sum(bool(v) for v in on_model.values())},
    }
    return result


def _measured_outcome(outcome: Any, measured: dict[int, tuple[dict[str, float], list[dict]]]) -> Any:
    """``outcome`` with the measured mean cost of each trial this run measured in its history and best, in place of
    the cost its sampler was told (a failure's, for a trial that does not qualify): what the summary, the history
    figure and the gains file's note report is what the rig measured."""
    cost = {t: sum(f["cost"] for f in figs) / len(figs) for t, (_, figs) in measured.items()}
    history = [(t, cost.get(t, v)) for t, v in outcome.history]
    if not history:
        return outcome
    best_trial, best_cost = min(history, key=lambda tv: (tv[1], tv[0]))
    if best_trial not in measured:  # a trial of an earlier run of the journal: its figures are not at hand
        return dataclasses.replace(outcome, history=history)
    values, figs = measured[best_trial]
    return dataclasses.replace(outcome, history=history, best_trial=best_trial, best_cost=best_cost,
                               best_values=dict(values), best_parts=[[f["cost"] for f in figs]])


def _on_the_way(dim: Dimension, shipped: float, given: float, t: float) -> float:
    """The value ``t`` (0…1) of the way from ``shipped`` to ``given``: geometric in a log box, linear in a linear one
    (a rate the shipped gains leave at 0, such as the Coulomb term's); a log value of 0 has no way: ``given``."""
    if not dim.log:
        return (1.0 - t) * shipped + t * given
    return shipped ** (1.0 - t) * given ** t if shipped > 0.0 and given > 0.0 else given


def _same_values(values: dict[str, float], other: dict[str, float], rel_tol: float = 1e-9) -> bool:
    """Whether every value of ``values`` equals ``other``'s within ``rel_tol`` (relative)."""
    return all(k in other and math.isclose(v, float(other[k]), rel_tol=rel_tol) for k, v in values.items())


def _overrides_to_values(space: Sequence[Dimension], over: dict[str, dict]) -> dict[str, float]:
    """The inverse of :func:`~pneuservo.tuning.space.values_to_overrides`."""
    return {d.name: float(over["baseline"][d.name] if d.section == "baseline" else over["apc"][d.section][d.name])
            for d in space}


def _merge(base: dict, over: dict) -> dict:
    from ..params import deep_merge

    return deep_merge(base, over)
