"""One way to run a plant and a controller: :func:`run` a plan, or many.

A plan (:func:`~pneuservo.sim.plan.prepare`, :func:`~pneuservo.sim.plan.prepare_learning`,
:func:`~pneuservo.sim.plan.prepare_programme`, :func:`~pneuservo.sim.plan.prepare_open_loop`) says
what is computed; :func:`run` says how:

* a plan without an I/O configuration is simulated (:func:`pneuservo.sim.execute.simulate`): one
  plan gives a :class:`~pneuservo.sim.result.SimResult` (``result.final`` holds what it ended with),
  a sequence a :class:`~pneuservo.sim.batch.BatchResult` on the chosen parallel backend;
* a plan with one (``prepare(..., io=load_io_config("io.toml"))``) runs on that rig through the
  real-time runtime and gives its :class:`~pneuservo.rt.session.RunReport`; the valves end at 5 V
  however the run ends. :class:`RunOutput` says where its files go.

This module sits above the runtime and below the applications (tuning, experiments,
identification, the live view): it is the one place both paths meet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .params import ParameterError
from .sim.plan import PlanKind, RunPlan

__all__ = ["RunOutput", "run"]


@dataclass(frozen=True)
class RunOutput:
    """Where and how a run on a rig writes (not part of what it computes).

    Attributes
    ----------
    dir : path or None
        Folder for the log, summary and figures (None: nothing is written; the log stays in memory).
    overwrite : bool
        Replace existing files.
    status : bool
        Draw the live status line (needs ``dir``).
    stem : str or None
        File name stem (default: the scenario's or programme's name).
    install_signals : bool
        Handle SIGINT/SIGTERM (the main thread only).
    log_interval : float
        How often the log writer drains the ring, s.
    prediction : dict or None
        A prediction of ``pneuservo tune`` (:func:`pneuservo.rt.prediction.load_prediction`) the
        summary compares the measured RMS error with (closed-loop plans).
    rod_clamped : bool
        A programme on a blocked rod: the operator confirmed the rod is clamped.
    clock : object or None
        An injected clock (tests).
    """

    dir: str | Path | None = None
    overwrite: bool = False
    status: bool = False
    stem: str | None = None
    install_signals: bool = True
    log_interval: float = 0.1
    prediction: dict | None = None
    rod_clamped: bool = False
    clock: Any = None


def run(plans: RunPlan | Sequence[RunPlan], *, workers: int | None = None, backend: str = "local",
        client: Any = None, scheduler: str | None = None, keep_traces: bool = False,
        metrics: Callable[[Any, Any], dict[str, Any]] | None = None, progress: Callable[..., Any] | None = None,
        vectorise: bool = True, controller: Any = None, out: RunOutput | None = None) -> Any:
    """Run one plan or a sequence of plans (module docstring).

    Parameters
    ----------
    plans : RunPlan or sequence of RunPlan
        What to run.
    workers, backend, client, scheduler, keep_traces, metrics, progress, vectorise, controller
        Simulated plans: as :func:`pneuservo.sim.execute.simulate` (``backend`` is the parallel
        backend, ``"local"`` or ``"dask"``; the I/O backend of a run on a rig is the plan's ``io``).
    out : RunOutput, optional
        A plan with ``io``: where its files go (default: nothing written).

    Returns
    -------
    SimResult, BatchResult or RunReport

    Raises
    ------
    ParameterError
        Bad input, naming the field (a sequence of plans on a rig, ``out`` for a simulated plan).
    """
    if isinstance(plans, RunPlan) and plans.io is not None:
        return _on_rig(plans, out or RunOutput(), controller)
    if out is not None:
        raise ParameterError("out: only a plan with io (a run on a rig) writes files here; save a simulated "
                             "result with result.save(path)")
    if not isinstance(plans, RunPlan):
        try:
            items = list(plans)
        except TypeError:
            items = []
        if any(isinstance(p, RunPlan) and p.io is not None for p in items):
            raise ParameterError("plans: a run on a rig is one plan at a time (the rig is one)")
    from .sim.execute import simulate

    return simulate(plans, workers=workers, backend=backend, client=client, scheduler=scheduler,
                    keep_traces=keep_traces, metrics=metrics, progress=progress, vectorise=vectorise,
                    controller=controller)


def _on_rig(plan: RunPlan, out: RunOutput, controller: Any) -> Any:
    """A plan through the runtime on the rig of ``plan.io``."""
    if not isinstance(out, RunOutput):
        raise ParameterError(f"out = {out!r}: expected a RunOutput")
    if controller is not None:
        raise ParameterError("controller: a run on a rig runs the plan's controller (the runtime steps it)")
    from .rt import session

    common = dict(out_dir=out.dir, overwrite=out.overwrite, status=out.status, clock=out.clock,
                  install_signals=out.install_signals)
    if plan.kind is PlanKind.PROGRAMME:
        from .rt.programme import play_programme

        return play_programme(plan.programme, plan.io, rod_clamped=out.rod_clamped, seed=plan.seed, stem=out.stem,
                              log_interval=out.log_interval, **common)
    if plan.kind is PlanKind.OPEN_LOOP:
        raise ParameterError("plan: given valve commands run on a rig as a programme (prepare_programme)")
    if plan.kind is PlanKind.LEARNING:
        return session.run_on_rig(plan.scenario, plan.io, None, learning=True, stem=out.stem or plan.scenario.name,
                                  log_interval=out.log_interval, **common)
    if plan.learning is not None:
        raise ParameterError(f"scenario {plan.scenario.name!r} has calibration = 'learn': on a rig, learn the "
                             "deadband first (run a prepare_learning plan, or `pneuservo calibrate --io`) and give "
                             "its calibration")
    return session.run_on_rig(plan.scenario, plan.io, plan.controller.calibration, stem=out.stem,
                              log_interval=out.log_interval, prediction=out.prediction, **common)
