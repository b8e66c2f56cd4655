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

    def fail(message: str) -> None:
        from rich.console import Console
        from rich.markup import escape

        Console(stderr=True, highlight=False).print(f"[bold red]error:[/] {escape(message)}", markup=True, soft_wrap=True)
        raise typer.Exit(EXIT_USER_ERROR) from None

    try:
        yield
    except (ParameterError, OutputExistsError) as exc:
        fail(str(exc))
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        fail(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc))


def _load(file: Optional[Path]):
    from .plant.rig_params import default_rig, load_rig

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
        from .plant.rig_params import RK4_REAL_AXIS_LIMIT

        for mode, lam_h in rig.stiffness_estimates().items():
            derived.add_row(f"|λ|·h {mode} (RK4 < {RK4_REAL_AXIS_LIMIT:g})", f"{lam_h:.3g}", "-")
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
        from .sim.open_loop import run_open_loop

        result, paths = run_open_loop(_load(rig_file), u1, u2, duration, out, overwrite=force, seed=seed)
        typer.echo(
            f"{len(result.t) - 1} samples; final x = {result['x'][-1] * 1e3:.2f} mm, "
            f"p1 = {result['p1'][-1] / 1e3:.1f} kPa, p2 = {result['p2'][-1] / 1e3:.1f} kPa"
        )
        sat_x, sat_p = result.metadata["saturated_position"], result.metadata["saturated_pressure"]
        if sat_x or sat_p:
            typer.echo(f"ADC saturated: position {sat_x}, pressure {sat_p} samples")
        for p in paths:
            typer.echo(f"wrote {p}")


# --------------------------------------------------------------------------- experiments


@contextlib.contextmanager
def _progress(total: int, label: str) -> Iterator:
    """A Rich progress bar over control samples; yields ``advance(label, n)``."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), transient=False) as bar:
        task = bar.add_task(label, total=total)

        def advance(what: str, n: int) -> None:
            bar.update(task, advance=n, description=what)

        yield advance


def _sim_seconds_to_samples(seconds: float) -> int:
    return int(round(seconds / 1e-3))


@app.command("scenarios")
def scenarios() -> None:
    """List the built-in scenarios (the paper's experiment catalogue)."""
    with _user_errors():
        from rich.console import Console
        from rich.table import Table

        from .sim.scenario import builtin_scenario, builtin_scenario_names

        table = Table(title="built-in scenarios (pneuservo simulate NAME)")
        table.add_column("name", no_wrap=True, style="cyan")
        for col in ("figure", "mode", "duration [s]"):
            table.add_column(col, no_wrap=True)
        table.add_column("description", overflow="fold", ratio=1)
        for name in builtin_scenario_names():
            sc = builtin_scenario(name)
            table.add_row(name, sc.paper_figure, sc.mode.value, f"{sc.duration:g}", sc.description)
        Console().print(table)


@app.command("simulate")
def simulate(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name (see `pneuservo scenarios`) or a scenario TOML file.")],
    overrides: Annotated[Optional[list[str]], typer.Option("--set", help="Override a scenario field: key=value (dotted keys, TOML values), repeatable.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/simulate"),
    calibration: Annotated[Optional[Path], typer.Option("--calibration", help="Deadband calibration file from `pneuservo calibrate` (paper's controller).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace existing output files.")] = False,
) -> None:
    """Run one scenario; write result.parquet, result.csv, a paper-layout PNG and metrics.json."""
    with _user_errors():

        from .sim.run import run_scenario
        from .sim.scenario import apply_overrides, resolve_scenario

        sc = apply_overrides(resolve_scenario(scenario), overrides or [])
        cal = None
        if calibration is not None:
            from .control.calibration import load_calibration

            cal = load_calibration(calibration)
        stem = sc.name
        targets = [out / f"{stem}.parquet", out / f"{stem}.csv", out / f"{stem}.png", out / f"{stem}.metrics.json"]
        if not force:
            from .files import check_writable

            for t in targets:
                check_writable(t)
        extra = 0
        if cal is None and sc.calibration.value == "learn" and sc.controller.value == "apc":
            from .sim.scenario import builtin_scenario

            extra = _sim_seconds_to_samples(builtin_scenario("deadband_learning").duration)
        with _progress(_sim_seconds_to_samples(sc.duration) + extra, sc.name) as advance:
            result = run_scenario(sc, calibration=cal, progress=lambda n: advance(sc.name, n))
        from .experiments.figures import plot_result
        from .sim.metrics import scenario_metrics
        from .files import save_figure, write_json

        # the run is saved before it is measured: a metric that cannot be computed (too
        # short a window, say) must not throw the run away
        result.save(targets[0], overwrite=force)
        result.to_csv(targets[1], overwrite=force)
        fig, _ = plot_result(result)
        save_figure(fig, targets[2], force)
        for t in targets[:3]:
            typer.echo(f"wrote {t}")
        metrics = scenario_metrics(result, sc)
        write_json(targets[3], metrics, overwrite=force)
        _print_metrics(metrics)
        typer.echo(f"wrote {targets[3]}")


def _print_metrics(metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    unit = metrics.get("unit", "")
    scale, shown = (1e3, "mm") if unit == "m" else (1.0, unit)
    table = Table(title="metrics (steady-state window)")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in metrics.items():
        if key == "unit" or value is None:
            continue
        if isinstance(value, bool):
            text = "yes" if value else "no"
        elif key in ("rms_error", "max_error", "pre_load_rms", "rms_before_impacts", "rms_after_impacts"):
            text = f"{value * scale:.3f} {shown}"
        elif isinstance(value, float):
            text = f"{value:.4g}"
        else:
            text = str(value)
        table.add_row(key, text)
    Console().print(table)


@app.command("calibrate")
def calibrate(
    out: Annotated[Path, typer.Option("--out", help="Calibration file to write (TOML).")] = Path("deadband.toml"),
    rig_file: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file to calibrate (default: the paper's rig).")] = None,
    plot: Annotated[Optional[Path], typer.Option("--plot", help="Also write the learning figure (Fig. 4 layout) here.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing calibration file.")] = False,
) -> None:
    """Learn the valves' deadband in force control (paper §4.1) and save it for later runs."""
    with _user_errors():
        from .control.calibration import save_calibration
        from .files import check_writable
        from .sim.run import learn_deadband
        from .sim.scenario import builtin_scenario

        check_writable(out, force)
        if plot is not None:
            check_writable(plot, force)
        rig = _load(rig_file)
        sc = builtin_scenario("deadband_learning")
        with _progress(_sim_seconds_to_samples(sc.duration), "deadband learning") as advance:
            cal, result = learn_deadband(rig_base=rig, progress=lambda n: advance("deadband learning", n))
        save_calibration(cal, out, overwrite=force)
        from rich.console import Console
        from rich.table import Table

        n = cal.spline_power
        table = Table(title=f"learned deadband (spline power {n}); the model's zero-flow point is {(n - 1) / n:.2f}·d")
        for col in ("valve", "d_n [V]", "d_p [V]", "b0 [V]", "true overlap n/p [V] (simulated rig)"):
            table.add_column(col)
        for name, v, valve in (("base", cal.valve1, rig.valve_base), ("rod", cal.valve2, rig.valve_rod)):
            table.add_row(name, f"{v.d_n:.3f}", f"{v.d_p:.3f}", f"{v.b0:+.3f}",
                          f"{valve.overlap_negative:.3f} / {valve.overlap_positive:.3f}")
        Console().print(table)
        typer.echo(f"wrote {out}")
        if plot is not None:
            from .experiments.figures import plot_deadband_learning
            from .files import save_figure
            from .sim import signal_metrics as mt

            pt, prms, _ = mt.per_period_rms(result.t, result["f1_err"], sc.reference.segments())
            fig, _ = plot_deadband_learning(result, pt, prms)
            save_figure(fig, plot, force)
            typer.echo(f"wrote {plot}")


@app.command("reproduce")
def reproduce(
    out: Annotated[Path, typer.Option("--out", help="Output folder for figures, report.md and metrics.json.")] = Path("out/reproduce"),
    only: Annotated[Optional[list[str]], typer.Option("--only", help="Run only these catalogue experiments (repeatable); the calibration always runs.")] = None,
    baselines: Annotated[bool, typer.Option("--baselines/--no-baselines", help="Also run the position experiments with the baseline controllers.")] = True,
    force: Annotated[bool, typer.Option("--force", help="Replace existing output files.")] = False,
) -> None:
    """Reproduce the paper's experiments: calibrate, run, compare with baselines, report."""
    with _user_errors():
        from .experiments.reproduce import CALIBRATION, plan_runs, reproduce as run_all
        from .sim.scenario import builtin_scenario

        plan = plan_runs(only, baselines)
        total = _sim_seconds_to_samples(builtin_scenario(CALIBRATION).duration)
        for name, label in plan:
            sc = builtin_scenario(name)
            total += _sim_seconds_to_samples(sc.duration)
        with _progress(total, "reproduce") as advance:
            rep = run_all(out, only=only, baselines=baselines, overwrite=force, progress=advance)
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"claims of the paper, measured ({sum(c.passed for c in rep.claims)}/{len(rep.claims)} pass)")
        for col in ("claim", "figure", "value", "threshold", "result"):
            table.add_column(col, overflow="fold")
        for c in rep.claims:
            table.add_row(c.text, c.figure, f"{c.value:.3g}", f"{c.threshold:.3g}",
                          "[green]pass[/]" if c.passed else "[bold red]FAIL[/]")
        Console().print(table)
        typer.echo(f"wrote {len(rep.files)} files to {out} (report: {out / 'report.md'})")


@app.command("bench")
def bench(
    out: Annotated[Path, typer.Option("--out", help="JSON file for the measurements.")] = Path("out/bench.json"),
    quick: Annotated[bool, typer.Option("--quick", help="Tiny sizes: a smoke run in seconds (no cold start); not figures to quote.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing JSON file.")] = False,
) -> None:
    """Measure speed, start-up time and memory against the project's targets (table + JSON)."""
    with _user_errors():
        from rich.console import Console

        from .bench import run_benchmarks
        from .files import check_writable

        check_writable(out, force)
        console = Console(width=max(Console().width, 120))
        # plain progress lines, no spinner: a spinner's refresh thread would make the batch
        # benchmark spawn (not fork) its workers and time their start-up instead
        report = run_benchmarks(quick=quick, progress=lambda name: console.print(f"[dim]… {name}[/]"))
        console.print(report.table())
        typer.echo(f"wrote {report.save_json(out, overwrite=force)}")


@app.command("robustness")
def robustness(
    n: Annotated[int, typer.Option("--n", help="Number of sampled rigs.", min=1)] = 500,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the rig sampler (noise seeds derive from it).", min=0)] = 0,
    out: Annotated[Path, typer.Option("--out", help="Output folder (runs/summary CSV, JSON, Markdown, box plot PNG).")] = Path("out/robustness"),
    workers: Annotated[Optional[int], typer.Option("--workers", help="Local worker processes (default: all CPUs).", min=1)] = None,
    backend: Annotated[str, typer.Option("--backend", help="local (process pool) or dask (needs --scheduler).")] = "local",
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace existing output files.")] = False,
) -> None:
    """Monte Carlo study: the paper's controller vs the baselines on sampled rigs (valves, supply, mass, friction, load)."""
    with _user_errors():
        from .experiments.robustness import OUTPUT_FILES, robustness_study
        from .files import check_writable
        from .params import ParameterError

        if backend not in ("local", "dask"):
            raise ParameterError(f"--backend {backend!r}: allowed values are local, dask")
        if backend == "local" and scheduler:
            raise ParameterError("--scheduler is for --backend dask")
        if backend == "dask" and not scheduler:
            raise ParameterError("--backend dask needs --scheduler ADDRESS (a running Dask scheduler)")
        for name in OUTPUT_FILES:
            check_writable(out / name, force)
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        # auto_refresh off: no refresh thread, so the local pool can fork its workers (they
        # inherit the compiled kernels instead of loading them again)
        with Progress(TextColumn("[bold]robustness runs"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      auto_refresh=False) as bar:
            task = bar.add_task("runs", total=None)

            def advance(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)
                bar.refresh()

            study = robustness_study(n, seed, workers=workers, backend=backend, scheduler=scheduler, progress=advance)
        paths = study.save(out, overwrite=force)
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"RMS position error over {n} sampled rigs (mm), {study.wall_time:.0f} s wall")
        for col in ("controller", "median", "p25–p75", "p90", "max", "best on rig", "learning at bound"):
            table.add_column(col, justify="left" if col == "controller" else "right")
        for s in study.summary():
            table.add_row(s["controller"], f"{s['median_mm']:.3f}", f"{s['p25_mm']:.3f}–{s['p75_mm']:.3f}",
                          f"{s['p90_mm']:.3f}", f"{s['max_mm']:.3f}", f"{100 * s['best_on_rig_fraction']:.0f} %",
                          str(s["calibration_at_bound"]))
        Console().print(table)
        for p in paths:
            typer.echo(f"wrote {p}")


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
