"""A plan's mutable set-up: :func:`instantiate` (the plan itself is never written).

The :class:`~pneuservo.sim.run.RunSetup` of a closed loop (built from the memoised run templates of
sim/run.py, with its own copies of every table), or an :class:`OpenLoopSetup` (the inputs of
:func:`~pneuservo.sim.open_loop.simulate_open_loop`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import ParameterError
from ..plant.rig_params import RigParams
from .plan import PlanKind, RunPlan

__all__ = ["OpenLoopSetup", "instantiate"]


@dataclass
class OpenLoopSetup:
    """What an open-loop plan runs from: the arguments of :func:`~pneuservo.sim.open_loop.simulate_open_loop`
    (rig, commands V, duration s, seed, noise) and the metadata its result gets."""

    rig: RigParams
    u1: np.ndarray
    u2: np.ndarray
    duration: float
    seed: int
    noise: bool
    metadata: dict


def instantiate(plan: RunPlan, calibration: Any = None) -> Any:
    """The mutable set-up of ``plan`` (a fresh one on every call; the plan is not written).

    Closed loop and learning: a :class:`~pneuservo.sim.run.RunSetup` (its own tables, its
    controller's own parameters, its noise drawn), to be run with :func:`~pneuservo.sim.run.run_setup`.
    A plan with a ``learning`` plan runs that first (as :func:`~pneuservo.sim.execute.simulate` does)
    and loads the deadband it ends with, unless ``calibration`` gives it. Open-loop kinds: an
    :class:`OpenLoopSetup`.
    """
    from . import run as _run

    if not isinstance(plan, RunPlan):
        raise ParameterError(f"plan = {plan!r}: expected a RunPlan (sim.plan.prepare)")
    if plan.kind in (PlanKind.PROGRAMME, PlanKind.OPEN_LOOP):
        u1, u2 = plan._open_loop_commands()
        meta = {} if plan.programme is None else {"programme": plan.programme.name,
                                                  "title": f"{plan.programme.name} on the simulated rig"}
        return OpenLoopSetup(plan.rig, np.array(u1), np.array(u2), len(u1) * plan.rig.control_period, plan.seed,
                             plan.noise, meta)
    cal = plan.controller.calibration
    if plan.learning is not None:
        cal = calibration if calibration is not None else _learned(plan.learning)
    elif calibration is not None:
        raise ParameterError("calibration: the plan has no learning run to take a calibration for")
    return _run._instantiate(_run._template(plan.scenario, cal, plan.rig_base), plan.scenario, own_tables=True)


def _learned(plan: RunPlan) -> Any:
    """The deadband the learning ``plan`` ends with (its run as :func:`~pneuservo.sim.execute.simulate` makes it)."""
    from . import run as _run

    setup = _run._private_setup(plan.scenario, None, plan.rig_base)
    _run.run_setup(setup)
    return _run.learned_calibration(setup)
