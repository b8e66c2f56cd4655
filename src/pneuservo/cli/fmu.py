"""``pneuservo fmu export controller|rig``: the controller and the simulated rig as FMI 2.0 co-simulation FMUs
(docs/fmi.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ForceOption, GainsOption, RigOption, console, record_written, user_errors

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


# ------------------------------------------------------------------ --plant FMU --plant-map MAP (simulate, tune)
PlantOption = Annotated[Optional[Path], typer.Option(
    "--plant", help="Your plant as an FMI 2.0 co-simulation FMU, run through the runtime's fmu backend (a shorthand "
                    "for --io with backend = 'fmu'; OUT/plant_io.toml records it; docs/fmi.md).")]
PlantMapOption = Annotated[Optional[Path], typer.Option(
    "--plant-map", help="With --plant: the TOML map of the FMU's variables to x, p1, p2, u1, u2 (f_ext, clamp) and "
                        "their units (default: the FMU's variables carry those names, in SI units).")]
#: the [io] file --plant writes in the output folder
PLANT_IO_FILE = "plant_io.toml"


def plant_io(out: Path, plant: Path, plant_map: Optional[Path], rig: Optional[Path], force: bool) -> Path:
    """``OUT/plant_io.toml``: the ``[io]`` table of the ``fmu`` backend for ``--plant`` (and ``--plant-map``,
    ``--rig``), checked like any io file; an existing different file there needs ``--force``."""
    import tomli_w

    from ..files import check_folder_writable, write_text
    from ..rt.backends.fmu import check_fmu, load_fmu_map
    from ..rt.config import load_io_config

    check_fmu(plant, "--plant")
    if plant_map is not None:
        load_fmu_map(plant_map)
    table: dict = {"backend": "fmu", "fmu": {"path": str(Path(plant).resolve())}}
    if plant_map is not None:
        table["fmu"]["map"] = str(Path(plant_map).resolve())
    if rig is not None:
        table["rig"] = str(Path(rig).resolve())
    text = "# written by --plant: the fmu backend of the runtime (docs/fmi.md)\n" + tomli_w.dumps({"io": table})
    path = check_folder_writable(out) / PLANT_IO_FILE
    if not (path.is_file() and path.read_text(encoding="utf-8") == text):
        made = [q for q in path.parents if not q.exists()]  # deepest first
        existed = path.exists()
        write_text(path, text, overwrite=force)
        if not existed:  # a refusal of the command removes it again (a replaced file is not restored)
            record_written(path, made)
    load_io_config(path)
    return path


def check_plant_options(plant: Optional[Path], plant_map: Optional[Path], io: Optional[Path] = None) -> None:
    """``--plant-map`` needs ``--plant``; ``--plant`` is a shorthand for ``--io`` (not both)."""
    from ..params import ParameterError

    if plant_map is not None and plant is None:
        raise ParameterError("--plant-map: give the FMU it maps with --plant")
    if plant is not None and io is not None:
        raise ParameterError("--plant is a shorthand for --io with backend = 'fmu': give one of them")
