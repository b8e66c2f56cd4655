"""The deadband-learning run's parts that need no run: its scenario and rig, whether a run learns first, and what is
wrong with a learned deadband.

The learning itself (paper §4.1, Fig. 4) is a plan (:func:`pneuservo.sim.plan.prepare_learning`) run as any other
(:func:`pneuservo.sim.execute.simulate`); these are the rules around it the plans, the batch, the runtime and the
command line share.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from ..params import ParameterError
from .scenario import Calibration, ControllerKind, Scenario

if TYPE_CHECKING:
    from ..plant.rig_params import RigParams
    from .result import SimResult

__all__ = ["needs_own_learning", "resolve_calibration", "learning_problems", "learning_with_gains"]


def needs_own_learning(scenario: Scenario, calibration: Any = None) -> bool:
    """Whether a run of ``scenario`` given ``calibration`` first learns its own deadband
    (the paper's controller with ``calibration = "learn"`` and none given)."""
    return (calibration is None and scenario.controller is ControllerKind.APC
            and scenario.calibration is Calibration.LEARN)


def resolve_calibration(scenario: Scenario, calibration: Any = None) -> Any:
    """The given calibration, else the scenario's calibration file (``calibration =
    "file"``, paper's controller), else None (see :func:`needs_own_learning`)."""
    if calibration is None and scenario.controller is ControllerKind.APC and scenario.calibration is Calibration.FILE:
        from ..control.calibration import load_calibration
        from ..params import ParameterError

        try:
            return load_calibration(scenario.calibration_file)
        except ParameterError as exc:
            raise ParameterError(f"scenario.calibration_file: {exc}") from None
    return calibration


def _learning_run(rig_base: RigParams | None, scenario: Scenario | None) -> tuple[Scenario, None, RigParams | None]:
    """The scenario, calibration and base rig of a deadband-learning run on ``rig_base``: the built-in
    ``deadband_learning`` scenario unless another is given; the rig's rod blocked, horizontal, without payload."""
    from ..plant.mechanics import Orientation
    from .scenario import builtin_scenario

    sc = builtin_scenario("deadband_learning") if scenario is None else scenario
    base = rig_base
    if base is not None:
        base = dataclasses.replace(base, mechanics=dataclasses.replace(
            base.mechanics, blocked=True, orientation=Orientation.HORIZONTAL, payload_mass=0.0))
    return sc, None, base


def learning_problems(cal: Any, result: SimResult, scenario: Scenario) -> list[str]:
    """What is wrong with the calibration ``cal`` a learning run ``result`` of ``scenario`` ended with
    (:func:`pneuservo.control.calibration.calibration_problems`; empty if it converged).

    Besides the projection bounds, the RMS chamber force errors ``f1_err``, ``f2_err`` (N) over the
    reference's final segment (the final 1 Hz segment of the paper's programme; the whole run for a
    reference without segments) are judged against its amplitude (N); samples a runtime log lacks
    (NaN) are left out, and a run without those signals is judged on its bounds alone.
    """
    from ..control.calibration import calibration_problems

    ref = scenario.reference
    start = ref.segments()[-1].start if hasattr(ref, "segments") else 0.0
    window = np.asarray(result.t) >= start
    errors = []
    for name in ("f1_err", "f2_err"):
        if name not in result:  # a learning scenario moved to another force mode: no chamber errors to judge
            errors.append(float("nan"))
            continue
        e = np.asarray(result[name], dtype=float)[window]
        e = e[np.isfinite(e)]
        errors.append(float(np.sqrt(np.mean(e * e))) if e.size else float("nan"))
    amplitude = getattr(ref, "amplitude", None)
    return calibration_problems(cal, None, (errors[0], errors[1]), None if amplitude is None else float(amplitude))


def learning_with_gains(scenario: Scenario, gains: Any) -> Scenario:
    """The learning ``scenario`` run with the gains file ``gains`` (a
    :class:`~pneuservo.control.gains_file.GainsFile` of the paper's controller; None: unchanged),
    merged as ``run --gains`` merges them (:func:`~pneuservo.sim.scenario.with_gains`).

    Raises
    ------
    ParameterError
        The file is for a baseline controller (which has no deadband to learn).
    """
    from .scenario import with_gains

    if gains is None:
        return scenario
    if gains.controller != ControllerKind.APC.value:
        raise ParameterError(f"--gains: the file is for controller {gains.controller!r}; the deadband learning runs "
                             "the paper's controller and needs a gains file of controller = 'apc'")
    return with_gains(scenario, gains)
