"""``tune``: gains for the user's rig with Optuna, on a simulated rig or on the real one (docs/tuning.md)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import (
    ForceOption,
    RigOption,
    console,
    keep_written_records,
    load_rig_option,
    number,
    starting_label,
    user_errors,
    whole_number,
)
from .fmu import PlantMapOption, PlantOption, check_plant_options, plant_io


class Controller(str, Enum):
    """Controllers a study tunes (:data:`pneuservo.tuning.space.CONTROLLERS`)."""

    APC = "apc"
    PID = "pid"
    PID_DEADBAND = "pid_deadband"
    SMC = "smc"


class Backend(str, Enum):
    """Where the batches go (:data:`pneuservo.sim.batch.BACKENDS`)."""

    LOCAL = "local"
    DASK = "dask"


class Sampler(str, Enum):
    TPE = "tpe"
    CMAES = "cmaes"


class Aggregate(str, Enum):
    MEAN = "mean"
    PERCENTILE = "percentile"


#: the largest budget one command accepts
MAX_TRIALS = 1_000_000
#: what ``pneuservo tune`` says when Optuna (or, for ``--sampler cmaes``, cmaes) is not installed
TUNE_EXTRA_MISSING = "pneuservo tune needs the tune extra: pip install 'pneuservo[tune]'"


def check_tune_extra(sampler: str = "tpe") -> None:
    """A ParameterError (one line, exit code 2) unless the packages of the ``tune`` extra that ``sampler`` needs are
    installed: Optuna, and cmaes for ``cmaes``. Looked up, not imported (Optuna takes a second to import)."""
    import importlib.util

    from ..params import ParameterError

    for name in ("optuna", "cmaes") if sampler == "cmaes" else ("optuna",):
        if importlib.util.find_spec(name) is None:
            raise ParameterError(f"{TUNE_EXTRA_MISSING} (no module {name!r})")


@app.command("tune")
def tune(
    rig_file: RigOption = None,
    io: Annotated[Optional[Path], typer.Option("--io", help="Tune on a real rig (or HIL) through this I/O configuration: each trial one bounded experiment per scenario, made safe at the first limit breach.")] = None,
    controller: Annotated[Controller, typer.Option("--controller", help="The paper's controller (apc) or a baseline.")] = Controller.APC,
    scenario: Annotated[Optional[list[str]], typer.Option("--scenario", help="Position scenario of the set (repeatable; catalogue name or TOML). Default: position_adaptive, position_sine_5hz, position_loaded, position_step_load (with --io: position_adaptive, position_sine_5hz, the scenarios a rig runs as set up).")] = None,
    weight: Annotated[Optional[list[float]], typer.Option("--weight", help="Weight of each --scenario, in order (repeatable; default 1 each).")] = None,
    as_written: Annotated[bool, typer.Option("--as-written", help="Run the scenarios' references and loads as written instead of moving them to the rig (share of stroke and force).")] = False,
    trials: Annotated[int, typer.Option("--trials", help="Budget: trials that finish, over all runs of this study (a resumed study counts its earlier ones).")] = 400,
    population: Annotated[int, typer.Option("--population", help="Trials asked and evaluated together as one batch.")] = 16,
    sampler: Annotated[Sampler, typer.Option("--sampler", help="Optuna sampler: tpe (multivariate TPE) or cmaes.")] = Sampler.TPE,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the sampler.")] = 0,
    robust: Annotated[Optional[int], typer.Option("--robust", help="Judge each trial on this many rigs in all, the rig itself first (0 or 1: the rig alone). Default: 5 when a fit's report with a plausible set lies beside the rig (RIG.report.json, or --plausible), else the rig alone.", show_default=False)] = None,
    robust_seed: Annotated[int, typer.Option("--robust-seed", help="Seed of the rig sampler of --robust.")] = 0,
    prediction_rigs: Annotated[Optional[int], typer.Option("--prediction-rigs", help="With a fit: rigs of the prediction set (prediction.json), the fitted one and fresh draws from the fit (default 17; 0 or 1: the range over the rigs tuned on).", show_default=False)] = None,
    plausible: Annotated[Optional[Path], typer.Option("--plausible", help="The fit's report (pneuservo identify) whose plausible set the rigs are drawn from (default: RIG.report.json beside --rig, when it exists).")] = None,
    no_plausible: Annotated[bool, typer.Option("--no-plausible", help="Ignore a fit's report beside the rig: the rig alone, or --robust N rigs drawn around it.")] = False,
    amplitude: Annotated[Optional[float], typer.Option("--amplitude", help="Reference amplitude (half the peak-to-peak), m, of the catalogue scenarios moved to the rig (default: the paper's share of the stroke).", show_default=False)] = None,
    offset: Annotated[Optional[float], typer.Option("--offset", help="Reference offset (mean position), m, of the catalogue scenarios moved to the rig (default: mid-stroke).", show_default=False)] = None,
    aggregate: Annotated[Aggregate, typer.Option("--aggregate", help="How the sampled rigs' costs combine: mean, or percentile.")] = Aggregate.MEAN,
    percentile: Annotated[float, typer.Option("--percentile", help="Percentile of --aggregate percentile, in (0, 100].")] = 90.0,
    param: Annotated[Optional[list[str]], typer.Option("--param", help="Search box of a gain or setting: name=lo:hi (log-uniform) or name=lo:hi:linear; replaces or adds a dimension (repeatable).")] = None,
    study: Annotated[Optional[str], typer.Option("--study", help="Study name (default: pneuservo-CONTROLLER). The same name and storage resume a study.")] = None,
    storage: Annotated[Optional[str], typer.Option("--storage", help="Journal file (default OUT/study.log) or a database URL, e.g. postgresql://user:pw@host/db, shared by several processes.")] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", help="Local worker processes (default: all CPUs).")] = None,
    backend: Annotated[Backend, typer.Option("--backend", help="Where each batch of trials runs: local (process pool) or dask (needs --scheduler).")] = Backend.LOCAL,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786.")] = None,
    calibration: Annotated[Optional[Path], typer.Option("--calibration", help="With --io: the rig's deadband calibration (pneuservo calibrate --io).")] = None,
    gains: Annotated[Optional[Path], typer.Option("--gains", help="With --io: commission these gains (gains.toml of a simulated study) on the rig, each box ×/÷ 1.5 about them; the file written is the best measured of the trials not worse than the shipped gains (measured in the same study) by more than 10 % RMS on any scenario nor chattering more, or the shipped gains.")] = None,
    setup: Annotated[Optional[list[str]], typer.Option("--setup", help="With --io: also measure scenarios on another set-up of the rig, IO.toml:SCENARIO[,SCENARIO] (e.g. the rig carrying its payload: io_loaded.toml:position_loaded; repeatable). Commission on every set-up the gains will run in.")] = None,
    rest: Annotated[float, typer.Option("--rest", help="With --io: seconds between experiments (valves at 5 V).")] = 2.0,
    compare: Annotated[bool, typer.Option("--compare/--no-compare", help="Run the shipped, starting and tuned gains once more on every scenario for the report's table.")] = True,
    out: Annotated[Path, typer.Option("--out", help="Output folder: gains.toml, history and importance PNGs, summary (Markdown, JSON), the study journal.")] = Path("out/tune"),
    force: ForceOption = False,
    plant: PlantOption = None,
    plant_map: PlantMapOption = None,
) -> None:
    """Tune a controller's gains for your rig (Optuna, batched ask/tell); write gains.toml and a report."""
    with user_errors():
        check_plant_options(plant, plant_map, io)
        plant_rig = rig_file if plant is not None else None  # named in the messages: `calibrate --plant` needs it too
        if plant is not None:  # tune on the user's FMU: --io with the fmu backend (its rig is --rig)
            io, rig_file = plant_io(out, plant, plant_map, rig_file, force), None
        check_tune_extra(sampler.value)
        from ..files import check_folder_writable, check_writable
        from ..params import ParameterError
        from ..tuning.report import OUTPUT_FILES, write_outputs
        from ..tuning.space import parse_dimension
        from ..tuning.study import StudyConfig

        if io is not None and rig_file is not None:
            raise ParameterError("--io tunes on the rig its file names; --rig is for a simulated rig (give one)")
        if io is None and (calibration is not None):
            raise ParameterError("--calibration is for --io (on a simulated rig each rig's deadband is learned first)")
        if io is None and setup:
            raise ParameterError("--setup is for --io (another set-up of the rig, measured through its own I/O file)")
        setups = tuple(_setup(text) for text in setup or ())
        if io is None and gains is not None:
            raise ParameterError("--gains is for --io (a refinement on the real rig); a simulated study starts from "
                                 "the rig's starting and the shipped gains")
        if plausible is not None and no_plausible:
            raise ParameterError("--plausible FILE and --no-plausible: give one of them")
        via = "--plant" if plant is not None else "--io"  # the option the user gave, for the messages
        if io is not None and plausible is not None:
            raise ParameterError(f"--plausible draws simulated rigs from a fit; with {via} each trial runs on the "
                                 "real rig")
        if io is not None:  # options of a simulated study that a study on the one real rig would ignore
            for name, given in (("--weight", bool(weight)), ("--aggregate", aggregate is not Aggregate.MEAN),
                                ("--percentile", percentile != 90.0), ("--robust-seed", robust_seed != 0),
                                ("--prediction-rigs", prediction_rigs is not None)):
                if given:
                    raise ParameterError(f"{name}: for a simulated study (its rigs and their costs); with {via} each "
                                         "trial is measured once on the real rig, each scenario weighing the same")
        trials = whole_number("--trials", trials, 1, MAX_TRIALS)
        population = whole_number("--population", population, 1, 1024)
        from ..tuning.study import MAX_SEED

        seed = whole_number("--seed", seed, 0, MAX_SEED)
        robust_seed = whole_number("--robust-seed", robust_seed, 0)
        if prediction_rigs is not None:
            from ..tuning.tune import MAX_ROBUST_RIGS

            prediction_rigs = whole_number("--prediction-rigs", prediction_rigs, 0, MAX_ROBUST_RIGS)
        percentile = number("--percentile", percentile, 0.0, 100.0, "", lo_open=True)
        if percentile != 90.0 and aggregate is not Aggregate.PERCENTILE and io is None:
            raise ParameterError(f"--percentile {percentile:g}: for --aggregate percentile (the rigs' costs are "
                                 f"combined by {aggregate.value})")
        if io is None and rest != 2.0:
            raise ParameterError("--rest is for --io (the pause between experiments on a real rig); a simulated "
                                 "study has none")
        if workers is not None:
            workers = whole_number("--workers", workers, 1, 1024)
        if backend is Backend.LOCAL and scheduler:
            raise ParameterError("--scheduler is for --backend dask")
        if backend is Backend.DASK and not scheduler:
            raise ParameterError("--backend dask needs --scheduler ADDRESS (a running Dask scheduler)")
        weights = None if not weight else [number("--weight", w, 0.0, 1e6, "") for w in weight]
        dims = [parse_dimension(p, controller.value) for p in (param or [])]
        names = list(scenario) if scenario else None
        twice = [n for i, n in enumerate(names or []) if n in (names or [])[:i]]
        if twice:
            raise ParameterError(f"--scenario {twice[0]}: given twice (give each scenario once; --weight sets its "
                                 "weight)")
        if weights is not None and len(weights) != len(names or []):
            raise ParameterError(f"--weight: {len(weights)} weights for {len(names or [])} --scenario options; give one "
                                 "weight per --scenario, in order")
        if weights is not None and not any(weights):
            raise ParameterError(f"--weight {' '.join(f'{w:g}' for w in weights)}: every weight is 0; at least one "
                                 "scenario needs a positive weight")
        rig = load_rig_option(rig_file) if io is None else None
        out = check_folder_writable(out)
        made_out = not out.exists()
        for name in OUTPUT_FILES:
            check_writable(out / name, force)
        if storage is not None and not storage.strip():
            raise ParameterError("--storage: an empty path (it would be read as the current folder): give a journal "
                                 "file name or a database URL")
        store = storage if storage is not None else str(out / "study.log")
        if "://" not in store and Path(store).resolve() in {(out / name).resolve() for name in OUTPUT_FILES}:
            raise ParameterError(f"--storage {store}: that is one of the files the study writes in --out "
                                 f"({', '.join(OUTPUT_FILES)}); give the journal another name (default OUT/study.log)")
        from ..tuning.study import check_journal, check_scheduler, check_storage, remove_unused_journal

        # an unreachable database or scheduler, a bad journal path or a file that is not a journal fail
        # here, before anything is written
        if storage is not None:
            check_storage(store)
        else:
            check_journal(store)
        if scheduler:
            check_scheduler(scheduler)
        new_journal = "://" not in store and not Path(store).exists()
        cfg = StudyConfig(name=study or f"pneuservo-{controller.value}", storage=store, trials=trials,
                          population=population, sampler=sampler.value, seed=seed, workers=workers,
                          backend=backend.value, scheduler=scheduler)
        try:
            result = _run(io, rig, rig_file, controller, cfg, names, weights, dims, robust, robust_seed, aggregate,
                          percentile, as_written, compare, calibration, rest, out,
                          plausible=plausible, no_plausible=no_plausible, amplitude=amplitude, offset=offset,
                          gains=gains, prediction_rigs=prediction_rigs, setups=setups,
                          given_as=None if plant is None else
                          " ".join(f"{o} {v}" for o, v in (("--plant", plant), ("--plant-map", plant_map),
                                                             ("--rig", plant_rig)) if v))
        except ParameterError:
            if new_journal:
                remove_unused_journal(store)  # a study refused before its first trial leaves no journal
            if made_out and out.is_dir() and not any(out.iterdir()):
                out.rmdir()  # a refused study (e.g. another objective's in --storage) leaves nothing behind
            raise
        from ..files import output_set

        with output_set(out, "tune", force) as outputs:  # gains.toml and its report whole or none (the journal stays)
            staged = write_outputs(result, outputs.folder, overwrite=force)
        files = [outputs.final(p) for p in staged]
        _print_table(result)
        for f in files:
            typer.echo(f"wrote {f}")
        typer.echo(f"study journal: {store}" if "://" not in store else "study stored in the database")


def _plausible_set(rig_file, plausible, no_plausible):
    """The fit's plausible table and its file: ``--plausible``, else the report beside ``--rig`` (None, None: none)."""
    from ..params import ParameterError
    from ..tuning.tune import load_plausible, report_beside

    if plausible is not None:
        table = load_plausible(plausible)
        if table is None:
            raise ParameterError(f"--plausible {plausible}: the report has no 'plausible' set (fit the rig again with "
                                 "`pneuservo identify` to write one)")
        return table, plausible
    if no_plausible or rig_file is None:
        return None, None
    beside = report_beside(rig_file)
    if not beside.is_file():
        return None, None
    table = load_plausible(beside)
    if table is None:
        typer.echo(f"{beside} has no plausible set: tuning without one (--robust N draws rigs around the rig)")
        return None, None
    return table, beside


def _setup(text: str) -> tuple[Path, tuple[str, ...]]:
    """``--setup IO.toml:SCENARIO[,SCENARIO]`` as (the I/O file, the scenarios)."""
    from ..params import ParameterError

    path, sep, names = text.rpartition(":")
    scenarios = tuple(n.strip() for n in names.split(",") if n.strip())
    if not (sep and path and scenarios):
        raise ParameterError(f"--setup {text!r}: expected IO.toml:SCENARIO[,SCENARIO] (an I/O file, a colon, the "
                             "scenarios measured on it)")
    if not Path(path).is_file():
        raise ParameterError(f"--setup {text!r}: no such I/O file {path!r}")
    return Path(path), scenarios


def _run(io, rig, rig_file, controller, cfg, names, weights, dims, robust, robust_seed, aggregate, percentile,
         as_written, compare, calibration, rest, out, plausible=None, no_plausible=False, amplitude=None, offset=None,
         gains=None, prediction_rigs=None, setups=(), given_as=None):
    """The study of ``tune`` (simulated, or on the rig of ``--io``): its TuneResult."""
    from ..params import ParameterError

    if io is not None:
        from ..control import load_calibration
        from ..tuning.commission import IO_SCENARIOS, check_rig_study, tune_on_rig

        via = given_as or f"--io {io}"  # the rig's option as the user gave it (--plant FMU [--plant-map MAP])
        if robust:
            raise ParameterError(f"--robust samples simulated rigs; with {via.split()[0]} each trial runs on the real "
                                 "rig")
        if controller is Controller.APC and calibration is None:
            raise ParameterError(f"tune {via.split()[0]}: the paper's controller needs --calibration FILE (learn it on "
                                 f"the rig first: `pneuservo calibrate {via}`, rod clamped at mid-stroke)")
        from ..rt.config import load_io_config

        load_io_config(io)  # a bad [io] table fails before anything is written
        cal = load_calibration(calibration) if calibration is not None else None
        rest = number("--rest", rest, 0.0, 600.0, "s")
        # the scenarios of every set-up, checked before anything is said or run (nothing has run yet)
        notes = check_rig_study(io, cal, controller.value, scenarios=names or IO_SCENARIOS, move=not as_written,
                                rest=rest, amplitude=amplitude, offset=offset, setups=setups)
        if notes:
            from rich.markup import escape

            for note in notes:
                console(stderr=True).print(f"[yellow]{escape(note)}[/]")
        given = model = None
        if gains is not None:
            from ..control.gains_file import load_gains
            from ..tuning.commission import model_beside

            given = load_gains(gains)
            if given.controller != controller.value:
                raise ParameterError(f"--gains {gains}: the file is for controller {given.controller!r}; give "
                                     f"--controller {given.controller} or a file for {controller.value!r}")
            model = model_beside(gains)
            measured = [*(names or IO_SCENARIOS), *(n for _, more in setups for n in more)]
            unmeasured = () if model is None else model.unmeasured(measured)
            on = "" if model is None else model.source + (f" and the {len(model.others)} other rigs of its study's "
                                                          "set" if model.others else "")
            typer.echo(f"model check: {', '.join(unmeasured)} simulated on {on} for every candidate"
                       if unmeasured else "model check: none (no model_rig.toml and tune_summary.json beside --gains, "
                       "or no scenario of its study left unmeasured)")
        out.mkdir(parents=True, exist_ok=True)
        keep_written_records()  # the rig is driven from here: --plant's plant_io.toml stays with the journal
        with _bar(cfg.trials, controller.value, simulated=False) as report:
            result = tune_on_rig(io, cal, controller.value, cfg, scenarios=names or IO_SCENARIOS,
                                 params=dims, move=not as_written, rest=rest,
                                 amplitude=amplitude, offset=offset, gains=given, model=model, setups=setups,
                                 progress=report)
    else:
        from ..tuning.objective import DEFAULT_SCENARIOS
        from ..tuning.tune import DEFAULT_PLAUSIBLE_RIGS, MAX_ROBUST_RIGS, rig_set_note, tuning_rigs, tuning_scenarios
        from ..tuning.tune import tune as run_tune

        table, source = _plausible_set(rig_file, plausible, no_plausible)
        if prediction_rigs is not None and (table is None or not compare):
            raise ParameterError("--prediction-rigs: the prediction set is drawn from a fit's plausible set (a rig "
                                 "with its report beside it, or --plausible) and run with the comparison (not "
                                 "--no-compare); " + ("here there is no fit" if table is None else "--no-compare is given"))
        from ..tuning.tune import report_beside

        judged = plausible if plausible is not None else report_beside(rig_file) if rig_file is not None else None
        warning = _fit_warning(judged, out) if judged is not None else None
        if warning is not None:
            from rich.console import Console
            from rich.markup import escape

            Console(stderr=True).print(f"[bold yellow]warning:[/] [yellow]{escape(warning)}[/]", highlight=False,
                                       markup=True, soft_wrap=True)
        if robust is None:
            robust = DEFAULT_PLAUSIBLE_RIGS if table is not None else 0
        robust = whole_number("--robust", robust, 0, MAX_ROBUST_RIGS)
        # checked before writing: the scenarios (with --amplitude/--offset) and the rig set
        tuning_scenarios(controller.value, rig, names or DEFAULT_SCENARIOS, not as_written, amplitude, offset)
        rigs = tuning_rigs(rig, robust, robust_seed, table)
        typer.echo(f"rig set: {rig_set_note(rigs, table is not None, source)}")
        out.mkdir(parents=True, exist_ok=True)
        with _bar(cfg.trials, controller.value) as report:
            result = run_tune(controller.value, rig, cfg, scenarios=names or DEFAULT_SCENARIOS, weights=weights,
                              robust=robust, robust_seed=robust_seed, aggregate=aggregate.value,
                              percentile=percentile, params=dims, move=not as_written, compare=compare,
                              plausible=table, plausible_source=source, amplitude=amplitude, offset=offset,
                              predict=prediction_rigs, progress=report)
        result.rig_note = f"Rig: {rig_file}." if rig_file is not None else "Rig: the paper's (built-in default)."
        if warning is not None:
            result.warnings.append(warning)
    return result


class _bar:
    """A Rich progress bar over the trials with the best cost so far (calibrations shown first)."""

    def __init__(self, trials: int, controller: str, simulated: bool = True) -> None:
        self.trials = trials
        # the batch kernels a simulated study compiles first (its calibration runs the paper's
        # controller); a study on the rig (--io) runs none of them
        self.controllers = {controller, "apc"} if simulated else None

    def __enter__(self):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        # auto_refresh off: no refresh thread, so the local pool can fork its workers
        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("best cost {task.fields[best]}"), TimeElapsedColumn(), auto_refresh=False)
        self.bar.__enter__()
        # until the first report: what happens first (on a first run, the kernels compile)
        label = "starting" if self.controllers is None else starting_label("starting", self.controllers, batch=True)
        self.starting = self.bar.add_task(label, total=None, best="–")
        self.bar.refresh()
        self.task, self.label = None, ""
        return self.report

    def report(self, stage: str, done: int, total: int, best: float) -> None:
        import math

        label = "calibrating rigs" if stage == "calibration" else "trials"
        text = "–" if not math.isfinite(best) else f"{best:.5g}"
        if self.starting is not None:
            self.bar.remove_task(self.starting)
            self.starting = None
        if self.task is None or self.label != label:
            if self.task is not None:
                self.bar.update(self.task, visible=stage != "trials")
            self.task, self.label = self.bar.add_task(label, total=total, best=text), label
        self.bar.update(self.task, completed=done, total=total, best=text)
        self.bar.refresh()

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)


def _print_table(result) -> None:
    from rich.console import Console
    from rich.table import Table

    c = result.comparison
    if not c:
        o = result.outcome
        Console().print(f"best trial {o.best_trial}: cost {o.best_cost:.5g} ({o.trials_done} trials)")
        m = getattr(result, "measured", None)
        if m:
            _print_commission(m)
        return
    labels = [k for k in ("shipped", "start", "tuned") if k in c]
    table = Table(title=f"{result.controller}: RMS error, % of peak-to-peak ({result.outcome.trials_done} trials, "
                        f"best trial {result.outcome.best_trial})")
    table.add_column("scenario")
    for k in labels:
        table.add_column({"start": "start (rig)"}.get(k, k), justify="right")
    for i, name in enumerate(result.scenario_names):
        table.add_row(name, *(f"{100 * c[k]['per_scenario'][i]['rms_norm']:.3f}" for k in labels))
    table.add_row("mean chatter |Δu| (V/sample)",
                  *(f"{sum(p['chatter'] for p in c[k]['per_scenario']) / len(c[k]['per_scenario']):.3f}" for k in labels))
    table.add_row("[bold]cost[/]", *(f"[bold]{c[k]['cost']:.5g}[/]" for k in labels))
    rigs = len(result.objective.rigs)
    if rigs > 1:
        table.add_row("worst rig (cost)", *(f"{c[k]['worst_rig']['label']} ({c[k]['worst_rig']['cost']:.4g})"
                                             for k in labels))
    Console().print(table)
    Console().print("cost = RMS error / p-p + 0.05 · chatter + 0.2 · saturated share, mean over the scenarios "
                    "(docs/tuning.md)", highlight=False)
    for k in labels:
        if c[k].get("rejected"):
            Console().print(f"{k} gains rejected: {'; '.join(c[k]['rejected'])}", highlight=False)
    if rigs > 1 and "tuned" in c:
        first = result.objective.rig_label(0)
        for p in c["tuned"]["per_scenario"]:
            lo, hi = p["range"]["rms_error_mm"]
            Console().print(f"predicted RMS of the tuned gains, {p['scenario']}: {p['per_rig'][0]['rms_error_mm']:.3f} mm "
                            f"on the {first} rig, {lo:.3f}–{hi:.3f} mm over the {rigs} rigs", highlight=False)


def _print_commission(m: dict) -> None:
    """The commissioning result: shipped vs kept gains per scenario, as measured on the rig."""
    from rich.console import Console
    from rich.table import Table

    def fig(run: dict, key: str, fmt: str) -> str:
        return "failed" if run.get("failed") else format(run[key], fmt)

    table = Table(title=f"measured on the rig: shipped gains vs kept ({m['kept']})")
    for col in ("scenario", "shipped RMS (mm)", "kept RMS (mm)", "shipped chatter (V)", "kept chatter (V)"):
        table.add_column(col, justify="left" if col == "scenario" else "right")
    for r in m.get("per_scenario", []):
        a, b = r["shipped"], r["kept"]
        table.add_row(r["scenario"], fig(a, "rms_error_mm", ".3f"), fig(b, "rms_error_mm", ".3f"),
                      fig(a, "chatter", ".4f"), fig(b, "chatter", ".4f"))
    table.add_row("[bold]cost[/]", f"[bold]{m['shipped_cost']:.5g}[/]", f"[bold]{m['kept_cost']:.5g}[/]", "", "")
    Console().print(table)
    Console().print(f"shipped gains measured on the rig: cost {m['shipped_cost']:.5g}; {m['qualified']} of "
                    f"{len(m['candidates'])} trials qualified (no scenario more than "
                    f"{100 * (m['rms_factor'] - 1):.0f} % worse in RMS than the shipped gains, no failure they did not "
                    f"have, no more chatter); gains.toml holds the {m['written']} gains ({m['kept']})", highlight=False)


def _fit_warning(report_path, out) -> str | None:
    """The warning for a fit whose report says it is not good enough to tune on (None: no such report or verdict)."""
    import json

    try:
        data = json.loads(Path(report_path).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    v = data.get("verdict") if isinstance(data, dict) else None
    if not isinstance(v, dict) or v.get("tunable") is not False:
        return None
    why = str(v.get("reason", "")).split("; gains tuned on it")[0]
    return (f"{report_path}: the fitted model is not good enough to tune on ({why}). The gains tuned on it may "
            f"fail on the rig: commission them there, `pneuservo tune --io IO.toml --calibration CAL.toml --gains "
            f"{Path(out) / 'gains.toml'}` (docs/tuning.md, \"From a fitted model to gains on your rig\").")
