"""``pneuservo fmu export controller|rig``: the controller and the simulated rig as FMI 2.0 co-simulation FMUs.

:func:`export_controller` packs the controller a run builds from a rig, a gains file and a
calibration (what :func:`pneuservo.sim.own_loop.controller_from_files` returns, or, with a
scenario, that scenario's controller as ``pneuservo simulate --rig --gains`` builds it, with its
reference table); :func:`export_rig` packs pneuservo's simulated rig as the scenario's run has it.
Everything is checked before the FMU is built (the same checks as a run), so a bad file is one
:class:`~pneuservo.params.ParameterError` line and nothing is written.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from ..params import ParameterError

__all__ = ["export_controller", "export_rig", "CONTROLLER_MODEL", "RIG_MODEL"]

#: the model names (and identifiers) of the two FMUs
CONTROLLER_MODEL = "PneuservoController"
RIG_MODEL = "PneuservoRig"


def _scenario(scenario: Any, rig: Any, gains: Any) -> Any:
    """``scenario`` (name, file or Scenario) as a run on ``rig`` with ``gains`` has it (``simulate --rig --gains``);
    a gains file of another controller than the scenario's runs its own controller (as ``controller_from_files``)."""
    from ..sim.own_loop import scenario_on_rig
    from ..sim.scenario import ControllerKind, Scenario, builtin_scenario_names, resolve_scenario

    sc = scenario if isinstance(scenario, Scenario) else resolve_scenario(str(scenario))
    if gains is not None and gains.controller != sc.controller.value:  # the gains file says which controller
        sc = sc.replace(controller=ControllerKind(gains.controller))
    move = not isinstance(scenario, Scenario) and str(scenario) in builtin_scenario_names()
    return scenario_on_rig(sc, rig, gains, move=move)


def _load(rig: Any, gains: Any, calibration: Any) -> tuple[Any, Any, Any]:
    from ..sim.own_loop import as_calibration, as_gains_file, as_rig

    return as_rig(rig), as_gains_file(gains), as_calibration(calibration)


def _fmu_path(out: str | os.PathLike, overwrite: bool) -> Path:
    """``out`` checked as the FMU file to write: named ``*.fmu`` (importers look for the suffix), writable."""
    from ..files import check_writable

    if Path(out).suffix.lower() != ".fmu":
        raise ParameterError(f"out = {str(out)!r}: an FMU file is named *.fmu (CLI: --out)")
    return check_writable(out, overwrite)


def export_controller(out: str | os.PathLike, rig: Any = None, gains: Any = None, calibration: Any = None,
                      scenario: Any = None, mode: str = "position", overwrite: bool = False) -> Path:
    """Write the controller FMU.

    Parameters
    ----------
    out : path
        The FMU file (``apc.fmu``).
    rig, gains, calibration : path or object, optional
        As :func:`~pneuservo.sim.own_loop.controller_from_files` takes them (None: the paper's rig,
        the rig-aware starting gains of the paper's controller, no calibration). A gains file of a
        baseline exports that baseline.
    scenario : str, path or Scenario, optional
        A scenario whose reference table the FMU carries (``builtin_reference``) and whose
        controller settings it uses (moved to the rig as ``simulate --rig`` moves a catalogue
        scenario); None: the own-loop controller of ``controller_from_files``, reference from the inputs.
    mode : str
        ``position``, ``force_chamber`` or ``force_net`` (without a scenario; a scenario has its own).
    overwrite : bool
        Replace an existing file.

    Raises
    ------
    ParameterError
        A file that does not read, a calibration that does not fit, a gains file for another
        controller, an existing ``out`` without ``overwrite`` (one line).
    """
    from ..control.calibration import DeadbandCalibration
    from ..sim.instance import instantiate
    from ..sim.own_loop import MODES, OWN_LOOP_SCENARIO, scenario_on_rig
    from ..sim.plan import prepare
    from ..sim.run import build_controller, build_rig, check_scenario
    from ..sim.scenario import Calibration, ControllerKind, Mode, builtin_scenario
    from .build import build_fmu, import_pythonfmu
    from .bundle import write_bundle
    from .controller_slave import CONTROLLER_UNITS

    import_pythonfmu()
    out = _fmu_path(out, overwrite)
    base, gains_file, cal = _load(rig, gains, calibration)
    if scenario is not None and mode != "position":  # the scenario's own mode is the FMU's
        raise ParameterError(f"mode = {mode!r}: with a scenario the controller runs the scenario's mode; give one of "
                             "them (CLI: --mode or --scenario)")
    if scenario is None:
        if mode not in MODES:
            raise ParameterError(f"mode = {mode!r}: allowed values are {', '.join(MODES)}")
        kind = ControllerKind(gains_file.controller if gains_file is not None else "apc")
        carrier = builtin_scenario(OWN_LOOP_SCENARIO).replace(mode=Mode(mode), controller=kind,
                                                              calibration=Calibration.NONE)
        sc = scenario_on_rig(carrier, base, gains_file, move=True)  # as controller_from_files builds it
    else:
        sc = _scenario(scenario, base, gains_file).replace(calibration=Calibration.NONE)
    if sc.controller is not ControllerKind.APC:
        if sc.mode is not Mode.POSITION:
            raise ParameterError(f"mode = {sc.mode.value!r}: the {sc.controller.value} controller controls position "
                                 "only")
        if cal is not None:
            raise ParameterError(f"calibration: the {sc.controller.value} controller uses no deadband calibration "
                                 "(the paper's controller does)")
    check_scenario(sc, base)
    assert cal is None or isinstance(cal, DeadbandCalibration)
    build_controller(sc, build_rig(sc, base), cal)  # a calibration that does not fit fails here, before the build
    reference = None
    if scenario is not None:  # the scenario as assembled above, on the base rig (nothing moved again)
        reference = instantiate(prepare(sc, calibration=cal, rig=base, rig_defaults=False)).arrays.ref
    period = build_rig(sc, base).control_period
    with tempfile.TemporaryDirectory(prefix="pneuservo_bundle_") as tmp:
        files = write_bundle(Path(tmp), "controller", sc, base, cal, reference)
        return build_fmu("controller", "pneuservo.fmi.controller_slave", "ControllerSlave", CONTROLLER_MODEL, files,
                         out, CONTROLLER_UNITS, period, sc.duration if reference is not None else None, overwrite)


def export_rig(out: str | os.PathLike, rig: Any = None, scenario: Any = "position_adaptive", gains: Any = None,
               overwrite: bool = False) -> Path:
    """Write the rig FMU: pneuservo's simulated ``rig`` as ``scenario``'s run has it.

    Parameters
    ----------
    out : path
        The FMU file (``rig.fmu``).
    rig : path or RigParams, optional
        The rig (None: the paper's rig).
    scenario : str, path or Scenario
        The run whose plant the FMU is: its initial state (at rest at the reference's start,
        chambers pressurised as a run starts them), sensor-noise seed, loads and disturbances
        (a catalogue scenario is moved to the rig as ``simulate --rig`` moves it).
    gains : path or GainsFile, optional
        The gains file of the controller the loop is closed with: a run starts the plant at that
        controller's operating point (its minimum chamber force ``f0``), so the FMU does too.
    overwrite : bool
        Replace an existing file.
    """
    from ..sim.instance import instantiate
    from ..sim.plan import prepare
    from ..sim.run import build_rig, check_scenario
    from ..sim.scenario import Calibration
    from .build import build_fmu, import_pythonfmu
    from .bundle import write_bundle
    from .rig_slave import RIG_UNITS

    import_pythonfmu()
    out = _fmu_path(out, overwrite)
    base, gains_file, _ = _load(rig, gains, None)
    sc = _scenario(scenario, base, gains_file).replace(calibration=Calibration.NONE)
    check_scenario(sc, base)
    instantiate(prepare(sc, rig=base, rig_defaults=False))  # what the FMU builds at instantiation: fails here first
    period = build_rig(sc, base).control_period
    with tempfile.TemporaryDirectory(prefix="pneuservo_bundle_") as tmp:
        files = write_bundle(Path(tmp), "rig", sc, base)
        return build_fmu("rig", "pneuservo.fmi.rig_slave", "RigSlave", RIG_MODEL, files, out, RIG_UNITS, period,
                         sc.duration, overwrite)
