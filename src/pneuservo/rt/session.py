"""A run on a rig through the runtime: :func:`play` a plan, write the files, report.

:func:`play` is what ``pneuservo run SCENARIO --io io.toml`` (a closed-loop plan,
:func:`pneuservo.sim.plan.prepare` with ``io=``), ``pneuservo calibrate --io io.toml`` (the
paper's deadband learning, §4.1, :func:`~pneuservo.sim.plan.prepare_learning`) and ``pneuservo run
PROGRAMME.toml --io io.toml`` (:func:`~pneuservo.sim.plan.prepare_programme`, :mod:`pneuservo.rt.programme`)
do; :func:`pneuservo.runs.run` of a plan with ``io`` calls it. :class:`RunOutput` says where the
files go. The controller, the reference table and (for the simulated backends) the plant are the
plan's set-up (:func:`pneuservo.sim.instance.instantiate`), so a run on the ``sim`` backend is the
simulated run of the same plan, sample for sample. A plan that learns its deadband first runs
that learning as a run of its own (:func:`learning_first`, then :func:`with_calibration`).

Every run goes through the same part (files checked first, the backend, the pacer, the
recorder, the loop, the result, the files, the feed), with a :class:`StepSource` saying what
computes the commands: the controller here, a valve-command programme's table in
:mod:`pneuservo.rt.programme`.

Files (in the folder the user chose, never over an existing file unless asked):
``<stem>.arrows`` (the Arrow IPC stream written while running), ``<stem>.parquet`` (the
:class:`~pneuservo.sim.result.SimResult`), ``<stem>_lateness.png`` and ``<stem>_summary.json``.
A run that never got to its first period (no plant server, a session refused, a device that
did not open) leaves no file: its message and exit code say why.

A run that writes files also sends the live feed ``pneuservo view`` shows (``[io.feed]``,
:mod:`pneuservo.rt.feed`): the log writer's process sends it; this process only describes
the run at the start and sends how it ended, after the loop.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..layouts import Ref
from ..params import ParameterError, to_dict
from ..plant.cylinder import atmospheric_force
from .config import IoConfig, TimingStrategy
from .io import RunContext, create_backend
from .loop import LoopOutcome, Runtime
from .prediction import prediction_comparison
from .recorder import MemoryRecorder, StreamRecorder, log_columns
from .safety import Trip, TripReason
from .timing import MonotonicClock, make_pacer

__all__ = ["play", "RunOutput", "RunReport", "StepSource", "RunDescription", "learning_first", "with_calibration",
           "RIG_SCENARIO", "resolve_strategy", "output_paths", "replace_timing"]


@dataclass
class RunReport:
    """What a run produced: the result, how the loop went, the files, a summary."""

    result: Any
    outcome: LoopOutcome
    files: list[Path] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    calibration: Any = None
    setup: Any = None

    @property
    def exit_code(self) -> int:
        return self.outcome.exit_code

    @property
    def message(self) -> str:
        return self.outcome.message


def resolve_strategy(io: IoConfig, backend) -> str:
    """The timing strategy ``auto`` stands for with this backend (``device``, ``free`` or ``sleep_spin``)."""
    strategy = io.timing.strategy
    if strategy is not TimingStrategy.AUTO:
        if strategy is TimingStrategy.DEVICE and not backend.caps.paces:
            raise ParameterError(f"io.timing.strategy = 'device': the {backend.name} backend has no clock of its "
                                 "own to pace the loop; use 'sleep_spin'")
        if backend.caps.paces and strategy is not TimingStrategy.DEVICE:
            raise ParameterError(f"io.timing.strategy = {strategy.value!r}: the {backend.name} backend's reads are "
                                 "paced by its own clock; sleeping as well would lose periods (use 'device' or 'auto')")
        return strategy.value
    if backend.caps.paces:
        return "device"
    if backend.caps.simulated and (backend.name == "sim" and not io.sim.realtime or backend.name in ("plant", "fmu")):
        return "free"  # the plant advances one period per write: nothing to wait for
    return "sleep_spin"


def output_paths(out_dir: Path, stem: str) -> dict[str, Path]:
    """The files of one run in ``out_dir``."""
    return {"stream": out_dir / f"{stem}.arrows", "result": out_dir / f"{stem}.parquet",
            "lateness": out_dir / f"{stem}_lateness.png", "summary": out_dir / f"{stem}_summary.json"}


def _tracked_reference(mode) -> int:
    return {"position": Ref.X_D, "force_chamber": Ref.F1_D, "force_net": Ref.FN_D}[mode.value]


def _fault_indices(ctrl) -> tuple[int, int]:
    """The controller-state indices of the fault flag and the fault code (−1: none)."""
    fault = next((idx for name, _, idx in ctrl.record if name == "fault"), -1)
    code = -1
    if ctrl.kind.name == "APC":
        from ..control import ApcState

        code = int(ApcState.FAULT_CODE)
    return fault, code


@dataclass
class StepSource:
    """What the loop runs each period, besides reading, checking, writing and logging.

    A closed-loop run's source is its controller (:func:`play`); a valve-command
    programme's is its table of commands (:mod:`pneuservo.rt.programme`).

    Attributes
    ----------
    step : callable
        ``step(meas, ref_row, out)``: writes the period's ``u1``, ``u2`` (V) into ``out``.
    state : ndarray
        Its state array (recorded signals and the fault flag are read from it).
    ref : ndarray, shape (n, ...)
        One row per sample, handed to ``step``; the run ends after sample ``n − 1``.
    record : tuple of (name, unit, index)
        The state signals logged each period.
    fault_index, code_index : int
        State indices of the fault flag and the fault code (−1: none).
    tracked_ref : int
        Column of ``ref`` logged as the ``ref`` column.
    """

    step: Callable[..., Any]
    state: np.ndarray
    ref: np.ndarray
    record: tuple = ()
    fault_index: int = -1
    code_index: int = -1
    tracked_ref: int = 0

    @property
    def record_index(self) -> np.ndarray:
        """The state indices of :attr:`record`, int64."""
        return np.array([i for _, _, i in self.record], dtype=np.int64)

    @property
    def n(self) -> int:
        """Samples of the run."""
        return int(self.ref.shape[0])


@dataclass
class RunDescription:
    """How a run names itself in its files, its summary, the live status line and the feed.

    Attributes
    ----------
    name : str
        The scenario's or programme's name (the default file stem).
    mode : str
        ``position``, ``force_chamber``, ``force_net`` or ``open_loop``.
    controller : str
        What computes the commands (``apc``, ``pid``, ``smc``, ``programme``).
    source : str
        ``run``, ``calibrate`` or ``programme`` (the feed's ``source``).
    meta : dict
        First entries of the log's metadata (``scenario`` or ``programme``, ``learning``).
    summary : dict
        Extra entries of the summary.
    """

    name: str
    mode: str
    controller: str
    source: str = "run"
    meta: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RunOutput:
    """Where and how a run on a rig writes, and what the operator confirmed (not part of what it computes).

    Attributes
    ----------
    dir : path or None
        Folder for the log, summary and figures (None: nothing is written; the log stays in memory).
    overwrite : bool
        Replace existing files.
    status : bool
        Draw the live status line (from the log writer's process; needs ``dir``).
    stem : str or None
        File name stem (default: the scenario's or programme's name).
    install_signals : bool
        Handle SIGINT/SIGTERM (the main thread only).
    log_interval : float
        How often the log writer drains the ring, s.
    prediction : dict or None
        A prediction of ``pneuservo tune`` (:func:`pneuservo.rt.prediction.load_prediction`) the
        summary's ``prediction`` entry compares the measured RMS error with
        (:func:`~pneuservo.rt.prediction.prediction_comparison`; closed-loop plans).
    rod_clamped : bool
        A programme for a blocked rod on a real rig: the operator confirmed the rod is clamped (a
        free-rod programme refuses it; :func:`pneuservo.rt.programme.clamp_problem`).
    check_limits : bool
        A programme: refuse safety limits that do not suit it (:func:`pneuservo.rt.programme.limit_problem`);
        False plays it anyway (the limits still trip the safe state).
    clock : object or None
        An injected clock (:class:`~pneuservo.rt.timing.Clock`; tests).
    """

    dir: str | Path | None = None
    overwrite: bool = False
    status: bool = False
    stem: str | None = None
    install_signals: bool = True
    log_interval: float = 0.1
    prediction: dict | None = None
    rod_clamped: bool = False
    clock: Any = None
    check_limits: bool = True


#: the key of a learning plan's ``description`` that names the scenario whose rig it learns on (:func:`learning_first`)
RIG_SCENARIO = "rig_scenario"


def play(plan, out: RunOutput | None = None) -> RunReport:
    """Run ``plan`` on the rig of ``plan.io``; the valves end at 5 V however the run ends.

    The plan (:mod:`pneuservo.sim.plan`) is one of

    * a closed loop (:func:`~pneuservo.sim.plan.prepare`): its controller, with the deadband the
      plan gives (a plan that learns its own first, ``plan.learning``, is refused: run
      :func:`learning_first` of it, then :func:`with_calibration` of it with the deadband learned);
    * the deadband learning (:func:`~pneuservo.sim.plan.prepare_learning`, paper §4.1; on a real rig
      the rod clamped at mid-stroke first): ``report.calibration`` holds the deadband learned when
      the run completed without a trip, whether or not it converged (judge it with
      :func:`pneuservo.sim.learning.learning_problems` before saving it, as ``pneuservo calibrate --io`` does);
    * a valve-command programme (:func:`~pneuservo.sim.plan.prepare_programme`), open loop
      (:mod:`pneuservo.rt.programme`).

    The plan is prepared with ``rig=`` the rig file of its ``io`` (``io.rig``; the paper's rig
    without one): a run on a rig runs on the rig its I/O configuration names, so a plan prepared
    for another rig is refused. On the ``sim`` backend a closed-loop or learning run is the
    simulated run of the same plan (:func:`pneuservo.runs.run`), sample for sample.

    Parameters
    ----------
    plan : RunPlan
        What runs, with ``io`` (an :class:`~pneuservo.rt.config.IoConfig`) set.
    out : RunOutput, optional
        Where the files go and how the run is executed (default: nothing written).

    Returns
    -------
    RunReport

    Raises
    ------
    ParameterError
        A plan, an option or a file that does not suit the rig (one line, naming it); nothing
        was written and no valve moved.
    """
    from ..sim.plan import PlanKind, RunPlan

    if not isinstance(plan, RunPlan):
        raise ParameterError(f"plan = {plan!r}: expected a RunPlan (pneuservo.sim.plan.prepare)")
    if not isinstance(plan.io, IoConfig):
        raise ParameterError(f"plan.io = {plan.io!r}: a run on a rig needs the rig's I/O configuration "
                             "(prepare(..., io=load_io_config('io.toml')))")
    out = RunOutput() if out is None else out
    if not isinstance(out, RunOutput):
        raise ParameterError(f"out = {out!r}: expected a RunOutput")
    if plan.kind is PlanKind.OPEN_LOOP:
        raise ParameterError("plan: given valve commands run on a rig as a programme (prepare_programme)")
    _check_rig(plan)
    if plan.kind is PlanKind.PROGRAMME:
        from .programme import _play_programme

        return _play_programme(plan, out)
    if plan.learning is not None:
        raise ParameterError(f"scenario {plan.scenario.name!r} has calibration = 'learn': on a rig the deadband is "
                             "learned by a run of its own first (play(learning_first(plan)), then "
                             "play(with_calibration(plan, report.calibration)); on a real rig `pneuservo calibrate "
                             "--io`, rod clamped), or give a calibration")
    return _play_loop(plan, out)


def learning_first(plan, scenario=None):
    """The learning plan a run of the closed-loop ``plan`` on its rig runs first.

    The learning programme ``scenario`` (default: that of ``plan.learning``, the plan of a scenario
    with ``calibration = "learn"``) on the scenario's built rig (:func:`pneuservo.sim.run.build_rig`
    of ``plan.scenario`` on ``plan.rig_base``: its sensor noise, its disturbances' rig changes and
    its ``rig`` table kept, the rod blocked horizontally without payload; docs/architecture.md,
    "Which rig the deadband is learned on"), with the same ``io``. Its description's
    :data:`RIG_SCENARIO` entry is ``plan.scenario`` as a table: a HIL plant server builds that rig
    from its own base rig (the RESET body's ``rig_scenario``, docs/protocol.md). Run it, then
    :func:`with_calibration` of ``plan`` with the deadband it learned.

    Raises
    ------
    ParameterError
        ``plan`` is not a closed-loop plan, or has no learning plan and no ``scenario`` is given.
    """
    from ..sim.plan import PlanKind, RunPlan, prepare_learning
    from ..sim.run import build_rig
    from ..sim.scenario import Scenario, scenario_to_dict

    if not isinstance(plan, RunPlan) or plan.kind is not PlanKind.CLOSED_LOOP:
        raise ParameterError(f"plan = {plan!r}: expected a closed-loop RunPlan (prepare)")
    if scenario is None:
        if plan.learning is None:
            raise ParameterError(f"plan: scenario {plan.scenario.name!r} learns no deadband first (calibration = "
                                 "'learn' with none given does); give the learning scenario")
        scenario = plan.learning.scenario
    elif not isinstance(scenario, Scenario):
        raise ParameterError(f"scenario = {scenario!r}: expected a Scenario (the learning programme) or None")
    learning = prepare_learning(build_rig(plan.scenario, plan.rig_base), scenario)
    return learning.replace(io=plan.io, description={RIG_SCENARIO: scenario_to_dict(plan.scenario)})


def with_calibration(plan, calibration):
    """The closed-loop ``plan`` with the deadband ``calibration`` (a
    :class:`~pneuservo.control.calibration.DeadbandCalibration`, e.g. ``report.calibration`` of its
    :func:`learning_first`) in place of its learning plan."""
    from ..control.calibration import DeadbandCalibration
    from ..sim.plan import PlanKind, RunPlan

    if not isinstance(plan, RunPlan) or plan.kind is not PlanKind.CLOSED_LOOP:
        raise ParameterError(f"plan = {plan!r}: expected a closed-loop RunPlan")
    if not isinstance(calibration, DeadbandCalibration):
        raise ParameterError(f"calibration = {calibration!r}: expected a DeadbandCalibration (a learning run that "
                             "completed without a trip gives one)")
    if plan.controller.kind.value != "apc":
        raise ParameterError(f"calibration: the {plan.controller.kind.value} controller uses no deadband calibration")
    return plan.replace(learning=None, controller=dataclasses.replace(plan.controller, calibration=calibration))


def _io_rig(io: IoConfig):
    """The rig ``io`` names (its ``rig`` file), or None (the paper's rig)."""
    from ..plant import load_rig

    return load_rig(io.rig) if io.rig else None


def _check_rig(plan) -> None:
    """``plan`` was prepared for the rig its ``io`` names (a base rig of None is the paper's)."""
    from ..plant import default_rig
    from ..sim.plan import PlanKind, prepare_learning

    rig = _io_rig(plan.io)
    if plan.kind is PlanKind.LEARNING:  # the rig prepare_learning blocks (on a scenario's built rig: learning_first)
        from ..sim.run import build_rig

        rig_scenario = _rig_scenario(plan)
        base = build_rig(rig_scenario, rig) if rig_scenario is not None else rig
        expected = prepare_learning(base, plan.scenario).rig_base
    else:
        expected = rig
    if (plan.rig_base or default_rig()) != (expected or default_rig()):
        where = f"io.rig = {plan.io.rig!r}" if plan.io.rig else "the paper's rig (io.rig is empty)"
        raise ParameterError(f"plan.rig_base: not the rig of the plan's io ({where}); a run on a rig runs on the rig "
                             "its I/O configuration names: prepare the plan with rig=load_rig(io.rig)")


def _rig_scenario(plan):
    """The scenario whose rig a learning plan learns on (its description's :data:`RIG_SCENARIO`), or None."""
    table = plan.description.get(RIG_SCENARIO)
    if table is None:
        return None
    from ..sim.scenario import scenario_from_dict

    return scenario_from_dict(table, path=f"plan.description.{RIG_SCENARIO}")


def _play_loop(plan, out: RunOutput) -> RunReport:
    """A closed-loop or learning plan through the runtime: its controller is the step source."""
    from ..sim.instance import instantiate
    from ..sim.plan import PlanKind
    from ..sim.run import learned_calibration
    from ..sim.scenario import scenario_to_dict
    from .results import result_from_log

    io, scenario = plan.io, plan.scenario
    learning = plan.kind is PlanKind.LEARNING
    if learning and scenario.mode.value == "position":
        raise ParameterError(f"scenario {scenario.name!r}: the deadband calibration is a force scenario on a "
                             "blocked rod")
    rig_scenario = _rig_scenario(plan) if learning else None
    prediction = None if learning else out.prediction
    setup = instantiate(plan)
    ctrl = setup.controller
    fault_index, code_index = _fault_indices(ctrl)
    source = StepSource(ctrl.obj.step_array, ctrl.state, setup.arrays.ref, ctrl.record, fault_index, code_index,
                        _tracked_reference(scenario.mode))
    desc = RunDescription(scenario.name, scenario.mode.value, scenario.controller.value,
                          "calibrate" if learning else "run",
                          meta={"scenario": scenario_to_dict(scenario), "learning": learning},
                          summary={"metrics_start": scenario.metrics_start})

    def make_result(names, table, rt_meta, truth):
        return result_from_log(setup, names, table, rt_meta, truth=truth)

    def metrics(result, outcome) -> dict[str, Any]:
        if not outcome.completed or learning:
            return {}
        m = _metrics(result, scenario)
        if prediction is None:
            return {"metrics": m}
        return {"metrics": m, "prediction": prediction_comparison(prediction, scenario, m)}

    report = _play_source(setup, source, desc, io, RunContext(setup, learning, rig_scenario, io.rig), make_result,
                          out, summarise=metrics)
    if learning and report.outcome.completed and report.outcome.trip is None:
        report.calibration = learned_calibration(setup)
    return report


def _play_source(setup, source: StepSource, desc: RunDescription, io: IoConfig, context: RunContext,
                 make_result: Callable[..., Any], out: RunOutput,
                 summarise: Callable[[Any, LoopOutcome], dict[str, Any]] | None = None,
                 explain_trip: Callable[[Trip], Trip] | None = None) -> RunReport:
    """Run ``source`` through the runtime on the backend of ``io``: the part every run of :func:`play` shares.

    Checks every output file first (nothing stops a rig run at its end because a file
    exists), builds the backend for ``context``, the pacer and the recorder, runs the
    :class:`~pneuservo.rt.loop.Runtime` (the valves end at 5 V however it ends), then
    writes the files and sends the feed's outcome.

    Parameters
    ----------
    setup : RunSetup
        The run's set-up (rig, control period; a simulated backend's plant via ``context``).
    source : StepSource
        What computes the commands.
    desc : RunDescription
        Names, mode and metadata of the run.
    io : IoConfig
        The ``[io]`` table.
    context : RunContext
        What a simulated backend builds its plant from.
    make_result : callable
        ``make_result(names, table, rt_metadata, truth)``: the log as a
        :class:`~pneuservo.sim.result.SimResult`.
    out : RunOutput
        Where the files go (:func:`play`).
    summarise : callable, optional
        ``summarise(result, outcome)``: extra summary entries (metrics).
    explain_trip : callable, optional
        ``explain_trip(trip)``: the trip as the run's own words say it (the step source's fault).
    """
    from ..files import check_output_dir, check_writable, remove_empty_folders, save_figure, write_json
    from .realtime import kernel_description
    from .status import lateness_figure, timing_statistics

    period = setup.rig.control_period
    stem = out.stem or desc.name
    overwrite, status, install_signals = out.overwrite, out.status, out.install_signals
    out_dir, log_interval, clock = out.dir, out.log_interval, out.clock
    paths = None
    if out_dir is not None:
        out_dir = check_output_dir(out_dir)
        paths = output_paths(out_dir, stem)
        for p in paths.values():  # all of them now: never stop a rig run because a file exists at the end
            check_writable(p, overwrite)
    backend = create_backend(io, context)
    strategy = resolve_strategy(io, backend)
    clock = clock if clock is not None else MonotonicClock()
    pacer = make_pacer(strategy, period, clock, io.timing.late_limit, io.timing.spin)
    columns = log_columns(source.record)
    n = source.n
    title = f"{desc.name} on {backend.name}"
    meta = {**desc.meta, "io": to_dict(io), "backend": backend.describe(), "kernel": kernel_description(),
            "period": period, "strategy": strategy}
    meta.setdefault("learning", False)
    feed = None
    # the folders this run makes for its log (deepest first): gone again if the rig never ran
    made = [] if paths is None else [q for q in paths["stream"].parents if not q.exists()]
    if paths is not None:
        names = [c for c, _ in columns]
        live = None
        if status:
            c = setup.rig.cylinder
            live = {"period": period, "mode": desc.mode, "a1": c.area_base, "a2": c.area_rod,
                    "f_atm": atmospheric_force(c.area_base, c.area_rod, setup.rig.supply.atmospheric_pressure),
                    "columns": {name: names.index(name) for name in ("k", "ref", "x_meas", "p1_meas", "p2_meas",
                                                                     "u1_cmd", "u2_cmd", "missed", "safe")},
                    "title": title, "duration": n * period}
        feed = _feed_settings(io, desc, setup, backend, n, period) if io.feed.enabled else None
        recorder = StreamRecorder(columns, source.record_index, paths["stream"], meta, overwrite,
                                  capacity=min(1 << 16, max(1 << 12, n + 64)), interval=log_interval, status=live,
                                  feed=feed)
    else:
        recorder = MemoryRecorder(columns, source.record_index, n + int(io.safety.post_fault_time / period) + 8)
    runtime = Runtime(backend, source.step, source.state, source.ref, period, io.safety, io.timing,
                      pacer, recorder, clock, source.fault_index, source.code_index, source.tracked_ref,
                      install_signals)
    try:
        outcome = runtime.run()
    except ParameterError:
        # the rig never ran (a missing vendor package, a channel the device refused): the log
        # the writer had opened holds no row; removed, so that the corrected command is not
        # refused for it ("already exists")
        if paths is not None and not recorder.close().get("rows"):
            paths["stream"].unlink(missing_ok=True)
            remove_empty_folders(made)
        raise
    finally:
        log_info = recorder.close()
    if outcome.trip is not None and explain_trip is not None:
        outcome.trip = explain_trip(outcome.trip)
    stops = log_info.get("stop_requests") or []
    if outcome.trip is not None and outcome.trip.reason is TripReason.OPERATOR_STOP and stops:
        # who pressed Stop, as the view saw them (its page's address and browser), in the log and the summary
        outcome.trip = dataclasses.replace(outcome.trip, message=f"{outcome.trip.message} (pressed by {stops[0]['by']}, "
                                                                 f"view at {stops[0]['from']})")
    table = recorder.rows()
    timing = timing_statistics({name: table[:, recorder.names.index(name)] for name in
                                ("late", "read_time", "step_time", "write_time")}, outcome.periods, outcome.misses)
    summary = {"title": title, "scenario": desc.name, "backend": backend.name,
               "strategy": strategy, "samples": outcome.samples, "periods": outcome.periods,
               "duration_s": outcome.duration_s, "completed": outcome.completed, "exit_code": outcome.exit_code,
               "message": outcome.message, "trip": outcome.trip.to_dict() if outcome.trip else None,
               "timeouts": outcome.timeouts, "link_faults": outcome.link_faults, "safe_calls": outcome.safe_calls,
               "safe_confirmed": outcome.safe_confirmed, "safe_failures": list(outcome.safe_failures),
               "timing": timing, "rt_settings": [r.line() for r in outcome.rt_settings], "log": log_info,
               "backend_stats": outcome.backend_stats, **desc.summary}
    if outcome.error:
        summary["error"] = outcome.error
    result = None
    if len(table):
        rt_meta = {**meta, **{k: summary[k] for k in ("trip", "timing", "rt_settings", "log", "backend_stats",
                                                       "completed", "samples", "periods", "message",
                                                       "safe_confirmed", "safe_failures")}}
        result = make_result(recorder.names, table, rt_meta, backend.caps.truth)
        if summarise is not None:
            summary.update(summarise(result, outcome))
    report = RunReport(result, outcome, [], summary, setup=setup)
    if paths is not None and result is None and not outcome.completed:
        # the rig never ran a period (no plant server, a refused session): a log without a row and a summary
        # of NaNs would only look like a run; the message and the exit code say what happened
        paths["stream"].unlink(missing_ok=True)
        remove_empty_folders(made)
    elif paths is not None:
        report.files.append(paths["stream"])
        if result is not None:
            report.files.append(result.save(paths["result"], overwrite=overwrite))
            fig, _ = lateness_figure(result["late"], period, f"{summary['title']}: wake-up lateness ({strategy})")
            report.files.append(save_figure(fig, paths["lateness"], overwrite=overwrite))
        report.files.append(write_json(paths["summary"], summary, overwrite=overwrite))
    if feed is not None:
        from .feed import send_outcome

        send_outcome(io.feed.host, io.feed.port, feed["nonce"], {
            "message": report.message, "exit_code": report.exit_code, "completed": outcome.completed,
            "trip": summary["trip"], "samples": outcome.samples, "files": [str(p.resolve()) for p in report.files],
            "timing": timing, "error": summary.get("error", ""), "stop_requests": stops})
    return report


def _feed_settings(io: IoConfig, desc: RunDescription, setup, backend, n: int, period: float) -> dict[str, Any]:
    """What the log writer needs to send the live feed: where, how often, and the run's description."""
    from .feed import decimation_for, new_nonce

    c = setup.rig.cylinder
    hello = {"source": desc.source, "pid": os.getpid(), "title": f"{desc.name} on {backend.name}",
             "scenario": desc.name, "mode": desc.mode, "controller": desc.controller,
             "backend": backend.name, "truth": bool(backend.caps.truth), "period": period, "samples": n,
             "duration": n * period, "a1": c.area_base, "a2": c.area_rod,
             "f_atm": atmospheric_force(c.area_base, c.area_rod, setup.rig.supply.atmospheric_pressure),
             # the [io.safety] limits (m, Pa absolute), the reference lines of the view's charts
             "limits": {"x": [io.safety.x_min, io.safety.x_max], "p": [io.safety.p_min, io.safety.p_max]}}
    return {"host": io.feed.host, "port": io.feed.port, "nonce": new_nonce(),
            "decimation": decimation_for(io.feed.rate, period), "hello": hello}


def _metrics(result, scenario) -> dict[str, Any] | None:
    from ..sim.metrics import scenario_metrics

    try:
        return scenario_metrics(result, scenario)
    except (ValueError, KeyError, IndexError):  # a run too short or too gappy for a window
        return None


def replace_timing(io: IoConfig, **changes: Any) -> IoConfig:
    """``io`` with some ``[io.timing]`` fields changed (validated)."""
    return dataclasses.replace(io, timing=dataclasses.replace(io.timing, **changes))
