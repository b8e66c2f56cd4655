"""``pneuservo fmu export controller|rig``: the controller and the simulated rig as FMI 2.0 co-simulation FMUs
(docs/fmi.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ForceOption, GainsOption, RigOption, console, user_errors

fmu_app = typer.Typer(help="FMI 2.0 co-simulation FMUs: the controller and the rig for Simulink/Modelica (docs/fmi.md).",
                      no_args_is_help=True)
export_app = typer.Typer(help="Export pneuservo's controller or simulated rig as an FMU.", no_args_is_help=True)
fmu_app.add_typer(export_app, name="export")
app.add_typer(fmu_app, name="fmu")

OutOption = Annotated[Path, typer.Option("--out", help="The FMU file to write (existing files need --force).")]
ScenarioOption = Annotated[Optional[str], typer.Option(
    "--scenario", help="Built-in scenario name or scenario TOML file: its reference table goes into the FMU "
                       "(parameter builtin_reference) and its controller settings are used (moved to --rig as "
                       "`simulate --rig` moves a catalogue scenario).")]


def _done(path: Path, what: str) -> None:
    console().print(f"wrote {path} ({what}, FMI 2.0 co-simulation; the importing machine needs Python with "
                    "pneuservo installed)")


@export_app.command("controller")
def export_controller_command(
    out: OutOption,
    rig: RigOption = None,
    gains: GainsOption = None,
    calibration: Annotated[Optional[Path], typer.Option(
        "--calibration", help="Deadband calibration file of `pneuservo calibrate` (paper's controller).")] = None,
    scenario: ScenarioOption = None,
    mode: Annotated[str, typer.Option(
        "--mode", help="position | force_chamber | force_net (without --scenario; the baselines: position).")] = "position",
    force: ForceOption = False,
) -> None:
    """The controller a run builds from --rig, --gains and --calibration, as an FMU: inputs x, p1, p2 and the
    reference, outputs u1, u2, the learned deadband and Θ, the gains as parameters; one step per control period."""
    with user_errors():
        from ..fmi.export import export_controller

        path = export_controller(out, rig=rig, gains=gains, calibration=calibration, scenario=scenario, mode=mode,
                                 overwrite=force)
    _done(path, "controller")


@export_app.command("rig")
def export_rig_command(
    out: OutOption,
    rig: RigOption = None,
    scenario: Annotated[str, typer.Option(
        "--scenario", help="The run whose plant the FMU is: initial state, sensor-noise seed, loads (built-in name or "
                           "scenario TOML file; a catalogue scenario is moved to --rig).")] = "position_adaptive",
    gains: Annotated[Optional[Path], typer.Option(
        "--gains", help="Gains file of the controller the loop is closed with: the plant starts at its operating "
                        "point, as a run does.")] = None,
    force: ForceOption = False,
) -> None:
    """pneuservo's simulated rig as an FMU: inputs u1, u2, f_ext; outputs the sensors' x, p1, p2 and the true state;
    one control period (the simulator's RK4 substeps and sensor chain) per communication step."""
    with user_errors():
        from ..fmi.export import export_rig

        path = export_rig(out, rig=rig, scenario=scenario, gains=gains, overwrite=force)
    _done(path, "simulated rig")
