"""Running a tuning study with Optuna: batched ask/tell, storages, resuming, the trial budget.

Each round asks a population of trials (TPE by default, CMA-ES as an option; seeded), runs all
their runs as one vectorised batch (:func:`pneuservo.runs.run` of the trials' plans), and tells
every trial its cost before the next round. Studies live in a storage:

* a journal file (``--storage study.log``, the default in the output folder): append-only, so a
  study killed at any moment (Ctrl-C, SIGKILL, a crash) resumes with every finished trial;
* an RDB URL (``postgresql://user@host/db``): one study shared by several ``pneuservo tune``
  processes, on one machine or many;
* memory (tests, benchmarks).

A trial asked but not finished by a process that no longer runs (same host, dead PID) is marked
failed with ``requeued`` and its values are asked again first, so an interruption loses no trial
and costs no budget. The budget counts trials that finished (complete, or failed for a reason of
their own); a study never runs more.

A new study records a fingerprint of everything its trials' costs depend on (rigs, calibrations,
scenarios, weights, aggregate, controller, search space: :func:`objective_fingerprint`); a study
whose fingerprint differs from the run's is refused, never resumed with another objective's costs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..params import ParameterError, check_count
from .objective import Objective, tuning_metrics
from .space import Dimension, values_to_overrides
from .storage import (  # noqa: F401 - part of this module's API: where a study's trials are kept
    check_journal,
    check_scheduler,
    check_storage,
    open_storage,
    owner_alive,
    process_owner,
    remove_unused_journal,
)

__all__ = ["StudyConfig", "StudyOutcome", "open_storage", "check_storage", "check_journal", "check_scheduler",
           "remove_unused_journal", "make_sampler", "run_study", "check_resumable", "SAMPLERS", "objective_fingerprint",
           "MAX_SEED"]

SAMPLERS = ("tpe", "cmaes")
#: the largest sampler seed (NumPy's legacy generator, which Optuna's samplers seed, takes 32 bits)
MAX_SEED = 2**32 - 1
#: a trial asked but never given its owner (its process killed between the two journal records)
#: is taken as abandoned once it has run this long, s
OWNERLESS_GRACE = 5.0


@dataclass(frozen=True)
class StudyConfig:
    """How a study runs: its name and storage, the budget, the population, the sampler and its seed, and
    where the batches go (``backend``, ``scheduler``, ``workers`` as :func:`~pneuservo.runs.run`)."""

    name: str = "pneuservo"
    storage: str | None = None
    trials: int = 400
    population: int = 16
    sampler: str = "tpe"
    seed: int = 0
    workers: int | None = None
    backend: str = "local"
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ParameterError(f"--study {self.name!r}: a study needs a name")
        object.__setattr__(self, "trials", check_count("--trials", self.trials, 1, math.inf))
        object.__setattr__(self, "population", check_count("--population", self.population, 1, 1024))
        if self.sampler not in SAMPLERS:
            raise ParameterError(f"--sampler {self.sampler!r}: allowed values are {', '.join(SAMPLERS)}")
        object.__setattr__(self, "seed", check_count("--seed", self.seed, 0, MAX_SEED))


@dataclass
class StudyOutcome:
    """The best trial of a study and what it took."""

    best_values: dict[str, float]
    best_cost: float
    best_trial: int
    best_parts: list
    trials_done: int
    trials_this_run: int
    wall_time: float
    simulated_time: float
    history: list[tuple[int, float]] = field(default_factory=list)
    importances: dict[str, float] = field(default_factory=dict)
    optuna_seconds: float = 0.0
    simulation_seconds: float = 0.0


def make_sampler(name: str, seed: int, population: int) -> Any:
    """The seeded Optuna sampler of ``name`` (``tpe`` or ``cmaes``)."""
    import optuna

    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=max(10, population))
    try:
        import cmaes  # noqa: F401 - Optuna's CMA-ES sampler needs it
    except ModuleNotFoundError:
        raise ParameterError("--sampler cmaes needs the package cmaes (pip install cmaes)") from None
    return optuna.samplers.CmaEsSampler(seed=seed, popsize=max(population, 4), warn_independent_sampling=False)


def _distributions(space: Sequence[Dimension]) -> dict[str, Any]:
    from optuna.distributions import FloatDistribution

    return {d.name: FloatDistribution(d.lo, d.hi, log=d.log) for d in space}


def _space_key(space: Sequence[Dimension]) -> list:
    return [[d.name, d.section, d.lo, d.hi, d.log] for d in space]


#: study user attribute: what its trials' costs depend on (:func:`objective_fingerprint`)
_FINGERPRINT = "pneuservo_objective"
#: how the refusal to resume names each part of the fingerprint (in this order)
_FINGERPRINT_LABELS = {
    "controller": "the controller: --controller",
    "space": "the search space: --param",
    "rigs": "the rig: --rig, --robust, --robust-seed",
    "calibrations": "the deadband calibrations",
    "scenarios": "the scenarios: --scenario, --as-written, or the rig they are moved to",
    "weights": "the weights: --weight",
    "aggregate": "robust mode's aggregate: --aggregate, --percentile",
    "rejection": "the chatter limits (the starting gains' chatter on each rig and scenario)",
    "cost": "the cost function of another pneuservo version",
    "io": "the I/O configuration: --io",
}


def _label_order(key: str) -> tuple[int, str]:
    keys = list(_FINGERPRINT_LABELS)
    return (keys.index(key) if key in keys else len(keys), key)


def _json_default(obj: Any) -> Any:
    import dataclasses
    import enum

    from ..params import to_dict

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_dict(obj)
    if isinstance(obj, enum.Enum):
        return obj.value
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    raise TypeError(f"cannot fingerprint a {type(obj).__name__}")


def _digest(value: Any) -> str:
    import hashlib
    import json

    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _without(obj: Any, keys: tuple[str, ...]) -> Any:
    """``obj`` as a plain table without ``keys`` (provenance that does not change a run: a calibration
    learned again on the same rig differs only in its time stamp)."""
    import dataclasses

    from ..params import to_dict

    if not dataclasses.is_dataclass(obj):
        return obj
    return {k: v for k, v in to_dict(obj).items() if k not in keys}


def objective_fingerprint(objective: Any, space: Sequence[Dimension], context: dict[str, Any] | None = None
                          ) -> dict[str, str]:
    """A hash per part of what a trial's cost depends on: controller, search space, rigs, calibrations,
    scenarios (as run: moved to the rig, with its starting gains), weights, aggregate and the cost's
    constants (and ``context``). A resumed study must match all of them, else its stored costs would
    be another objective's. Parts an objective lacks (test stand-ins) are left out; so are the chatter
limits of an objective without them."""
    from .objective import CHATTER_WEIGHT, FAIL_COST, SATURATION_WEIGHT

    parts: dict[str, Any] = {"controller": objective.controller, "space": _space_key(space),
                             "cost": [CHATTER_WEIGHT, SATURATION_WEIGHT, FAIL_COST]}
    rigs = getattr(objective, "rigs", None)
    if rigs is not None:
        parts["rigs"] = list(rigs)
        parts["calibrations"] = [_without(c, ("created", "note")) for c in getattr(objective, "calibrations", ())]
        # with one rig, mean and any percentile are the same cost
        agg = getattr(objective, "aggregate", "mean")
        parts["aggregate"] = ("one rig" if len(rigs) == 1 else
                              [agg, float(objective.percentile)] if agg == "percentile" else agg)
        limits = getattr(objective, "chatter_limits", None)
        if limits is not None:
            parts["rejection"] = [[float(x) for x in row] for row in limits]
        rms = getattr(objective, "rms_limits", None)
        if rms is not None:
            parts["rejection"] = {"chatter": parts.get("rejection"), "rms": [[float(x) for x in row] for row in rms]}
    scenarios = getattr(objective, "scenarios", None)
    if scenarios is not None:
        # the names and descriptions do not change a run
        parts["scenarios"] = [_without(sc, ("name", "description", "paper_figure")) for sc in scenarios]
        parts["weights"] = [float(w) for w in objective.weights]
    parts.update(context or {})
    return {k: _digest(v) for k, v in parts.items()}


_OWNER = "pneuservo_owner"


def _abandoned(t: Any, owner: str) -> bool:
    """Whether the running trial ``t`` of ``owner`` ('' when it never got one) was left by a dead process:
    its owner no longer runs on this host, or it has no owner and has run longer than
    :data:`OWNERLESS_GRACE` (the owner is written right after the trial is asked; a process killed in
    between leaves a trial that no one will ever finish, and it would hold one trial of the budget)."""
    import datetime

    if owner:
        return not owner_alive(owner)
    start = t.datetime_start
    if start is None:
        return False
    return (datetime.datetime.now() - start).total_seconds() > OWNERLESS_GRACE


def _ownerless_running(study: Any) -> list:
    import optuna

    return [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
            if not t.user_attrs.get(_OWNER)]


def _requeue_stale(study: Any, storage: Any) -> int:
    """Fail (``requeued``) the running trials of dead processes on this host (:func:`_abandoned`) and ask
    their values again."""
    import optuna

    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        owner = t.user_attrs.get(_OWNER, "")
        if _abandoned(t, owner):
            storage.set_trial_user_attr(t._trial_id, "requeued", True)
            storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
            if t.params:
                study.enqueue_trial(t.params, skip_if_exists=False)
            n += 1
    return n


def _budget_used(study: Any) -> tuple[int, int]:
    """(finished trials that count against the budget, trials running in other processes)."""
    import optuna

    done = running = 0
    for t in study.get_trials(deepcopy=False):
        if t.state == optuna.trial.TrialState.COMPLETE or (t.state == optuna.trial.TrialState.FAIL and _counts(t)):
            done += 1
        elif t.state == optuna.trial.TrialState.RUNNING:
            running += 1
    return done, running


def _counts(t: Any) -> bool:
    """A failed trial counts against the budget unless it was requeued or asked beyond the budget."""
    return not (t.user_attrs.get("requeued") or t.user_attrs.get("over_budget"))


def _beyond_budget(study: Any, asked: list, budget: int) -> list:
    """The trials of ``asked`` that another process's trials leave no budget for.

    Several processes on one study count and ask at the same time; the storage numbers the
    trials atomically, so the first ``budget`` counted trials in number order are the ones that
    run, whoever asked them.
    """
    import optuna

    counted = sorted(t.number for t in study.get_trials(deepcopy=False)
                     if t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.RUNNING)
                     or (t.state == optuna.trial.TrialState.FAIL and _counts(t)))
    allowed = set(counted[:budget])
    return [t for t in asked if t.number not in allowed]


def _stored_fingerprint(study: Any, config: StudyConfig, fingerprint: dict) -> dict | None:
    """The fingerprint stored with ``study`` (None: a new study); a ParameterError when its trials were judged on
    other parameters than ``fingerprint`` (or by a pneuservo that recorded none)."""
    stored = study.user_attrs.get(_FINGERPRINT)
    if stored is None and study.user_attrs.get("definition") is not None:
        # made before fingerprints: what its trials were judged on is unknown, so its costs may not hold here
        raise ParameterError(f"--study {config.name!r}: the study in this storage was made by an older pneuservo that "
                             "did not record its rig, scenarios and weights; give a new --storage or --out, or "
                             "another --study name")
    if stored is not None and stored != fingerprint:
        differ = [_FINGERPRINT_LABELS.get(k, k) for k in sorted(set(stored) | set(fingerprint), key=_label_order)
                  if stored.get(k) != fingerprint.get(k)]
        raise ParameterError(f"--study {config.name!r}: the study in this storage was made for other parameters "
                             f"({'; '.join(differ)} differ) and its trials' costs do not hold for this run; give a "
                             "new --storage or --out, or another --study name")
    return stored


def check_resumable(objective: Objective, space: Sequence[Dimension], config: StudyConfig,
                    context: dict[str, Any] | None = None) -> None:
    """What :func:`run_study` would refuse about a study already in ``config.storage`` (made for other parameters),
    checked without running anything or creating a study: a study on a real rig checks it before its reference
    experiments. Nothing to check for a journal file not yet made or a study not yet in the storage."""
    import optuna

    if config.storage is None or ("://" not in config.storage and not Path(config.storage).exists()):
        return
    storage = open_storage(config.storage)
    if config.name not in optuna.get_all_study_names(storage=storage):
        return
    study = optuna.load_study(study_name=config.name, storage=storage)
    _stored_fingerprint(study, config, objective_fingerprint(objective, space, context))


def run_study(objective: Objective, space: Sequence[Dimension], config: StudyConfig,
              start: dict[str, float] | Sequence[dict[str, float]] | None = None,
              progress: Callable[[int, int, float], Any] | None = None,
              evaluate: Callable[[list[tuple[int, dict]]], dict[int, tuple[float, list]]] | None = None,
              requeue_interrupted: bool = True, context: dict[str, Any] | None = None) -> StudyOutcome:
    """Run (or resume) the study until its budget of trials has finished; return the best trial.

    Parameters
    ----------
    objective : Objective
        The scenarios, rigs and calibrations each trial runs.
    space : sequence of Dimension
        The searched values.
    config : StudyConfig
    start : dict or sequence of dict, optional
        Values asked first (the rig's starting gains, the shipped gains), when the study is new;
        each is moved into the boxes, and a repeated one is asked once.
    progress : callable, optional
        ``progress(done, budget, best_cost)`` after each round.
    evaluate : callable, optional
        Instead of the simulated batch: ``evaluate([(trial, overrides), ...]) -> {trial: (cost, parts)}``
        (a study on a real rig runs its trials this way, one at a time).
    requeue_interrupted : bool
        An interrupted round's trials are asked again by the next run and cost no budget
        (simulated trials); False: they fail and count (experiments on a real rig).
    context : dict, optional
        Anything else a trial's cost depends on (``{"io": ...}``: the I/O configuration of a study on
        a real rig); part of the study's fingerprint (:func:`objective_fingerprint`).
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    t0 = time.perf_counter()
    sampler = make_sampler(config.sampler, config.seed, config.population)  # a bad seed fails before the storage opens
    storage = open_storage(config.storage)
    try:
        study = optuna.create_study(study_name=config.name, storage=storage, sampler=sampler, direction="minimize",
                                    load_if_exists=True)
    except Exception as exc:  # noqa: BLE001 - a storage that cannot hold the study
        raise ParameterError(f"--study {config.name!r}: cannot open it in the storage ({str(exc).splitlines()[0]})") from None
    fingerprint = objective_fingerprint(objective, space, context)
    stored = _stored_fingerprint(study, config, fingerprint)
    if stored is None:
        study.set_user_attr(_FINGERPRINT, fingerprint)
        starts = [] if start is None else [start] if isinstance(start, dict) else list(start)
        seen: list[dict] = []
        for values in starts:
            clipped = {d.name: min(max(float(values[d.name]), d.lo), d.hi) for d in space}
            if clipped not in seen:
                seen.append(clipped)
                study.enqueue_trial(clipped)
    _requeue_stale(study, storage)
    dists = _distributions(space)
    optuna_s = sim_s = simulated = 0.0
    ran = 0
    run = evaluate or (lambda pairs: _evaluate_batch(objective, pairs, config))
    while True:
        done, running = _budget_used(study)
        k = min(config.population, config.trials - done - running)
        if k <= 0 and running and _ownerless_running(study):
            # a trial without an owner holds budget: once it is older than the grace period it is requeued
            time.sleep(OWNERLESS_GRACE / 5)
            _requeue_stale(study, storage)
            continue
        if k <= 0:
            break
        a = time.perf_counter()
        asked = []
        for _ in range(k):
            trial = study.ask(dists)
            trial.set_user_attr(_OWNER, process_owner())
            asked.append(trial)
        if config.storage is not None:  # a stored study may have other processes asking at the same moment
            for t in _beyond_budget(study, asked, config.trials):
                t.set_user_attr("over_budget", True)
                study.tell(t, state=optuna.trial.TrialState.FAIL)
                asked.remove(t)
            if not asked:
                optuna_s += time.perf_counter() - a
                break
        optuna_s += time.perf_counter() - a
        pairs = [(t.number, values_to_overrides(space, t.params)) for t in asked]
        b = time.perf_counter()
        try:
            costs = run(pairs)
        except BaseException:
            for t in asked:  # interrupted: the next run asks these values again (no trial lost, no budget spent)
                if requeue_interrupted:
                    t.set_user_attr("requeued", True)
                study.tell(t, state=optuna.trial.TrialState.FAIL)
                if requeue_interrupted:
                    study.enqueue_trial(t.params, skip_if_exists=False)
            raise
        sim_s += time.perf_counter() - b
        simulated += len(asked) * objective.simulated_seconds_per_trial
        a = time.perf_counter()
        for t in asked:
            cost, parts = costs[t.number]
            t.set_user_attr("parts", parts)
            study.tell(t, cost)
        optuna_s += time.perf_counter() - a
        ran += len(asked)
        if progress is not None:
            progress(done + len(asked), config.trials, _best_value(study))
    return _outcome(study, ran, time.perf_counter() - t0, simulated, optuna_s, sim_s)


def _evaluate_batch(objective: Objective, pairs: list[tuple[int, dict]], config: StudyConfig):
    from ..runs import run

    plans = [p for trial, over in pairs for p in objective.plans(trial, over)]
    batch = run(plans, metrics=tuning_metrics, workers=config.workers, backend=config.backend,
                scheduler=config.scheduler)
    return objective.trial_costs(batch.rows)


def _best_value(study: Any) -> float:
    try:
        return float(study.best_value)
    except ValueError:
        return math.nan


def _outcome(study: Any, ran: int, wall: float, simulated: float, optuna_s: float, sim_s: float) -> StudyOutcome:
    import optuna

    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        raise ParameterError(f"study {study.study_name!r}: no trial finished")
    best = min(complete, key=lambda t: (t.value, t.number))
    history = [(t.number, float(t.value)) for t in sorted(complete, key=lambda t: t.number)]
    importances: dict[str, float] = {}
    if len(complete) >= 8:
        try:
            importances = {k: float(v) for k, v in optuna.importance.get_param_importances(study).items()}
        except Exception:  # noqa: BLE001 - importance needs varied trials; a study without them has none
            importances = {}
    return StudyOutcome(dict(best.params), float(best.value), best.number, best.user_attrs.get("parts", []),
                        len(complete), ran, wall, simulated, history, importances, optuna_s, sim_s)
