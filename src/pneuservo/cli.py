"""The ``pneuservo`` command: a thin Typer app, one library call per command.

Heavy modules (NumPy, Numba kernels, Matplotlib) are imported inside the commands so
that ``pneuservo --help`` and ``--version`` start fast. User errors (bad parameters, bad
TOML, an existing output file) print one red line and exit with code 2.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import __version__

app = typer.Typer(
    name="pneuservo",
    help="Adaptive control of pneumatic servo actuators: rig physics, controller, experiments.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
rig_app = typer.Typer(help="Rig parameters (the simulated hardware).", no_args_is_help=True)
app.add_typer(rig_app, name="rig")

#: Exit code of a user error (bad input), as opposed to 1 for a failure.
EXIT_USER_ERROR = 2


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"pneuservo {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version_callback, is_eager=True, help="Show the version and exit.")
    ] = False,
) -> None:
    """Adaptive control of pneumatic servo actuators."""


@contextlib.contextmanager
def _user_errors() -> Iterator[None]:
    """Turn the user's mistakes into one red line and exit code 2 (no traceback)."""
    from .files import OutputExistsError
    from .params import ParameterError

    try:
        yield
    except (ParameterError, OutputExistsError) as exc:
        from rich.console import Console

        Console(stderr=True, highlight=False).print(f"[bold red]error:[/] {exc}", markup=True, soft_wrap=True)
        raise typer.Exit(EXIT_USER_ERROR) from None


def _load(file: Optional[Path]):
    from .plant.rig import default_rig, load_rig

    return default_rig() if file is None else load_rig(file)


RigFile = Annotated[
    Optional[Path],
    typer.Argument(help="Rig TOML file (partial files override the default rig). Default: the paper's rig."),
]


@rig_app.command("show")
def rig_show(file: RigFile = None) -> None:
    """Print the rig parameters with units and allowed ranges."""
    with _user_errors():
        from rich.console import Console
        from rich.table import Table

        from .params import describe

        rig = _load(file)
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
            derived.add_row(f"|λ|·h {mode} (RK4 < 2.78)", f"{lam_h:.3g}", "-")
        console = Console()
        console.print(table)
        console.print(derived)


@app.command("openloop")
def openloop(
    u1: Annotated[float, typer.Option("--u1", help="Valve 1 (base) command, V (0–10, 5 = centre).", min=0.0, max=10.0)] = 7.0,
    u2: Annotated[float, typer.Option("--u2", help="Valve 2 (rod) command, V (0–10, 5 = centre).", min=0.0, max=10.0)] = 3.0,
    duration: Annotated[float, typer.Option("--duration", help="Run length, s.", min=0.0)] = 0.3,
    out: Annotated[Path, typer.Option("--out", help="Output folder for openloop.csv and openloop.png.")] = Path("out/openloop"),
    rig_file: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file (default: the paper's rig).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed.")] = 0,
    force: Annotated[bool, typer.Option("--force", help="Replace existing output files.")] = False,
) -> None:
    """Step both valve commands from centre and record position, pressures and spools."""
    with _user_errors():
        from .plant.rig import run_open_loop

        result, paths = run_open_loop(_load(rig_file), u1, u2, duration, out, overwrite=force, seed=seed)
        from .plant.rig import S

        x_end = result.state[-1, S.X]
        typer.echo(
            f"{len(result.time) - 1} samples; final x = {x_end * 1e3:.2f} mm, "
            f"p1 = {result.state[-1, S.P1] / 1e3:.1f} kPa, p2 = {result.state[-1, S.P2] / 1e3:.1f} kPa"
        )
        if result.saturated_position or result.saturated_pressure:
            typer.echo(f"ADC saturated: position {result.saturated_position}, pressure {result.saturated_pressure} samples")
        for p in paths:
            typer.echo(f"wrote {p}")


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
