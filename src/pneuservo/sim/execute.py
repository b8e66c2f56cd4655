"""Simulate plans: :func:`simulate` one :class:`~pneuservo.sim.plan.RunPlan` or many.

One plan gives a :class:`~pneuservo.sim.result.SimResult`; a sequence of plans gives a
:class:`~pneuservo.sim.batch.BatchResult` (one row of metrics per plan, in vectorised blocks
on the chosen parallel backend: :mod:`pneuservo.sim.batch`). What a run ends with is in
``result.final`` (:class:`FinalState`): the deadband the paper's controller holds at the end
(the calibration a learning plan learns) and its adapted state. The plan is never written:
each run works on a fresh instance (:func:`~pneuservo.sim.instance.instantiate`).

A plan with an I/O configuration (``plan.io``) runs on a rig through the runtime, not here:
:func:`pneuservo.runs.run` takes both kinds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..params import ParameterError
from .plan import PlanKind, RunPlan

__all__ = ["FinalState", "simulate"]


@dataclass(frozen=True)
class FinalState:
    """What a run ends with.

    Attributes
    ----------
    calibration : DeadbandCalibration or None
        The deadband the paper's controller holds at the end of the run (a learning plan's
        result: paper §4.1, the final 1 Hz segment); None for a baseline controller or an open loop.
    controller_state : float64[n] or None
        The controller's adapted state at the end (read-only; ``AdaptiveController.adapted_state``
        of the paper's controller), None for an open loop.
    """

    calibration: Any = None
    controller_state: np.ndarray | None = None


def simulate(plans: RunPlan | Sequence[RunPlan], *, workers: int | None = None, backend: str = "local",
             client: Any = None, scheduler: str | None = None, keep_traces: bool = False,
             metrics: Callable[[Any, Any], dict[str, Any]] | None = None,
             progress: Callable[..., Any] | None = None, vectorise: bool = True, controller: Any = None) -> Any:
    """Simulate one plan (a :class:`~pneuservo.sim.result.SimResult`) or a sequence of plans (a
    :class:`~pneuservo.sim.batch.BatchResult`).

    Parameters
    ----------
    plans : RunPlan or sequence of RunPlan
        What to run (:func:`~pneuservo.sim.plan.prepare`, :func:`~pneuservo.sim.plan.prepare_learning`,
        :func:`~pneuservo.sim.plan.prepare_programme`, :func:`~pneuservo.sim.plan.prepare_open_loop`).
        A plan with a ``learning`` plan learns its deadband first.
    workers, backend, client, scheduler, keep_traces, metrics, vectorise
        A sequence: the parallel execution (:mod:`pneuservo.sim.batch`: ``backend`` ``"local"``
        or ``"dask"``; ``keep_traces`` keeps each run's result in ``.traces``; ``metrics(result,
        scenario) -> dict`` the row's figures). Ignored for one plan.
    progress : callable, optional
        One plan: ``progress(samples_done)`` after each chunk of control samples. A sequence:
        ``progress(done, total)`` after each finished chunk of plans.
    controller : object, optional
        One closed-loop plan only: a controller written in Python (``step_array(meas, ref, out)``)
        run instead of the plan's, through the same plant kernels (slower).

    Returns
    -------
    SimResult or BatchResult
        One plan: its result, with ``result.final`` (:class:`FinalState`). A sequence of
        closed-loop plans: one row per plan (``variant``, the plan's ``description``, the metrics);
        of learning plans: ``finals`` holds each plan's :class:`FinalState` in plan order.

    Raises
    ------
    ParameterError
        Bad input (a plan with ``io`` set, a Python controller for a sequence, an unknown backend).
    SimulationError
        One plan: the plant state became non-finite.
    BatchError
        A sequence: a run failed (the message names it).
    """
    if isinstance(plans, RunPlan):
        _check_simulated(plans, "plan")
        return _simulate_one(plans, progress, controller)
    plans = _checked_plans(plans)
    if controller is not None:
        raise ParameterError("controller: a Python controller runs one plan at a time (give one RunPlan)")
    from .batch import check_batch_args

    check_batch_args(workers, backend, client, scheduler, keep_traces, metrics, progress, vectorise)
    kinds = {p.kind for p in plans}
    options = dict(workers=workers, backend=backend, client=client, scheduler=scheduler, progress=progress,
                   vectorise=vectorise)
    if kinds == {PlanKind.LEARNING}:
        return _learn_many(plans, options)
    if kinds <= {PlanKind.CLOSED_LOOP}:
        return _batch(plans, options, keep_traces, metrics)
    raise ParameterError("plans: a sequence runs closed-loop plans or learning plans, one kind at a time "
                         f"(got {', '.join(sorted(k.value for k in kinds))}); run open-loop plans one by one")


def _check_simulated(plan: Any, where: str) -> None:
    if not isinstance(plan, RunPlan):
        raise ParameterError(f"{where} = {plan!r}: expected a RunPlan (pneuservo.sim.plan.prepare)")
    if plan.io is not None:
        raise ParameterError(f"{where}: the plan runs on a rig (io is set); pneuservo.runs.run runs it through the "
                             "runtime")


def _checked_plans(plans: Any) -> list[RunPlan]:
    try:
        items = list(plans)
    except TypeError:
        raise ParameterError(f"plans: expected a RunPlan or a sequence of RunPlan, got {type(plans).__name__}") from None
    if not items:
        raise ParameterError("plans: no plans to run")
    for i, p in enumerate(items):
        _check_simulated(p, f"plans[{i}]")
    return items


def _final(setup: Any) -> FinalState:
    """The :class:`FinalState` of a finished closed-loop or learning set-up."""
    from .run import learned_calibration

    obj = setup.controller.obj
    if not hasattr(obj, "adapted_state"):  # a baseline: no deadband, no adapted state of the paper's kind
        state = np.array(setup.controller.state, copy=True)
        state.flags.writeable = False
        return FinalState(None, state)
    state = np.array(obj.adapted_state, copy=True)
    state.flags.writeable = False
    return FinalState(learned_calibration(setup), state)


def _simulate_one(plan: RunPlan, progress: Callable[[int], Any] | None, controller: Any) -> Any:
    from .closed_loop import start_plant_compile
    from .run import _private_setup, run_setup

    if plan.kind in (PlanKind.PROGRAMME, PlanKind.OPEN_LOOP):
        if controller is not None:
            raise ParameterError("controller: an open-loop plan has no controller to replace")
        from .instance import instantiate
        from .open_loop import simulate_open_loop

        s = instantiate(plan)
        result = simulate_open_loop(s.rig, s.u1, s.u2, s.duration, seed=s.seed, noise=s.noise)
        result.metadata.update(s.metadata)
        result.final = FinalState()
        return result
    start_plant_compile()  # a first run: the plant side compiles on a second CPU meanwhile
    calibration = plan.controller.calibration
    if plan.learning is not None:
        calibration = _simulate_one(plan.learning, progress, None).final.calibration
    setup = _private_setup(plan.scenario, None if plan.kind is PlanKind.LEARNING else calibration, plan.rig_base)
    result = run_setup(setup, progress, controller)
    result.final = FinalState() if controller is not None else _final(setup)
    return result


def _learn_many(plans: list[RunPlan], options: dict) -> Any:
    """The learning plans in vectorised blocks (the batch's learning chunks: sim/batch.py)."""
    import time

    from .batch import BatchResult, _learn_runs

    t0 = time.perf_counter()
    finals = _learn_runs([(p.rig_base, p.scenario) for p in plans], **options)
    rows = [{"variant": i, **p.description} for i, p in enumerate(plans)]
    wall = time.perf_counter() - t0
    return BatchResult(rows, None, wall, float(sum(p.duration for p in plans)), options["backend"],
                       options["workers"] or 0, finals=[FinalState(cal, None) for cal in finals])


def _batch(plans: list[RunPlan], options: dict, keep_traces: bool, metrics: Any) -> Any:
    """Closed-loop plans as a batch: their learning plans first (in blocks), then the runs."""
    from .batch import _run_variants, _Variant

    calibrations: list[Any] = [p.controller.calibration for p in plans]
    learning = [i for i, p in enumerate(plans) if p.learning is not None]
    if learning:
        learned = _learn_many([plans[i].learning for i in learning], dict(options, progress=None))
        for i, final in zip(learning, learned.finals):
            calibrations[i] = final.calibration
    variants = [_Variant(p.scenario, p.rig_base, cal, description=dict(p.description) or
                        {"scenario": p.scenario.name, "seed": p.scenario.seed})
                for p, cal in zip(plans, calibrations)]
    return _run_variants(variants, keep_traces=keep_traces, metrics=metrics, **options)
