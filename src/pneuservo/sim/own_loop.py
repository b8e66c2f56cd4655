"""The controller of a run, from the files the workflow writes, for the user's own 1 kHz loop.

``pneuservo calibrate --io`` writes a deadband calibration, ``pneuservo tune`` a gains file
and the user has a ``rig.toml``; :func:`controller_from_files` turns them into the
controller ``pneuservo run SCENARIO --io io.toml --gains gains.toml --calibration
deadband.toml`` steps: the rig-aware starting gains and settings
(:func:`~pneuservo.sim.rig_defaults.rig_gains`, :func:`~pneuservo.sim.rig_defaults.rig_settings`),
the gains file's overrides on top, the calibration applied, the deadband's ``d_n``, ``d_p``
frozen and ``b0`` and Θ adapting (the catalogue's position scenarios).

Both go through :func:`scenario_on_rig` (the scenario as a run on the rig has it) and
:func:`pneuservo.sim.run.build_controller` (the controller of that scenario), so the two
cannot drift apart.
"""

from __future__ import annotations

import os
from typing import Any, Callable

from ..params import ParameterError
from ..plant.rig_params import RigParams

__all__ = ["controller_from_files", "scenario_on_rig", "as_rig", "as_gains_file", "as_calibration", "OWN_LOOP_SCENARIO",
           "MODES"]

#: the catalogue scenario whose controller settings an own loop gets (adaptation flags, rig-aware tables)
OWN_LOOP_SCENARIO = "position_adaptive"
#: what the controller can track (``AdaptiveController.mode``; the baselines: position only)
MODES = ("position", "force_chamber", "force_net")


def scenario_on_rig(scenario: Any, rig: RigParams | None = None, gains: Any = None, move: bool = True) -> Any:
    """``scenario`` as a run on ``rig`` with ``gains`` has it (``pneuservo run SCENARIO --io io.toml --gains F``).

    A rig moves the scenario to it (:func:`~pneuservo.sim.rig_defaults.rig_scenario`: the
    rig-aware starting gains and settings, and with ``move`` its reference and loads; the
    deadband learning is scaled by :func:`~pneuservo.sim.rig_defaults.calibration_scenario`
    instead and is left alone); the gains file's tables (:class:`~pneuservo.control.gains_file.GainsFile`)
    go on top (:func:`~pneuservo.sim.scenario.with_gains`).

    Raises
    ------
    ParameterError
        The gains file is for another controller than the scenario runs.
    """
    from .rig_defaults import rig_scenario
    from .scenario import with_gains

    if rig is not None and scenario.name != "deadband_learning":
        scenario = rig_scenario(scenario, rig, move=move)
    if gains is not None:
        scenario = with_gains(scenario, gains)
    return scenario


def _object_or_file(value: Any, argument: str, kind: type, load: Callable[[Any], Any], expected: str) -> Any:
    """``value`` if it is None or a ``kind``, ``load(value)`` if it is a path; else a ParameterError naming
    ``argument`` and what it expects."""
    if value is None or isinstance(value, kind):
        return value
    if isinstance(value, (str, os.PathLike)):
        return load(value)
    raise ParameterError(f"{argument} = {value!r}: expected {expected}")


def as_rig(rig: Any) -> RigParams | None:
    """A rig argument as :class:`RigParams`: None, a ``RigParams`` or the path of a rig TOML file."""
    from ..plant.rig_params import load_rig

    return _object_or_file(rig, "rig", RigParams, load_rig, "RigParams or the path of a rig TOML file")


def as_gains_file(gains: Any) -> Any:
    """A gains argument as a ``GainsFile``: None, a ``GainsFile`` or the path of a gains.toml."""
    from ..control.gains_file import GainsFile, load_gains

    return _object_or_file(gains, "gains", GainsFile, load_gains,
                           "a GainsFile or the path of a gains.toml (pneuservo tune)")


def as_calibration(calibration: Any) -> Any:
    """A calibration argument as a ``DeadbandCalibration``: None, one, or the path of a calibration file."""
    from ..control.calibration import DeadbandCalibration, load_calibration

    return _object_or_file(calibration, "calibration", DeadbandCalibration, load_calibration,
                           "a DeadbandCalibration or the path of a calibration file (pneuservo calibrate)")


def controller_from_files(rig: RigParams | str | os.PathLike | None = None, gains: Any = None,
                          calibration: Any = None, mode: str = "position") -> Any:
    """The controller a run on ``rig`` with ``gains`` and ``calibration`` uses, ready for one's own loop.

    Parameters
    ----------
    rig : RigParams or path, optional
        The rig (``rig.toml``); None: the paper's rig.
    gains : GainsFile or path, optional
        The gains file of ``pneuservo tune`` (``gains.toml``); None: the rig-aware starting gains
        of the paper's controller.
    calibration : DeadbandCalibration or path, optional
        The deadband calibration of ``pneuservo calibrate`` (paper's controller only); None:
        the controller's initial deadband guess.
    mode : str
        ``"position"``, ``"force_chamber"`` or ``"force_net"`` (the baselines: position only).

    Returns
    -------
    AdaptiveController, or the baseline controller the gains file names
        With the rig-aware gains and settings, the gains file's overrides, the calibration
        applied and ``d_n``, ``d_p`` frozen (``b0`` and Θ adapt): the controller of
        ``pneuservo run position_adaptive --io io.toml --gains gains.toml --calibration
        deadband.toml`` (whose ``[io] rig`` is ``rig``), from its initial state. Call
        ``step(t, x, p1, p2, x_d, v_d, a_d)`` once per control period (s, m, Pa abs → V).

    Raises
    ------
    ParameterError
        A file that does not read, a calibration that does not fit the cylinder or the
        settings, a mode the controller does not have (one line naming the problem).
    """
    from .run import build_controller, build_rig
    from .scenario import Calibration, ControllerKind, Mode, builtin_scenario

    if mode not in MODES:
        raise ParameterError(f"mode = {mode!r}: allowed values are {', '.join(MODES)}")
    base = as_rig(rig)
    gains_file = as_gains_file(gains)
    cal = as_calibration(calibration)
    controller = ControllerKind(gains_file.controller if gains_file is not None else "apc")
    if controller is not ControllerKind.APC:
        if mode != "position":
            raise ParameterError(f"mode = {mode!r}: the {controller.value} controller of the gains file controls "
                                 "position only")
        if cal is not None:
            raise ParameterError(f"calibration: the {controller.value} controller of the gains file uses no deadband "
                                 "calibration (the paper's controller does)")
    carrier = builtin_scenario(OWN_LOOP_SCENARIO).replace(mode=Mode(mode), controller=controller,
                                                          calibration=Calibration.NONE)
    sc = scenario_on_rig(carrier, base, gains_file, move=True)
    return build_controller(sc, build_rig(sc, base), cal).obj
