"""``scenarios``, ``simulate``, ``calibrate``, ``reproduce``, ``robustness``: closed-loop runs on the simulated rig."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import (
    ForceOption,
    GainsOption,
    RigOption,
    check_calibration_read,
    load_gains_option,
    load_rig_option,
    progress,
    starting_label,
    user_errors,
    whole_number,
    write_learned_calibration,
)
from .fmu import PlantMapOption, PlantOption, check_plant_options, plant_io


def _samples(scenario, rig_base=None) -> int:
    """Control samples of a run of ``scenario`` (its rig's control period, not an assumed 1 ms)."""
    from ..sim.run import build_rig

    return int(round(scenario.duration / build_rig(scenario, rig_base).control_period))


def _final_paths(outputs, staged):
    """The paths (a list, or a dict's values) ``staged`` in ``outputs``' folder, where they are now."""
    if isinstance(staged, dict):
        return {k: outputs.final(v) for k, v in staged.items()}
    return [outputs.final(p) for p in staged]


def _check_step_loads(scenario, rig_base=None) -> None:
    """Refuse, before the run, a step load whose recovery the metrics cannot measure: in a position
    scenario with a periodic reference it needs two reference periods of data before it and must
    come before the end (the metric's range, sim/signal_metrics.py ``recovery_time``)."""
    from ..params import ParameterError
    from ..sim.run import build_rig
    from ..sim.scenario import Mode

    freq = getattr(scenario.reference, "frequency", None)
    if scenario.mode is not Mode.POSITION or not freq:
        return
    period = build_rig(scenario, rig_base).control_period
    lo, hi = 2.0 / freq, scenario.duration - period
    for i, d in enumerate(scenario.disturbances):
        if d.kind == "step_load" and not lo <= d.time < hi:
            raise ParameterError(f"disturbances.{i}.time = {d.time!r} s: allowed range is [{lo:g}, {hi:g}) s for a "
                                 f"step load of this scenario (its recovery is measured against two reference "
                                 f"periods of {1.0 / freq:g} s before it, and it must come before the end)")


@app.command("scenarios")
def scenarios() -> None:
    """List the built-in scenarios (the paper's experiment catalogue)."""
    with user_errors():
        from rich.console import Console
        from rich.table import Table

        from ..sim.scenario import builtin_scenario, builtin_scenario_names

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
    rig_file: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file to run on (partial files override the paper's rig). A catalogue scenario is moved to it: reference and loads as shares of stroke and force, the rig's starting gains and settings (docs/tuning.md).")] = None,
    gains: GainsOption = None,
    force: ForceOption = False,
    plant: PlantOption = None,
    plant_map: PlantMapOption = None,
) -> None:
    """Run one scenario; write NAME.parquet, NAME.csv, a paper-layout PNG and NAME.metrics.json (with --plant: on
    your FMU through the runtime, writing run's files)."""
    with user_errors():
        check_plant_options(plant, plant_map)
        if plant is not None:  # the scenario on the user's FMU: `run --io` with the fmu backend
            from .rt import run

            run(scenario, plant_io(out, plant, plant_map, rig_file, force), calibration=calibration, out=out,
                force=force, overrides=overrides, status=False, realtime=None, gains=gains, rod_clamped=False,
                prediction=None)
            return
        from .. import runs
        from ..files import check_folder_writable, check_writable, output_set, save_figure, write_json
        from ..sim.plan import prepare

        # the scenario, --set, the move to --rig, --gains and --calibration: assembled in one place
        plan = prepare(scenario, rig=rig_file, calibration=calibration, gains=gains, overrides=overrides or [])
        sc, rig = plan.scenario, plan.rig_base
        check_calibration_read(calibration, sc)
        _check_step_loads(sc, rig)
        out = check_folder_writable(out)
        stem = sc.name
        targets = [out / f"{stem}.parquet", out / f"{stem}.csv", out / f"{stem}.png", out / f"{stem}.metrics.json"]
        for t in targets:
            check_writable(t, force)
        learning = plan.learning.n_samples if plan.learning is not None else 0
        controllers = {sc.controller.value, "apc"} if learning else {sc.controller.value}
        with progress(plan.n_samples + learning, sc.name, controllers) as advance:
            result = runs.run(plan, progress=_plan_progress(plan, advance))
        from ..experiments.figures import plot_result
        from ..sim.metrics import scenario_metrics

        metrics = scenario_metrics(result, sc)
        with output_set(out, "simulate", force) as outputs:  # the four files whole or none
            staged = [outputs.folder / t.name for t in targets]
            result.save(staged[0], overwrite=force)
            result.to_csv(staged[1], overwrite=force)
            fig, _ = plot_result(result)
            save_figure(fig, staged[2], force)
            write_json(staged[3], metrics, overwrite=force)
        _print_metrics(metrics)
        for t in targets:
            typer.echo(f"wrote {t}")
        if rig_file is not None:
            _print_plausible_range(sc, rig, rig_file, plan.controller.calibration)


def _plan_progress(plan, advance):
    """The ``progress(n)`` of a run of ``plan`` for a bar's ``advance(label, n)``: the deadband learning's control
    samples first (a plan with a learning plan learns before it runs), then the scenario's."""
    learning = plan.learning.n_samples if plan.learning is not None else 0
    done = 0

    def step(n: int) -> None:
        nonlocal done
        advance("deadband learning" if done < learning else plan.scenario.name, n)
        done += n

    return step


def _print_plausible_range(sc, rig, rig_file, calibration) -> None:
    """With a fit's report beside the rig: the scenario's RMS over the fit's plausible rigs (docs/tuning.md)."""
    from ..sim.scenario import Mode
    from ..tuning.tune import load_plausible, plausible_range, report_beside

    beside = report_beside(rig_file)
    if sc.mode is not Mode.POSITION or not beside.is_file():
        return
    table = load_plausible(beside)
    if table is None:
        return
    r = plausible_range(sc, rig, table, calibration)
    typer.echo(f"predicted RMS error over the fit's plausible set ({len(r['labels'])} rigs, {beside}): "
               f"{r['fitted']:.3f} mm on the fitted rig, {r['low']:.3f}–{r['high']:.3f} mm over the set")


def _print_metrics(metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    unit = metrics.get("unit", "")
    scale, shown = (1e3, "mm") if unit == "m" else (1.0, unit)
    table = Table(title="metrics (steady-state window)")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in metrics.items():
        if key in ("unit", "notes") or value is None:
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
    console = Console()
    console.print(table)
    if metrics.get("notes"):
        console.print(f"[yellow]note:[/] {metrics['notes']}", markup=True, highlight=False, soft_wrap=True)


@app.command("calibrate")
def calibrate(
    out: Annotated[Path, typer.Option("--out", help="Calibration file to write (TOML).")] = Path("deadband.toml"),
    rig_file: RigOption = None,
    io: Annotated[Optional[Path], typer.Option("--io", help="Learn on a real rig (or HIL) through this I/O configuration (examples/io_*.toml) instead of the simulated rig.")] = None,
    plot: Annotated[Optional[Path], typer.Option("--plot", help="Also write the learning figure (Fig. 4 layout) here.")] = None,
    gains: Annotated[Optional[Path], typer.Option("--gains", help="Gains file from `pneuservo tune` (gains.toml, controller apc): the learning runs with its force-loop gain g_f, G_Ψ … (a rig that needs a lower g_f).")] = None,
    accept_unconverged: Annotated[bool, typer.Option("--accept-unconverged", help="Write the calibration file even if the learning did not converge (a boundary or b0 at its projection bound, a limit-cycling force error), with a warning; for experts.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing calibration file.")] = False,
    status: Annotated[Optional[bool], typer.Option("--status/--no-status", help="With --io: live one-line status while learning (default: on).")] = None,
    realtime: Annotated[Optional[bool], typer.Option("--rt/--no-rt", help="With --io: apply the real-time settings (SCHED_FIFO, mlockall, CPU pinning, timer slack, frozen GC); default: the file's.")] = None,
    plant: PlantOption = None,
    plant_map: PlantMapOption = None,
) -> None:
    """Learn the valves' deadband in force control (paper §4.1) and save it for later runs. A learning that did not converge (a boundary or b0 at its projection bound, a limit-cycling force error; docs/controller.md §9) writes its values as STEM.rejected.toml instead and exits with code 4, unless --accept-unconverged."""
    with user_errors():
        if out.suffix.lower() != ".toml":  # the runs' --calibration reads TOML; a STEM.rejected.toml goes beside it
            from ..params import ParameterError

            raise ParameterError(f"--out {out}: the calibration is a TOML file (name it *.toml)")
        from ..files import check_folder_writable

        check_folder_writable(out.parent)  # before the learning, not when its file is written
        check_plant_options(plant, plant_map, io)
        if plant is not None:  # learn on the user's FMU: --io with the fmu backend (its rig is --rig)
            if plot is not None:
                from ..params import ParameterError

                raise ParameterError("--plot is for the simulated rig; --plant learns through the runtime")
            io, rig_file = plant_io(out.parent, plant, plant_map, rig_file, force), None
        if io is not None:
            from ..params import ParameterError

            if rig_file is not None or plot is not None:
                raise ParameterError("--io learns on the rig the I/O file names: --rig and --plot are for the simulated rig")
            from .rt import _calibrate_on_io

            _calibrate_on_io(io, out, force, gains, accept_unconverged, status is not False, realtime)
            return
        for flag, value in (("--status/--no-status", status), ("--rt/--no-rt", realtime)):
            if value is not None:
                from ..params import ParameterError

                raise ParameterError(f"{flag}: only with --io (the runtime on a rig); the simulated learning has neither")
        from .. import runs
        from ..files import check_writable
        from ..params import ParameterError
        from ..rt.calibration_files import calibration_targets
        from ..sim.learning import learning_problems, learning_with_gains
        from ..sim.plan import prepare_learning
        from ..sim.rig_defaults import calibration_scenario

        rig = load_rig_option(rig_file)
        # the paper's programme, its forces scaled to the rig (docs/tuning.md), with the gains file's gains
        sc = learning_with_gains(calibration_scenario(rig), load_gains_option(gains))
        plan = prepare_learning(rig, sc)  # on the rig, its rod blocked horizontally without payload (paper §4.1)
        for target in calibration_targets(out, accept_unconverged):
            check_writable(target, force)
        if plot is not None:
            if plot.suffix.lower() != ".png":  # and so never the calibration file itself (--out is *.toml)
                raise ParameterError(f"--plot {plot}: the figure is a PNG file (name it *.png)")
            check_writable(plot, force)
            check_folder_writable(plot.parent, "--plot")  # before the learning, not when the figure is saved
        with progress(plan.n_samples, "deadband learning", {"apc"}) as advance:
            result = runs.run(plan, progress=lambda n: advance("deadband learning", n))
        cal = result.final.calibration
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
        if plot is not None:  # also for a calibration that did not converge: the figure shows how it ran away
            from ..experiments.figures import plot_deadband_learning
            from ..files import save_figure
            from ..sim import signal_metrics as mt

            pt, prms, _ = mt.per_period_rms(result.t, result["f1_err"], sc.reference.segments())
            fig, _ = plot_deadband_learning(result, pt, prms)
            save_figure(fig, plot, force)
            typer.echo(f"wrote {plot}")
        write_learned_calibration(cal, learning_problems(cal, result, sc), out, force, accept_unconverged)


@app.command("reproduce")
def reproduce(
    out: Annotated[Path, typer.Option("--out", help="Output folder for figures, report.md and metrics.json.")] = Path("out/reproduce"),
    only: Annotated[Optional[list[str]], typer.Option("--only", help="Run only these catalogue experiments (repeatable); the calibration always runs.")] = None,
    baselines: Annotated[bool, typer.Option("--baselines/--no-baselines", help="Also run the position experiments with the baseline controllers.")] = True,
    seeds: Annotated[int, typer.Option("--seeds", help="Noise seeds every claim is judged over (1–100; seed k = each scenario's seed + k, the first the shipped one).")] = 10,
    readme: Annotated[Optional[Path], typer.Option("--readme", help="Also replace the <!-- reproduce:NAME:begin/end --> blocks of this Markdown file (the README's claims and position tables) with this run's.")] = None,
    gains: GainsOption = None,
    force: ForceOption = False,
) -> None:
    """Reproduce the paper's experiments: calibrate, run, compare with baselines, report (claims over noise seeds)."""
    with user_errors():
        from ..experiments.report import README_BLOCKS, README_TAG
        from ..experiments.reproduce import CALIBRATION, check_seeds, plan_runs
        from ..experiments.reproduce import reproduce as run_all
        from ..files import check_folder_writable, check_marked_blocks
        from ..sim.scenario import builtin_scenario

        seeds = check_seeds(seeds)
        gains_file = load_gains_option(gains)
        out = check_folder_writable(out)
        plan = plan_runs(only, baselines)
        if readme is not None:  # refuse before the run, not after
            check_marked_blocks(readme, README_TAG, README_BLOCKS)
        total = seeds * (_samples(builtin_scenario(CALIBRATION)) + sum(_samples(builtin_scenario(name)) for name, _ in plan))
        with progress(total, "reproduce") as advance:
            rep = run_all(out, only=only, baselines=baselines, overwrite=force, progress=advance, gains=gains_file,
                          seeds=seeds)
        from rich.console import Console
        from rich.table import Table

        from ..experiments.reproduce import threshold_text

        table = Table(title=f"claims of the paper, measured over {seeds} noise seed{'s' if seeds > 1 else ''} "
                            f"({sum(c.passed for c in rep.claims)}/{len(rep.claims)} pass)")
        for col in ("claim", "figure", "median [min – max]", "threshold", "holds on", "result"):
            table.add_column(col, overflow="fold")
        for c in rep.claims:
            value = f"{c.value:.3g} [{c.minimum:.3g} – {c.maximum:.3g}]" if seeds > 1 else f"{c.value:.3g}"
            table.add_row(c.text, c.figure, value, threshold_text(c), f"{sum(c.holds)}/{len(c.holds)}",
                          "[green]pass[/]" if c.passed else "[bold red]FAIL[/]")
        Console().print(table)
        typer.echo(f"wrote {len(rep.files)} files to {out} (report: {out / 'report.md'})")
        if readme is not None:
            from ..experiments.report import render_readme_blocks
            from ..files import write_marked_blocks

            # only the marked blocks change (checked again: the file may have been edited during the run)
            write_marked_blocks(readme, README_TAG, render_readme_blocks(rep))
            typer.echo(f"updated the reproduce blocks of {readme}")


class Backend(str, Enum):
    """Where batch runs go (:data:`pneuservo.sim.batch.BACKENDS`)."""

    LOCAL = "local"
    DASK = "dask"


#: most rigs one robustness study samples (each is six closed-loop runs)
MAX_RIGS = 100_000


@app.command("robustness")
def robustness(
    n: Annotated[int, typer.Option("--n", "-n", help=f"Number of sampled rigs (1–{MAX_RIGS}).")] = 500,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the rig sampler (≥ 0; noise seeds derive from it).")] = 0,
    out: Annotated[Path, typer.Option("--out", help="Output folder (runs/summary CSV, JSON, Markdown, box plot PNG).")] = Path("out/robustness"),
    workers: Annotated[Optional[int], typer.Option("--workers", help="Local worker processes (default: all CPUs).")] = None,
    backend: Annotated[Backend, typer.Option("--backend", help="local (process pool) or dask (needs --scheduler).")] = Backend.LOCAL,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786.")] = None,
    gains: GainsOption = None,
    force: ForceOption = False,
) -> None:
    """Monte Carlo study: the paper's controller vs the baselines on sampled rigs (valves, supply, mass, friction, load)."""
    with user_errors():
        from ..experiments.robustness import OUTPUT_FILES, robustness_study
        from ..files import check_folder_writable, check_writable
        from ..params import ParameterError

        n = whole_number("--n", n, 1, MAX_RIGS)
        seed = whole_number("--seed", seed, 0)
        if workers is not None:
            workers = whole_number("--workers", workers, 1, 1024)
        if backend is Backend.LOCAL and scheduler:
            raise ParameterError("--scheduler is for --backend dask")
        if backend is Backend.DASK and not scheduler:
            raise ParameterError("--backend dask needs --scheduler ADDRESS (a running Dask scheduler)")
        gains_file = load_gains_option(gains)
        out = check_folder_writable(out)
        for name in OUTPUT_FILES:
            check_writable(out / name, force)
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        # auto_refresh off: no refresh thread, so the local pool can fork its workers (they
        # inherit the compiled kernels instead of loading them again)
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      auto_refresh=False) as bar:
            task = bar.add_task(starting_label("robustness runs", batch=True), total=None)
            bar.refresh()

            def advance(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total, description="robustness runs")
                bar.refresh()

            study = robustness_study(n, seed, workers=workers, backend=backend.value, scheduler=scheduler,
                                     progress=advance, gains=gains_file)
        from ..files import output_set

        with output_set(out, "robustness", force) as outputs:
            staged = study.save(outputs.folder, overwrite=force)
        paths = _final_paths(outputs, staged)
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
