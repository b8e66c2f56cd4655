"""``pneuservo rig show`` and ``pneuservo openloop``: the simulated rig on its own."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app, rig_app
from ._common import ForceOption, RigOption, load_rig_option, number, user_errors, whole_number

#: longest open-loop run, s (as a scenario's duration)
MAX_DURATION = 36000.0

#: the files ``pneuservo openloop`` writes into its folder: the result (Parquet, CSV) and its figure
OPEN_LOOP_FILES = ("openloop.parquet", "openloop.csv", "openloop.png")

RigFile = Annotated[
    Optional[Path],
    typer.Argument(help="Rig TOML file (partial files override the default rig). Default: the paper's rig."),
]


@rig_app.command("show")
def rig_show(file: RigFile = None) -> None:
    """Print the rig parameters with units and allowed ranges."""
    with user_errors():
        from rich.console import Console
        from rich.table import Table

        from ..params import describe
        from ..plant.rig_params import RK4_REAL_AXIS_LIMIT

        rig = load_rig_option(file)
        table = Table(title=f"rig: {file if file else 'default (paper hardware)'}", show_lines=False)
        for col, style in (("parameter", "cyan"), ("value", "bold"), ("unit", ""), ("range", "dim")):
            table.add_column(col, style=style, no_wrap=True)
        table.add_column("description", overflow="fold", ratio=1)
        for name, value, unit, rng, doc in describe(rig):
            table.add_row(name, f"{value:.6g}" if isinstance(value, float) else str(value), unit, rng, doc)
        derived = Table(title="derived")
        for col in ("quantity", "value", "unit"):
            derived.add_column(col)
        c = rig.cylinder
        derived.add_row("piston area a1", f"{c.area_base:.6g}", "m²")
        derived.add_row("annular area a2", f"{c.area_rod:.6g}", "m²")
        derived.add_row("plant substep h", f"{rig.substep:.3g}", "s")
        for mode, lam_h in rig.stiffness_estimates().items():
            derived.add_row(f"|λ|·h {mode} (RK4 < {RK4_REAL_AXIS_LIMIT:g})", f"{lam_h:.3g}", "-")
        console = Console()
        console.print(table)
        console.print(derived)


@app.command("openloop")
def openloop(
    u1: Annotated[float, typer.Option("--u1", help="Valve 1 (base) command, V (0–10, 5 = centre).")] = 7.0,
    u2: Annotated[float, typer.Option("--u2", help="Valve 2 (rod) command, V (0–10, 5 = centre).")] = 3.0,
    duration: Annotated[float, typer.Option("--duration", help=f"Run length, s (up to {MAX_DURATION:g}).")] = 0.3,
    out: Annotated[Path, typer.Option("--out", help="Output folder for openloop.parquet, .csv and .png.")] = Path("out/openloop"),
    rig_file: RigOption = None,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed (≥ 0).")] = 0,
    force: ForceOption = False,
) -> None:
    """Step both valve commands from centre and record position, pressures and spools."""
    with user_errors():
        from .. import runs
        from ..files import check_folder_writable, check_writable, output_set, save_figure
        from ..sim.guards import check_run_memory
        from ..sim.open_loop import OPEN_LOOP_BYTES_PER_SAMPLE, OPEN_LOOP_GROUPS
        from ..sim.plan import prepare_open_loop

        u1 = number("--u1", u1, 0.0, 10.0, "V")
        u2 = number("--u2", u2, 0.0, 10.0, "V")
        duration = number("--duration", duration, 0.0, MAX_DURATION, "s", lo_open=True)
        seed = whole_number("--seed", seed, 0)
        rig = load_rig_option(rig_file)
        if duration < rig.control_period:  # it would run one whole period: not rounded up behind the user's back
            from ..params import ParameterError

            raise ParameterError(f"--duration {duration:g} s: at least one control period ({rig.control_period:g} s "
                                 "of the rig)")
        out = check_folder_writable(out)
        for name in OPEN_LOOP_FILES:  # before the run: the set is written into a partial folder
            check_writable(out / name, force)
        # before the plan holds one command per sample: a run too long for the memory is refused in one line
        check_run_memory(max(int(round(duration / rig.control_period)), 1), f"openloop --duration {duration:g} s",
                         bytes_per_sample=OPEN_LOOP_BYTES_PER_SAMPLE)
        result = runs.run(prepare_open_loop(rig, u1, u2, seed, duration=duration))
        with output_set(out, "openloop", force) as outputs:  # the three files whole or none
            staged = [outputs.folder / name for name in OPEN_LOOP_FILES]
            result.save(staged[0], overwrite=force)
            result.to_csv(staged[1], overwrite=force)
            fig, _ = result.plot(OPEN_LOOP_GROUPS)
            save_figure(fig, staged[2], force, dpi=120)
        paths = [outputs.final(p) for p in staged]
        typer.echo(
            f"{len(result.t) - 1} samples; final x = {result['x'][-1] * 1e3:.2f} mm, "
            f"p1 = {result['p1'][-1] / 1e3:.1f} kPa, p2 = {result['p2'][-1] / 1e3:.1f} kPa"
        )
        sat_x, sat_p = result.metadata["saturated_position"], result.metadata["saturated_pressure"]
        if sat_x or sat_p:
            typer.echo(f"ADC saturated: position {sat_x}, pressure {sat_p} samples")
        for p in paths:
            typer.echo(f"wrote {p}")
