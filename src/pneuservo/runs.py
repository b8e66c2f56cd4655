"""One way to run a plant and a controller: :func:`run` a plan, or many.

A plan (:func:`~pneuservo.sim.plan.prepare`, :func:`~pneuservo.sim.plan.prepare_learning`,
:func:`~pneuservo.sim.plan.prepare_programme`, :func:`~pneuservo.sim.plan.prepare_open_loop`) says
what is computed; :func:`run` says how:

* a plan without an I/O configuration is simulated (:func:`pneuservo.sim.execute.simulate`): one
  plan gives a :class:`~pneuservo.sim.result.SimResult` (``result.final`` holds what it ended with),
  a sequence a :class:`~pneuservo.sim.batch.BatchResult` on the chosen parallel backend;
* a plan with one (``prepare(..., io=load_io_config("io.toml"))``) runs on that rig through the
  real-time runtime (:func:`pneuservo.rt.session.play`) and gives its
  :class:`~pneuservo.rt.session.RunReport`; the valves end at 5 V however the run ends.
  :class:`~pneuservo.rt.session.RunOutput` (also here) says where its files go.

This module sits above the runtime and below the applications (tuning, experiments,
identification, the live view): it is the one place both paths meet.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Callable

from .params import ParameterError
from .rt.session import RunOutput
from .sim.plan import RunPlan

__all__ = ["RunOutput", "run"]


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
        return _on_rig(plans, out, controller)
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


def _on_rig(plan: RunPlan, out: RunOutput | None, controller: Any) -> Any:
    """A plan through the runtime on the rig of ``plan.io`` (:func:`pneuservo.rt.session.play`)."""
    if controller is not None:
        raise ParameterError("controller: a run on a rig runs the plan's controller (the runtime steps it)")
    from .rt import session

    return session.play(plan, out)
