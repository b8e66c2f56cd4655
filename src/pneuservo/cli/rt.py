"""``run`` and ``calibrate --io``: the controller on a rig at its control rate, or a valve-command programme
open loop (:mod:`pneuservo.rt`); ``hil serve`` and ``hil check`` are in :mod:`pneuservo.cli.hil`.

* :func:`run` — ``pneuservo run SCENARIO|FILE.toml --io io.toml [--calibration F] [--out DIR] [--force]``;
  a valve-command programme file (``kind = "valve_programme"``) is played open loop
  (:mod:`pneuservo.rt.programme`; ``--rod-clamped`` confirms the clamp of a blocked-rod one);
* :func:`_calibrate_on_io` — ``pneuservo calibrate --io io.toml [--out FILE] [--gains FILE] [--accept-unconverged]``
  (the deadband learning on the rig; one that did not converge exits with 4 and writes ``<stem>.rejected.toml``).

A run that ended in the safe state prints why and exits non-zero:
:data:`~pneuservo.rt.safety.EXIT_SAFE_STATE` (3) for a safety rule, 1 for a device or link
failure, 130 / 143 for SIGINT / SIGTERM. A calibration whose learning completed but did not converge
exits with :data:`~pneuservo.control.calibration.EXIT_UNCONVERGED` (4).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import (
    ForceOption,
    check_calibration_read,
    console,
    keep_written_records,
    with_user_errors,
    write_learned_calibration,
)
from .fmu import PlantMapOption, PlantOption, check_plant_options, plant_io

__all__ = ["run", "_calibrate_on_io", "IoOption", "StatusOption", "RtOption"]

IoOption = Annotated[Path, typer.Option("--io", help="I/O configuration file (an [io] table: backend, channels, "
                                                     "scaling, limits; see examples/io_*.toml).")]
StatusOption = Annotated[bool, typer.Option("--status/--no-status", help="Live one-line status while running.")]
RtOption = Annotated[Optional[bool], typer.Option("--rt/--no-rt", help="Apply the real-time settings (SCHED_FIFO, "
                                                  "mlockall, CPU pinning, timer slack, frozen GC); default: the file's.")]


def _finish(report, what: str, extra: list[str] = ()) -> None:
    """Print a run's summary (then the ``extra`` lines) and files; a run that did not complete ends the command
    with its exit code."""
    from rich.markup import escape

    from ..rt.status import summary_lines

    out = console()
    ran = report.outcome.samples or report.outcome.completed  # a run that never started has no figures to show
    for line in [*(summary_lines(report.summary) if ran else []), *extra]:
        out.print(escape(line))
    for p in report.files:
        out.print(f"wrote {escape(str(p))}")
    if report.exit_code != 0:
        err = console(stderr=True)
        err.print(f"[bold red]{escape(what)} stopped:[/] {escape(report.message)}")
        if report.outcome.traceback:
            err.print(escape(report.outcome.traceback.rstrip()))
        raise typer.Exit(report.exit_code)


def _clamp_notice(cfg) -> None:
    if not cfg.simulated:
        console().print(f"deadband learning on the {cfg.backend.value} rig: the rod must be clamped at mid-stroke "
                         "(paper §4.1); Ctrl-C stops with both valves at 5 V")


def _rig_of(cfg):
    """The rig the ``[io]`` table describes (its ``rig`` file), or None."""
    from ..plant import load_rig

    return load_rig(cfg.rig) if cfg.rig else None


def _learning_scenario(rig):
    """The deadband-learning programme for ``rig`` (scaled to its force capacity; the paper's without one)."""
    from ..sim.rig_defaults import calibration_scenario

    return calibration_scenario(rig)


def io_or_plant(io: Optional[Path], plant: Optional[Path], plant_map: Optional[Path], rig: Optional[Path],
                out: Path, force: bool) -> Path:
    """The ``[io]`` file of a runtime command: ``--io``, or the one ``--plant FMU`` writes in the output folder
    ``out`` (``--rig`` only with ``--plant``: an io file names its own rig)."""
    from ..params import ParameterError

    check_plant_options(plant, plant_map, io)
    if plant is not None:
        return plant_io(out, plant, plant_map, rig, force)
    if rig is not None:
        raise ParameterError(f"--rig {rig}: the rig of --io is the io file's own `rig` entry; --rig goes with --plant")
    if io is None:
        raise ParameterError("--io: give the rig's I/O configuration file (examples/io_*.toml), or --plant model.fmu")
    return io


def _drive(plan, output):
    """:func:`pneuservo.rt.session.play`; once it has run (the plant was driven) the records of ``--plant``
    (``OUT/plant_io.toml``) stay even if the command is refused later (a ParameterError out of ``play`` itself
    means the rig never ran: the record goes with the refusal)."""
    from ..rt.session import play

    report = play(plan, output)
    keep_written_records()
    return report


def _io(path: Path, realtime: Optional[bool]):
    from ..rt.config import load_io_config
    from ..rt.session import replace_timing

    cfg = load_io_config(path)
    return cfg if realtime is None else replace_timing(cfg, realtime=realtime)


def run(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name, a scenario TOML file, or a valve-command "
                                            "programme file (kind = \"valve_programme\", from `pneuservo "
                                            "excitation`).")],
    io: Annotated[Optional[Path], typer.Option("--io", help="I/O configuration file (an [io] table: backend, "
                                               "channels, scaling, limits; see examples/io_*.toml); or --plant.")] = None,
    calibration: Annotated[Optional[Path], typer.Option("--calibration", help="Deadband calibration file (from "
                                                        "`pneuservo calibrate --io`).")] = None,
    out: Annotated[Path, typer.Option("--out", help="Output folder: the log stream, the result (Parquet), the "
                                      "lateness histogram and a summary.")] = Path("out/rt"),
    force: ForceOption = False,
    overrides: Annotated[Optional[list[str]], typer.Option("--set", help="Override a scenario field, key=value "
                                                           "(repeatable).")] = None,
    status: StatusOption = True,
    realtime: RtOption = None,
    gains: Annotated[Optional[Path], typer.Option("--gains", help="Gains file from `pneuservo tune` (gains.toml) for "
                                                  "the scenario's controller.")] = None,
    rod_clamped: Annotated[bool, typer.Option("--rod-clamped", help="Valve programme for a clamped rod (blocked = "
                                              "true) on a real rig: confirm the rod is clamped at mid-stroke.")] = False,
    prediction: Annotated[Optional[Path], typer.Option("--prediction", help="Prediction file of `pneuservo tune` "
                                                       "(prediction.json; default: the one beside --gains): compare "
                                                       "the measured RMS error with it after the run.")] = None,
    plant: PlantOption = None,
    plant_map: PlantMapOption = None,
    rig_file: Annotated[Optional[Path], typer.Option("--rig", help="With --plant: the rig file of the FMU's rig "
                                                     "(control period, stroke, supply, limits; default: the "
                                                     "built-in rig).")] = None,
) -> None:
    """Run a scenario on the rig of an I/O configuration at its control rate (position, force or calibration),
    or play a valve-command programme open loop (identification excitation: docs/identify.md)."""
    io = io_or_plant(io, plant, plant_map, rig_file, out, force)
    from ..control import load_calibration, load_gains
    from ..files import check_output_dir
    from ..params import ParameterError
    from ..rt.session import RunOutput, learning_first, with_calibration
    from ..sim.learning import learning_problems
    from ..sim.plan import prepare
    from ..sim.programme import is_programme_file
    from ..sim.rig_defaults import payload_note
    from ..sim.scenario import apply_overrides, resolve_scenario

    cfg = _io(io, realtime)
    if is_programme_file(scenario):
        unused = [flag for flag, value in (("--calibration", calibration), ("--set", overrides), ("--gains", gains),
                                           ("--prediction", prediction)) if value]
        if unused:
            raise ParameterError(f"{unused[0]}: {scenario} is a valve-command programme (open loop, no controller); "
                                 f"{unused[0]} applies to scenarios")
        _play_programme(Path(scenario), cfg, out, force, status, rod_clamped)
        return
    if rod_clamped:
        raise ParameterError(f"--rod-clamped applies to valve-command programme files (kind = \"valve_programme\"); "
                             f"{scenario!r} is a scenario")
    overrides = list(overrides or ())
    rig = _rig_of(cfg)
    gains_file = load_gains(gains) if gains is not None else None
    named = resolve_scenario(scenario)
    if (apply_overrides(named, overrides) if overrides else named).name == "deadband_learning":
        _run_learning(scenario, overrides, gains_file, prediction, gains, cfg, rig, out, force, status)
        return
    # prepare assembles the scenario: a catalogue scenario moves to the rig the [io] table names (docs/tuning.md,
    # "Rig-aware defaults"), the gains file on top (the same scenario controller_from_files builds its controller
    # from), the --set values again last, as given (a reference amplitude the user sets is not scaled to the rig)
    plan = prepare(scenario, rig=rig, gains=gains_file, overrides=overrides,
                   calibration=load_calibration(calibration) if calibration is not None else None, io=cfg)
    sc = plan.scenario
    check_calibration_read(calibration, sc)
    pred = _prediction(prediction, gains, gains_file, sc)
    out = check_output_dir(out)
    if rig is not None and (note := payload_note(sc, rig)):
        console(stderr=True).print(f"[yellow]{_escape(note)}[/]")
    learn_first = plan.learning is not None
    if learn_first and not cfg.simulated:
        raise ParameterError(f"scenario {sc.name!r} has calibration = 'learn': on a real rig run `pneuservo "
                             f"calibrate --io {io}` first (rod clamped at mid-stroke) and pass --calibration FILE")
    # every file of every stage now: a rig run must not be lost at its end to a file in the way
    _check_outputs(out, force, [f"{sc.name}_learning", sc.name] if learn_first else [sc.name], [])
    if learn_first:
        console().print(f"{sc.name}: learning the deadband first ({cfg.backend.value} backend)")
        learning = learning_first(plan)  # on the scenario's rig, as the simulated run learns
        learn = _drive(learning, RunOutput(dir=out, stem=f"{sc.name}_learning", overwrite=force, status=status))
        _finish(learn, "calibration")
        problems = learning_problems(learn.calibration, learn.result, learning.scenario)
        if problems:  # a simulated rig: the run goes on, so that its figures show the effect
            from ..control.calibration import unconverged_message

            console(stderr=True).print(f"[bold yellow]warning:[/] {_escape(unconverged_message(problems))}")
        plan = with_calibration(plan, learn.calibration)
    report = _drive(plan, RunOutput(dir=out, overwrite=force, status=status, prediction=pred))
    compared = report.summary.get("prediction")
    _finish(report, "run", [compared["line"]] if compared else [])


def _run_learning(scenario: str, overrides: list[str], gains_file, prediction: Optional[Path],
                  gains: Optional[Path], cfg, rig, out: Path, force: bool, status: bool) -> None:
    """``pneuservo run deadband_learning --io io.toml``: the learning scenario as named (the --set values, the
    gains file, the --set values again; not moved to the rig, which ``calibrate --io`` scales the built-in
    programme to) on the rig of ``cfg``, then its calibration file beside the run's files."""
    from ..files import check_output_dir
    from ..rt.calibration_files import calibration_targets
    from ..rt.session import RunOutput
    from ..sim.learning import learning_problems
    from ..sim.own_loop import scenario_on_rig
    from ..sim.plan import prepare_learning
    from ..sim.scenario import apply_overrides, resolve_scenario

    sc = resolve_scenario(scenario)
    if overrides:
        sc = apply_overrides(sc, overrides)
    sc = scenario_on_rig(sc, rig, gains_file)  # the gains file only: the deadband learning is not moved
    if overrides:
        sc = apply_overrides(sc, overrides)
    _prediction(prediction, gains, gains_file, sc)
    out = check_output_dir(out)
    _check_outputs(out, force, [sc.name], calibration_targets(out / f"{sc.name}_calibration.toml", False))
    plan = prepare_learning(rig, sc).replace(io=cfg)
    _clamp_notice(cfg)
    report = _drive(plan, RunOutput(dir=out, stem=sc.name, overwrite=force, status=status))
    _finish(report, "calibration")
    write_learned_calibration(report.calibration, learning_problems(report.calibration, report.result, sc),
                              out / f"{sc.name}_calibration.toml", force, False)


def _prediction(path: Optional[Path], gains: Optional[Path], gains_file, sc):
    """The prediction the run is compared with (``--prediction``, else ``prediction.json`` beside ``--gains``), read
    and checked now (a malformed one stops before the run), or None; warns when the scenario's reference differs."""
    from ..params import ParameterError
    from ..rt.prediction import load_prediction, prediction_reference_warning

    if path is not None:
        if gains_file is None:
            raise ParameterError(f"--prediction {path}: a prediction of `pneuservo tune` is for its gains; give them "
                                 "with --gains FILE (gains.toml)")
        if sc.name == "deadband_learning":
            raise ParameterError("--prediction: the deadband learning has no predicted tracking error")
    elif gains is not None and sc.name != "deadband_learning" and (gains.parent / "prediction.json").is_file():
        path = gains.parent / "prediction.json"
    else:
        return None
    pred = load_prediction(path, gains_file.controller)
    warning = prediction_reference_warning(pred, sc)
    if warning:
        console(stderr=True).print(f"[yellow]{_escape(warning)}[/]")
    return pred


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)


def _check_outputs(out: Path, force: bool, stems: list[str], extra: list[Path]) -> None:
    """Check, before anything runs, that the folder ``out`` can be written and that no file the
    stages ``stems`` (and the ``extra`` files) will write is in the way (without ``force``)."""
    from ..files import check_folder_writable, check_writable
    from ..rt.session import output_paths

    check_folder_writable(out)
    for stem in stems:
        for p in output_paths(out, stem).values():
            check_writable(p, force)
    for p in extra:
        check_writable(p, force)


def _play_programme(path: Path, cfg, out: Path, force: bool, status: bool, rod_clamped: bool) -> None:
    """``pneuservo run PROGRAMME.toml --io io.toml``: the programme open loop on the rig (:mod:`pneuservo.rt.programme`)."""
    import sys

    from ..files import check_output_dir
    from ..params import ParameterError
    from ..plant import default_rig
    from ..rt.programme import clamp_problem, programme_problem
    from ..rt.session import RunOutput
    from ..sim.plan import prepare_programme
    from ..sim.programme import load_programme

    programme = load_programme(path)
    rig = _rig_of(cfg) or default_rig()
    # every other problem before the question (a blocked programme's clamp is taken as confirmed here)
    problem = programme_problem(programme, cfg, rig, rod_clamped or programme.blocked)
    if problem:
        raise ParameterError(problem)
    out = check_output_dir(out)
    _check_outputs(out, force, [programme.name], [])
    backend = cfg.backend.value
    if programme.blocked and not cfg.simulated and not rod_clamped:  # a real rig: the operator confirms the clamp
        if not sys.stdin.isatty():
            raise ParameterError(clamp_problem(programme, cfg, False))
        if not typer.confirm(f"programme {programme.name!r} is for a clamped rod: is the rod of the {backend} rig "
                             "clamped at mid-stroke?", default=False):
            raise ParameterError(f"the programme {programme.name!r} needs the rod clamped; not confirmed, nothing "
                                 "was played")
        rod_clamped = True
    rod = "rod clamped at mid-stroke" if programme.blocked else "rod free: it is driven into both end stops"
    where = ("your plant (plant backend)" if backend == "plant" else f"the simulated rig ({backend})"
             if cfg.simulated else f"the {backend} rig")
    console().print(f"valve programme {programme.name}: {programme.duration:.1f} s open loop on {where}, {rod}; "
                    "Ctrl-C stops with both valves at 5 V")
    plan = prepare_programme(programme, rig).replace(io=cfg)
    report = _drive(plan, RunOutput(dir=out, overwrite=force, status=status, rod_clamped=rod_clamped))
    _finish(report, "programme")


def _calibrate_on_io(io: Path, out: Path, force: bool, gains: Optional[Path], accept_unconverged: bool,
                    status: bool = True, realtime: Optional[bool] = None) -> None:
    """``pneuservo calibrate --io io.toml``: learn the valves' deadband on the rig (paper §4.1; the rod clamped at
    mid-stroke). A learning that did not converge (docs/controller.md §9) writes its values as STEM.rejected.toml
    instead and exits with code 4, unless ``accept_unconverged``."""
    from ..control import load_gains
    from ..files import check_writable
    from ..rt.calibration_files import calibration_targets
    from ..rt.session import RunOutput
    from ..sim.learning import learning_problems, learning_with_gains
    from ..sim.plan import prepare_learning

    cfg = _io(io, realtime)
    rig = _rig_of(cfg)
    sc = learning_with_gains(_learning_scenario(rig), load_gains(gains) if gains is not None else None)
    plan = prepare_learning(rig, sc).replace(io=cfg)
    for target in calibration_targets(out, accept_unconverged):
        check_writable(target, force)
    _clamp_notice(cfg)
    report = _drive(plan, RunOutput(dir=out.parent, stem=f"{out.stem}_learning", overwrite=force, status=status))
    _finish(report, "calibration")
    write_learned_calibration(report.calibration, learning_problems(report.calibration, report.result, sc), out,
                              force, accept_unconverged)


app.command("run")(with_user_errors(run))
