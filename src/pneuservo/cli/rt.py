"""Command-line entry points of the runtime, as Typer command functions (the ``pneuservo`` app wires them).

* :func:`run` — ``pneuservo run SCENARIO|FILE.toml --io io.toml [--calibration F] [--out DIR] [--force]``;
  a valve-command programme file (``kind = "valve_programme"``) is played open loop
  (:mod:`pneuservo.rt.programme`; ``--rod-clamped`` confirms the clamp of a blocked-rod one);
* :func:`calibrate` — ``pneuservo calibrate --io io.toml [--out FILE] [--gains FILE] [--accept-unconverged]``
  (the deadband learning on the rig; one that did not converge exits with 4 and writes ``<stem>.rejected.toml``);
* :func:`hil_serve` — ``pneuservo hil serve [--rig rig.toml] [--port P] [--mode lockstep|free]``;
* :func:`hil_check` — ``pneuservo hil check HOST:PORT [--rig rig.toml] [--mode M]``: a plant server
  against the HIL protocol, rule by rule (docs/protocol.md; exit 0 all passed, 1 one failed)
  (:data:`hil_app` is a Typer group with them as ``serve`` and ``check``).

User errors raise :class:`~pneuservo.params.ParameterError` (the app prints one red line and
exits with 2). A run that ended in the safe state prints why and exits non-zero:
:data:`~pneuservo.rt.safety.EXIT_SAFE_STATE` (3) for a safety rule, 1 for a device or link
failure, 130 / 143 for SIGINT / SIGTERM. A calibration whose learning completed but did not converge
exits with :data:`~pneuservo.control.calibration.EXIT_UNCONVERGED` (4).
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Optional

import typer

from .safety import EXIT_SAFE_STATE

__all__ = ["run", "calibrate", "hil_serve", "hil_check", "hil_app", "EXIT_SAFE_STATE", "save_learned_calibration",
           "calibration_targets"]

IoOption = Annotated[Path, typer.Option("--io", help="I/O configuration file (an [io] table: backend, channels, "
                                                     "scaling, limits; see examples/io_*.toml).")]
ForceOption = Annotated[bool, typer.Option("--force", help="Replace existing output files.")]
StatusOption = Annotated[bool, typer.Option("--status/--no-status", help="Live one-line status while running.")]
RtOption = Annotated[Optional[bool], typer.Option("--rt/--no-rt", help="Apply the real-time settings (SCHED_FIFO, "
                                                  "mlockall, CPU pinning, timer slack, frozen GC); default: the file's.")]


def _console(stderr: bool = False):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True)


def _finish(report, what: str, extra: list[str] = ()) -> None:
    """Print a run's summary (then the ``extra`` lines) and files; a run that did not complete ends the command
    with its exit code."""
    from rich.markup import escape

    from .status import summary_lines

    out = _console()
    ran = report.outcome.samples or report.outcome.completed  # a run that never started has no figures to show
    for line in [*(summary_lines(report.summary) if ran else []), *extra]:
        out.print(escape(line))
    for p in report.files:
        out.print(f"wrote {escape(str(p))}")
    if report.exit_code != 0:
        err = _console(stderr=True)
        err.print(f"[bold red]{escape(what)} stopped:[/] {escape(report.message)}")
        if report.outcome.traceback:
            err.print(escape(report.outcome.traceback.rstrip()))
        raise typer.Exit(report.exit_code)


def _clamp_notice(cfg) -> None:
    if not cfg.simulated:
        _console().print(f"deadband learning on the {cfg.backend.value} rig: the rod must be clamped at mid-stroke "
                         "(paper §4.1); Ctrl-C stops with both valves at 5 V")


def _rig_of(cfg):
    """The rig the ``[io]`` table describes (its ``rig`` file), or None."""
    from ..plant import load_rig

    return load_rig(cfg.rig) if cfg.rig else None


def _learning_scenario(rig):
    """The deadband-learning programme for ``rig`` (scaled to its force capacity; the paper's without one)."""
    from ..sim.rig_defaults import calibration_scenario

    return calibration_scenario(rig)


def _io(path: Path, realtime: Optional[bool]):
    from .config import load_io_config
    from .session import replace_timing

    cfg = load_io_config(path)
    return cfg if realtime is None else replace_timing(cfg, realtime=realtime)


def run(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name, a scenario TOML file, or a valve-command "
                                            "programme file (kind = \"valve_programme\", from `pneuservo "
                                            "excitation`).")],
    io: IoOption,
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
) -> None:
    """Run a scenario on the rig of an I/O configuration at its control rate (position, force or calibration),
    or play a valve-command programme open loop (identification excitation: docs/identify.md)."""
    from ..control import load_calibration, load_gains
    from ..files import check_output_dir
    from ..params import ParameterError
    from ..sim.own_loop import scenario_on_rig
    from ..sim.programme import is_programme_file
    from ..sim.run import needs_own_learning, resolve_calibration
    from ..sim.scenario import apply_overrides, builtin_scenario_names, resolve_scenario
    from .session import calibrate_on_rig, run_on_rig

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
    sc = resolve_scenario(scenario)
    if overrides:  # before the move too: what the move and the gains file depend on (e.g. controller=pid)
        sc = apply_overrides(sc, list(overrides))
    rig = _rig_of(cfg)
    gains_file = load_gains(gains) if gains is not None else None
    # a catalogue scenario moves to the rig the [io] table names (docs/tuning.md, "Rig-aware defaults"), the
    # gains file on top: the same scenario controller_from_files builds its controller from; the --set values
    # again last, as given (a reference amplitude the user sets is not scaled to the rig's stroke)
    sc = scenario_on_rig(sc, rig, gains_file, move=scenario in builtin_scenario_names())
    if overrides:
        sc = apply_overrides(sc, list(overrides))
    pred = _prediction(prediction, gains, gains_file, sc)
    out = check_output_dir(out)
    cal = load_calibration(calibration) if calibration is not None else resolve_calibration(sc)
    learn_first = sc.name != "deadband_learning" and needs_own_learning(sc, cal)
    if learn_first and not cfg.simulated:
        raise ParameterError(f"scenario {sc.name!r} has calibration = 'learn': on a real rig run `pneuservo "
                             f"calibrate --io {io}` first (rod clamped at mid-stroke) and pass --calibration FILE")
    # every file of every stage now: a rig run must not be lost at its end to a file in the way
    _check_outputs(out, force, [f"{sc.name}_learning", sc.name] if learn_first else [sc.name],
                   calibration_targets(out / f"{sc.name}_calibration.toml", False)
                   if sc.name == "deadband_learning" else [])
    from ..sim.run import learning_problems

    if sc.name == "deadband_learning":
        _clamp_notice(cfg)
        report = calibrate_on_rig(cfg, out, stem=sc.name, overwrite=force, status=status, scenario=sc)
        _finish(report, "calibration")
        save_learned_calibration(report.calibration, learning_problems(report.calibration, report.result, sc),
                                 out / f"{sc.name}_calibration.toml", force, False)
        return
    if learn_first:
        _console().print(f"{sc.name}: learning the deadband first ({cfg.backend.value} backend)")
        learning = _learning_scenario(rig)
        learn = calibrate_on_rig(cfg, out, stem=f"{sc.name}_learning", overwrite=force, status=status,
                                 scenario=learning, rig_scenario=sc)
        _finish(learn, "calibration")
        cal = learn.calibration
        problems = learning_problems(cal, learn.result, learning)
        if problems:  # a simulated rig: the run goes on, so that its figures show the effect
            from ..control.calibration import unconverged_message

            _console(stderr=True).print(f"[bold yellow]warning:[/] {_escape(unconverged_message(problems))}")
    report = run_on_rig(sc, cfg, cal, out, overwrite=force, status=status, prediction=pred)
    compared = report.summary.get("prediction")
    _finish(report, "run", [compared["line"]] if compared else [])


def _prediction(path: Optional[Path], gains: Optional[Path], gains_file, sc):
    """The prediction the run is compared with (``--prediction``, else ``prediction.json`` beside ``--gains``), read
    and checked now (a malformed one stops before the run), or None; warns when the scenario's reference differs."""
    from ..params import ParameterError
    from .prediction import load_prediction, prediction_reference_warning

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
        _console(stderr=True).print(f"[yellow]{_escape(warning)}[/]")
    return pred


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)


def _check_outputs(out: Path, force: bool, stems: list[str], extra: list[Path]) -> None:
    """Check, before anything runs, that the folder ``out`` can be written and that no file the
    stages ``stems`` (and the ``extra`` files) will write is in the way (without ``force``)."""
    from ..files import check_folder_writable, check_writable
    from .session import output_paths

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
    from ..sim.programme import load_programme
    from .programme import clamp_problem, play_programme, programme_problem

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
    _console().print(f"valve programme {programme.name}: {programme.duration:.1f} s open loop on {where}, {rod}; "
                     "Ctrl-C stops with both valves at 5 V")
    report = play_programme(programme, cfg, out, overwrite=force, status=status, rod_clamped=rod_clamped)
    _finish(report, "programme")


GainsOption = Annotated[Optional[Path], typer.Option("--gains", help="Gains file from `pneuservo tune` (gains.toml, "
                                                     "controller apc): the learning runs with its force-loop gain "
                                                     "g_f, G_Ψ … (a rig that needs a lower g_f).")]
AcceptOption = Annotated[bool, typer.Option("--accept-unconverged", help="Write the calibration file even if the "
                                            "learning did not converge (a boundary or b0 at its projection bound, "
                                            "a limit-cycling force error), with a warning; for experts.")]


def calibration_targets(out: Path, accept_unconverged: bool) -> list[Path]:
    """The calibration files a ``calibrate --out out`` may write: ``out``, and without ``accept_unconverged``
    :func:`~pneuservo.control.calibration.rejected_path` too (checked before the learning runs)."""
    from ..control.calibration import rejected_path

    return [out] if accept_unconverged else [out, rejected_path(out)]


def save_learned_calibration(cal, problems: list[str], out: Path, force: bool, accept_unconverged: bool) -> None:
    """Write a learned calibration: to ``out`` if it converged (``problems`` empty, from
    :func:`~pneuservo.sim.run.learning_problems`) or ``accept_unconverged``; otherwise its values go to
    ``<stem>.rejected.toml`` beside ``out`` (note saying why), one red line says what did not converge and what
    to do, and the command ends with :data:`~pneuservo.control.calibration.EXIT_UNCONVERGED`."""
    import dataclasses

    from ..control import save_calibration
    from ..control.calibration import EXIT_UNCONVERGED, rejected_path, unconverged_message

    if not problems:
        _console().print(f"wrote {_escape(str(save_calibration(cal, out, overwrite=force)))}")
        return
    message = unconverged_message(problems)
    why = f"did not converge: {'; '.join(problems)}"
    if accept_unconverged:
        cal = dataclasses.replace(cal, note=f"{cal.note}; written with --accept-unconverged, {why}".lstrip("; "))
        path = save_calibration(cal, out, overwrite=force)
        _console().print(f"wrote {_escape(str(path))}")
        _console(stderr=True).print(f"[bold yellow]warning:[/] {_escape(message)}; written anyway "
                                    "(--accept-unconverged)")
        return
    cal = dataclasses.replace(cal, note=f"{cal.note}; REJECTED, {why}".lstrip("; "))
    path = save_calibration(cal, rejected_path(out), overwrite=force)
    _console().print(f"wrote {_escape(str(path))} (the learned values, not for use)")
    _console(stderr=True).print(f"[bold red]error:[/] {_escape(message)}; {_escape(str(out))} was not written")
    raise typer.Exit(EXIT_UNCONVERGED)


def calibrate(
    io: IoOption,
    out: Annotated[Path, typer.Option("--out", help="Calibration file to write (TOML); the learning run's log "
                                      "goes beside it.")] = Path("deadband.toml"),
    force: ForceOption = False,
    status: StatusOption = True,
    realtime: RtOption = None,
    gains: GainsOption = None,
    accept_unconverged: AcceptOption = False,
) -> None:
    """Learn the valves' deadband on the rig (paper §4.1): clamp the rod at mid-stroke first. A learning that did not converge (docs/controller.md §9) writes its values as STEM.rejected.toml instead and exits with code 4, unless --accept-unconverged."""
    from ..control import load_gains
    from ..files import check_writable
    from ..sim.run import learning_problems, learning_with_gains
    from .session import calibrate_on_rig

    cfg = _io(io, realtime)
    sc = learning_with_gains(_learning_scenario(_rig_of(cfg)), load_gains(gains) if gains is not None else None)
    for target in calibration_targets(out, accept_unconverged):
        check_writable(target, force)
    _clamp_notice(cfg)
    report = calibrate_on_rig(cfg, out.parent, stem=f"{out.stem}_learning", overwrite=force, status=status,
                              scenario=sc)
    _finish(report, "calibration")
    save_learned_calibration(report.calibration, learning_problems(report.calibration, report.result, sc), out,
                             force, accept_unconverged)


def hil_serve(
    rig: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file the plant starts from (default: "
                                                "the paper's rig).")] = None,
    port: Annotated[int, typer.Option("--port", help="UDP port (0: any free port, printed).")] = 47800,
    host: Annotated[str, typer.Option("--host", help="Address to listen on.")] = "127.0.0.1",
    mode: Annotated[str, typer.Option("--mode", help="lockstep (one period per command: deterministic) or "
                                      "free (the plant runs on its own clock).")] = "lockstep",
    watchdog: Annotated[Optional[int], typer.Option("--watchdog", help="Silent periods before the plant goes to "
                                                    "5 V (default 5 free-running, 200 lockstep; 1-100000).")] = None,
    fault: Annotated[Optional[list[str]], typer.Option("--fault", help="Fault rule kind@start[:count[:value]] "
                                                       "for every session (repeatable).")] = None,
    test_hooks: Annotated[bool, typer.Option("--test-hooks", help="Accept fault rules from clients (tests only).")] = False,
    once: Annotated[bool, typer.Option("--once", help="Exit after one session.")] = False,
    log_dir: Annotated[Optional[Path], typer.Option("--log-dir", help="Write a JSON summary of each session "
                                                    "there.")] = None,
    realtime: Annotated[bool, typer.Option("--rt", help="Free-running mode: apply the real-time settings.")] = False,
    feed: Annotated[bool, typer.Option("--feed/--no-feed", help="Send each session's plant side to pneuservo view "
                                       "(UDP on this machine, never waited for).")] = True,
    feed_port: Annotated[int, typer.Option("--feed-port", help="UDP port of pneuservo view's live feed.")] = 47801,
) -> None:
    """Serve pneuservo's simulated rig over UDP: the plant side of hardware-in-the-loop runs."""
    from ..params import ParameterError
    from ..plant import load_rig
    from .config import TimingConfig
    from .hil import MAX_WATCHDOG_PERIODS, HilServer

    if not 0 <= port <= 65535:
        raise ParameterError(f"--port {port}: allowed range is [0, 65535]")
    if not host.strip():
        raise ParameterError(f"--host {host!r}: expected an address to listen on (127.0.0.1: this machine only; "
                             "0.0.0.0: every interface)")
    if watchdog is not None and not 1 <= watchdog <= MAX_WATCHDOG_PERIODS:
        raise ParameterError(f"--watchdog {watchdog}: allowed range is [1, {MAX_WATCHDOG_PERIODS}] periods")
    if not 1 <= feed_port <= 65535:
        raise ParameterError(f"--feed-port {feed_port}: allowed range is [1, 65535]")
    rig_base = load_rig(rig) if rig is not None else None
    if log_dir is not None:  # now, not when the first session ends
        from ..files import check_folder_writable

        check_folder_writable(log_dir, "--log-dir")
    timing = TimingConfig(realtime=realtime) if realtime else None
    server = HilServer(rig_base, host, port, mode, watchdog, fault or (), test_hooks, log_dir=log_dir, timing=timing,
                       feed=("127.0.0.1", feed_port, 100.0) if feed else None)

    def stop(signum, frame) -> None:
        server.stop_requested = True

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.warm_up()
        print(f"pneuservo HIL plant server listening on udp://{server.host}:{server.port} "
              f"({server.mode}, watchdog {server.watchdog_periods} periods)", flush=True)
        sessions = server.serve(max_sessions=1 if once else None)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        server.close()
    for s in sessions:
        print(f"session {s['session']}: {s['scenario']}, {s['samples']} samples, ended: {s['end']}", flush=True)


def hil_check(
    address: Annotated[str, typer.Argument(help="The plant server to check, HOST:PORT (e.g. 127.0.0.1:47800).")],
    rig: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file whose control_period the server must "
                                                "report (default: the paper's rig, 1 ms).")] = None,
    mode: Annotated[Optional[str], typer.Option("--mode", help="Require this mode: lockstep or free (default: the "
                                                "one the server's ACK names).")] = None,
    timeout: Annotated[float, typer.Option("--timeout", help="How long to wait for each answer, s (0.01-10).")] = 0.5,
    connect_timeout: Annotated[float, typer.Option("--connect-timeout", help="How long to wait for the first ACK, "
                                                   "s (0.1-600; a server may build its plant first).")] = 30.0,
) -> None:
    """Check a HIL plant server against the protocol (docs/protocol.md): one line per rule, passed or failed.
    Exit code 0 if every rule passed, 1 if one failed."""
    from rich.markup import escape
    from rich.table import Table

    from ..params import ParameterError
    from ..plant import default_rig, load_rig
    from .hil_check import NOT_REACHED, RULES, check_server, parse_address

    if mode is not None and mode not in ("lockstep", "free"):
        raise ParameterError(f"--mode {mode!r}: allowed values are 'lockstep', 'free'")
    if not 0.01 <= timeout <= 10.0:
        raise ParameterError(f"--timeout {timeout:g}: allowed range is [0.01, 10] s")
    if not 0.1 <= connect_timeout <= 600.0:
        raise ParameterError(f"--connect-timeout {connect_timeout:g}: allowed range is [0.1, 600] s")
    host, port = parse_address(address)
    period = (load_rig(rig) if rig is not None else default_rig()).control_period
    out = _console()
    out.print(f"checking the HIL plant server at {escape(address)} against docs/protocol.md (version 1; control "
              f"period {period * 1e3:g} ms)")
    results = check_server(host, port, period, mode, timeout, connect_timeout)
    table = Table("rule", "result", "what was seen", title=None, show_lines=False)
    for r in results:
        verdict = ("[green]pass[/]" if r.passed else "[bold red]FAIL[/]" if r.passed is False else
                   "[dim]–[/]" if r.detail == NOT_REACHED else "[dim]n/a[/]")
        table.add_row(r.rule, verdict, escape(r.detail))
    out.print(table)
    failed = [r.rule for r in results if r.passed is False]
    passed = sum(1 for r in results if r.passed)
    if failed:
        _console(stderr=True).print(f"[bold red]{len(failed)} of {len(RULES)} rules failed:[/] {', '.join(failed)}")
        raise typer.Exit(1)
    out.print(f"every rule passed ({passed} passed, {len(results) - passed} not applicable to this mode)")


hil_app = typer.Typer(help="Hardware in the loop: pneuservo's simulated rig behind UDP.", no_args_is_help=True)
hil_app.command("serve")(hil_serve)
hil_app.command("check")(hil_check)
