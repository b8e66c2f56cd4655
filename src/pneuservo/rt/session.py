"""One run of a scenario on a rig through the runtime: assemble, run, write the files, report.

:func:`run_on_rig` is what ``pneuservo run SCENARIO --io io.toml`` does; :func:`calibrate_on_rig`
is ``pneuservo calibrate --io io.toml`` (the paper's deadband learning, §4.1, on the rig the
I/O configuration names). The controller, the reference table and (for the simulated
backends) the plant come from :func:`pneuservo.sim.run.prepare_run` /
:func:`~pneuservo.sim.run.prepare_learning`, so a run on the ``sim`` backend is the simulated
run of :func:`~pneuservo.sim.run.run_scenario`, sample for sample.

Both go through :func:`play_on_rig`, the part every run shares (files checked first, the
backend, the pacer, the recorder, the loop, the result, the files, the feed), with a
:class:`StepSource` saying what computes the commands: the controller here, a valve-command
programme's table in :mod:`pneuservo.rt.programme` (``pneuservo run PROGRAMME.toml``).

Files (in the folder the user chose, never over an existing file unless asked):
``<stem>.arrows`` (the Arrow IPC stream written while running), ``<stem>.parquet`` (the
:class:`~pneuservo.sim.result.SimResult`), ``<stem>_lateness.png`` and ``<stem>_summary.json``.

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
from .config import IoConfig, TimingStrategy
from .io import RunContext, create_backend
from .loop import LoopOutcome, Runtime
from .recorder import MemoryRecorder, StreamRecorder, log_columns
from .safety import Trip
from .timing import Clock, MonotonicClock, make_pacer

__all__ = ["RunReport", "StepSource", "RunDescription", "run_on_rig", "play_on_rig", "calibrate_on_rig",
           "resolve_strategy", "output_paths", "replace_timing", "load_prediction", "prediction_entry",
           "prediction_reference_warning", "prediction_comparison", "PREDICTION_SCHEMA"]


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
    if backend.caps.simulated and (backend.name == "sim" and not io.sim.realtime or backend.name == "plant"):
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

    A closed-loop run's source is its controller (:func:`run_on_rig`); a valve-command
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


def run_on_rig(scenario, io: IoConfig, calibration=None, out_dir: str | Path | None = None, overwrite: bool = False,
               status: bool = False, learning: bool = False, rig_scenario=None, stem: str | None = None,
               clock: Clock | None = None, install_signals: bool = True, log_interval: float = 0.1,
               prediction: dict[str, Any] | None = None) -> RunReport:
    """Run ``scenario`` on the rig of ``io``; the valves end at 5 V however the run ends.

    Parameters
    ----------
    scenario : Scenario
        What to run (position, force or learning scenario).
    io : IoConfig
        The ``[io]`` table.
    calibration : DeadbandCalibration, optional
        Deadband for the paper's controller.
    out_dir : path, optional
        Folder for the files (None: nothing is written; the log stays in memory).
    overwrite : bool
        Replace existing files.
    status : bool
        Draw the live status line (from the log writer's process; needs ``out_dir``).
    learning : bool
        ``scenario`` is the deadband-learning calibration (:func:`pneuservo.sim.run.prepare_learning`).
    rig_scenario : Scenario, optional
        With ``learning``: the scenario whose rig the calibration learns on.
    stem : str, optional
        File name stem (default: the scenario's name).
    clock : Clock, optional
        Injected clock (tests).
    install_signals : bool
        Handle SIGINT/SIGTERM (main thread only).
    log_interval : float
        How often the log writer drains the ring, s.
    prediction : dict, optional
        A prediction of ``pneuservo tune`` (:func:`load_prediction`): the summary's
        ``prediction`` entry compares the measured RMS error with it (:func:`prediction_comparison`).
    """
    from ..plant import load_rig
    from ..sim.run import build_rig, learned_calibration, prepare_learning, prepare_run
    from ..sim.scenario import scenario_to_dict
    from .results import result_from_log

    rig_base = load_rig(io.rig) if io.rig else None
    if learning:
        base = build_rig(rig_scenario, rig_base) if rig_scenario is not None else rig_base
        setup = prepare_learning(base, scenario)
    else:
        setup = prepare_run(scenario, calibration, rig_base)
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

    report = play_on_rig(setup, source, desc, io, RunContext(setup, learning, rig_scenario, io.rig), make_result,
                         out_dir, overwrite, status, stem, clock, install_signals, log_interval, summarise=metrics)
    if learning and report.outcome.completed and report.outcome.trip is None:
        report.calibration = learned_calibration(setup)
    return report


def play_on_rig(setup, source: StepSource, desc: RunDescription, io: IoConfig, context: RunContext,
                make_result: Callable[..., Any], out_dir: str | Path | None = None, overwrite: bool = False,
                status: bool = False, stem: str | None = None, clock: Clock | None = None,
                install_signals: bool = True, log_interval: float = 0.1,
                summarise: Callable[[Any, LoopOutcome], dict[str, Any]] | None = None,
                explain_trip: Callable[[Trip], Trip] | None = None) -> RunReport:
    """Run ``source`` through the runtime on the backend of ``io``: the part every run shares.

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
    summarise : callable, optional
        ``summarise(result, outcome)``: extra summary entries (metrics).
    explain_trip : callable, optional
        ``explain_trip(trip)``: the trip as the run's own words say it (the step source's fault).

    The other parameters are those of :func:`run_on_rig`.
    """
    from ..files import check_output_dir, check_writable, save_figure, write_json
    from .realtime import kernel_description
    from .status import lateness_figure, timing_statistics

    period = setup.rig.control_period
    stem = stem or desc.name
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
    if paths is not None:
        names = [c for c, _ in columns]
        live = None
        if status:
            c = setup.rig.cylinder
            live = {"period": period, "mode": desc.mode, "a1": c.area_base, "a2": c.area_rod,
                    "f_atm": setup.rig.supply.atmospheric_pressure * (c.area_base - c.area_rod),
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
        raise
    finally:
        log_info = recorder.close()
    if outcome.trip is not None and explain_trip is not None:
        outcome.trip = explain_trip(outcome.trip)
    table = recorder.rows()
    timing = timing_statistics({name: table[:, recorder.names.index(name)] for name in
                                ("late", "read_time", "step_time", "write_time")}, outcome.periods, outcome.misses)
    summary = {"title": title, "scenario": desc.name, "backend": backend.name,
               "strategy": strategy, "samples": outcome.samples, "periods": outcome.periods,
               "duration_s": outcome.duration_s, "completed": outcome.completed, "exit_code": outcome.exit_code,
               "message": outcome.message, "trip": outcome.trip.to_dict() if outcome.trip else None,
               "timeouts": outcome.timeouts, "link_faults": outcome.link_faults, "safe_calls": outcome.safe_calls,
               "timing": timing, "rt_settings": [r.line() for r in outcome.rt_settings], "log": log_info,
               "backend_stats": outcome.backend_stats, **desc.summary}
    if outcome.error:
        summary["error"] = outcome.error
    result = None
    if len(table):
        rt_meta = {**meta, **{k: summary[k] for k in ("trip", "timing", "rt_settings", "log", "backend_stats",
                                                       "completed", "samples", "periods", "message")}}
        result = make_result(recorder.names, table, rt_meta, backend.caps.truth)
        if summarise is not None:
            summary.update(summarise(result, outcome))
    report = RunReport(result, outcome, [], summary, setup=setup)
    if paths is not None:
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
            "timing": timing, "error": summary.get("error", "")})
    return report


def _feed_settings(io: IoConfig, desc: RunDescription, setup, backend, n: int, period: float) -> dict[str, Any]:
    """What the log writer needs to send the live feed: where, how often, and the run's description."""
    from .feed import decimation_for, new_nonce

    c = setup.rig.cylinder
    hello = {"source": desc.source, "pid": os.getpid(), "title": f"{desc.name} on {backend.name}",
             "scenario": desc.name, "mode": desc.mode, "controller": desc.controller,
             "backend": backend.name, "truth": bool(backend.caps.truth), "period": period, "samples": n,
             "duration": n * period, "a1": c.area_base, "a2": c.area_rod,
             "f_atm": setup.rig.supply.atmospheric_pressure * (c.area_base - c.area_rod)}
    return {"host": io.feed.host, "port": io.feed.port, "nonce": new_nonce(),
            "decimation": decimation_for(io.feed.rate, period), "hello": hello}


def _metrics(result, scenario) -> dict[str, Any] | None:
    from ..sim.metrics import scenario_metrics

    try:
        return scenario_metrics(result, scenario)
    except (ValueError, KeyError, IndexError):  # a run too short or too gappy for a window
        return None


def calibrate_on_rig(io: IoConfig, out_dir: str | Path | None = None, stem: str = "deadband_learning",
                     overwrite: bool = False, status: bool = False, scenario=None, rig_scenario=None,
                     clock: Clock | None = None, install_signals: bool = True) -> RunReport:
    """The paper's deadband learning (§4.1, the built-in ``deadband_learning`` scenario) through the runtime.

    On a real rig the rod must be clamped at mid-stroke first (the calibration is a force
    experiment on a blocked rod). ``report.calibration`` holds the learned deadband when the
    run completed without a trip, whether or not it converged: judge it with
    :func:`pneuservo.sim.run.learning_problems` (``report.result``, ``scenario``) before saving it,
    as ``pneuservo calibrate --io`` does (docs/realtime.md).
    """
    from ..sim.scenario import builtin_scenario

    sc = scenario if scenario is not None else builtin_scenario("deadband_learning")
    if sc.mode.value == "position":
        raise ParameterError(f"scenario {sc.name!r}: the deadband calibration is a force scenario on a blocked rod")
    return run_on_rig(sc, io, None, out_dir, overwrite, status, learning=True, rig_scenario=rig_scenario, stem=stem,
                      clock=clock, install_signals=install_signals)


#: the ``schema`` of the prediction file ``pneuservo tune`` writes beside its gains (``prediction.json``)
PREDICTION_SCHEMA = "pneuservo.prediction"
_RANGES = ("rms_error_mm", "chatter_v", "saturation")  # predicted figures: {"fitted", "low", "high"} each


def _prediction_range(value: Any, where: str) -> dict[str, float | None]:
    """``{"fitted", "low", "high"}``: numbers >= 0, or None where the predicting runs failed (JSON null)."""
    if not isinstance(value, dict):
        raise ParameterError(f"{where}: expected an object with fitted, low, high")
    out: dict[str, float | None] = {}
    for key in ("fitted", "low", "high"):
        if key not in value:
            raise ParameterError(f"{where}: missing key {key!r}")
        v = value[key]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0):
            raise ParameterError(f"{where}.{key} = {v!r}: expected a finite number >= 0 (or null: a failed run)")
        out[key] = None if v is None else float(v)
    if out["low"] is not None and out["high"] is not None and not out["low"] <= out["high"]:
        raise ParameterError(f"{where}: low = {out['low']!r} lies above high = {out['high']!r}")
    return out


def _prediction_scenarios(value: Any, where: str) -> dict[str, dict[str, Any]]:
    if value is None and where == "shipped_scenarios":  # a study without the shipped gains' runs
        return {}
    if not isinstance(value, dict):
        raise ParameterError(f"{where}: expected an object of scenario name -> predicted figures")
    out = {}
    for name, entry in value.items():
        w = f"{where}.{name}"
        if not isinstance(entry, dict):
            raise ParameterError(f"{w}: expected an object with rms_error_mm, chatter_v, amplitude_m, offset_m")
        if "rms_error_mm" not in entry:
            raise ParameterError(f"{w}: missing key 'rms_error_mm'")
        e: dict[str, Any] = {k: _prediction_range(entry[k], f"{w}.{k}") for k in _RANGES if k in entry}
        for key in ("amplitude_m", "offset_m"):  # null: a reference without one
            v = entry.get(key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
                raise ParameterError(f"{w}.{key} = {v!r}: expected a finite number of metres (or null)")
            e[key] = None if v is None else float(v)
        out[str(name)] = e
    return out


def load_prediction(path: str | Path, controller: str | None = None) -> dict[str, Any]:
    """Read and check the prediction file ``pneuservo tune`` writes beside its gains (``prediction.json``).

    Layout (JSON)::

        {"schema": "pneuservo.prediction", "schema_version": 1, "controller": "apc", "rigs": 5,
         "scenarios": {"position_adaptive": {"rms_error_mm": {"fitted": 0.38, "low": 0.30, "high": 0.55},
                                             "chatter_v": {...}, "amplitude_m": 0.019, "offset_m": 0.0254}},
         "shipped_scenarios": {... the same, for the shipped gains ...}}

    ``scenarios`` holds the tuned gains' predicted figures on the fitted rig and their range
    over the ``rigs`` rigs of the study (``saturation`` as well); a figure is null where its
    runs failed; ``chatter_v``, ``saturation``, ``amplitude_m``, ``offset_m`` and
    ``shipped_scenarios`` may be missing or null, other keys are ignored. ``controller`` (the gains file's) must match the
    prediction's.

    Raises
    ------
    ParameterError
        The file is missing, not JSON or not a prediction (one line naming the file and the key).
    """
    import json

    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"--prediction {p}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(f"prediction {p}: not a readable JSON file ({str(exc).splitlines()[0]})") from None
    try:
        if not isinstance(data, dict) or data.get("schema") != PREDICTION_SCHEMA:
            got = data.get("schema") if isinstance(data, dict) else type(data).__name__
            raise ParameterError(f"schema = {got!r}: expected {PREDICTION_SCHEMA!r} (the prediction.json of "
                                 "pneuservo tune)")
        version = data.get("schema_version")
        if isinstance(version, bool) or version != 1:
            raise ParameterError(f"schema_version = {version!r}: this pneuservo reads version 1")
        ctrl = data.get("controller")
        if not isinstance(ctrl, str) or not ctrl:
            raise ParameterError(f"controller = {ctrl!r}: expected the controller's name (apc, pid, ...)")
        rigs = data.get("rigs", 1)
        if isinstance(rigs, bool) or not isinstance(rigs, int) or rigs < 1:
            raise ParameterError(f"rigs = {rigs!r}: expected a whole number >= 1")
        if "scenarios" not in data:
            raise ParameterError("missing key 'scenarios'")
        out = {"path": str(p), "controller": ctrl, "rigs": rigs,
               "scenarios": _prediction_scenarios(data["scenarios"], "scenarios"),
               "shipped_scenarios": _prediction_scenarios(data.get("shipped_scenarios", {}), "shipped_scenarios")}
    except ParameterError as exc:
        raise ParameterError(f"prediction {p}: {exc}") from None
    if controller is not None and controller != ctrl:
        raise ParameterError(f"prediction {p}: controller = {ctrl!r}, but the gains are for {controller!r}; the "
                             "prediction belongs to other gains")
    return out


def prediction_entry(prediction: dict[str, Any], scenario) -> dict[str, Any] | None:
    """The predicted figures of ``scenario`` (matched by its name, as ``pneuservo tune`` names its scenarios), or None."""
    return prediction["scenarios"].get(scenario.name)


def _mm(value_m: float) -> str:
    return f"{value_m * 1e3:.3f} mm"


def prediction_reference_warning(prediction: dict[str, Any], scenario) -> str | None:
    """A one-line warning when ``scenario``'s reference amplitude or offset differ from the prediction's, or None."""
    entry = prediction_entry(prediction, scenario)
    if entry is None:
        return None
    ref = scenario.reference
    differs = []
    for key, attr in (("amplitude_m", "amplitude"), ("offset_m", "offset")):
        want, have = entry.get(key), getattr(ref, attr, None)
        if want is not None and have is not None and not abs(have - want) <= 1e-9 + 1e-6 * abs(want):
            differs.append(f"{attr} {_mm(have)} (predicted for {_mm(want)})")
    if not differs:
        return None
    return (f"warning: scenario {scenario.name!r} runs with reference {', '.join(differs)}: the prediction "
            f"{prediction['path']} is for another reference, the comparison may not hold")


def _fmt(v: float) -> str:
    return f"{v:.2f}" if v >= 0.1 else f"{v:.3g}"


def prediction_comparison(prediction: dict[str, Any], scenario, metrics: dict[str, Any] | None) -> dict[str, Any]:
    """The measured RMS error of a run of ``scenario`` against the prediction (the summary's ``prediction`` entry).

    Returns a dict with ``file``, ``scenario``, ``found``, and when found ``predicted``
    (the tuned gains' figures), ``shipped`` (the shipped gains', if predicted),
    ``measured_rms_error_mm``, ``verdict`` (``inside``, ``above``, ``below``; None without a
    measurement) and ``line``, the one line the command prints.
    """
    name = scenario.name
    out: dict[str, Any] = {"file": prediction["path"], "scenario": name}
    entry = prediction_entry(prediction, scenario)
    if entry is None:
        names = ", ".join(sorted(prediction["scenarios"])) or "none"
        out.update(found=False, line=f"prediction {prediction['path']}: no prediction for scenario {name!r} "
                   f"(it predicts {names}); no comparison")
        return out
    r = entry["rms_error_mm"]
    out.update(found=True, predicted=entry, shipped=prediction["shipped_scenarios"].get(name),
               rigs=prediction["rigs"], warning=prediction_reference_warning(prediction, scenario))
    low, high, fitted = r["low"], r["high"], r["fitted"]
    fit = f"fitted rig {_fmt(fitted)} mm" if fitted is not None else "the fitted rig's run failed"
    rms = None if not metrics or metrics.get("unit") != "m" else metrics.get("rms_error")
    if low is None:
        out.update(measured_rms_error_mm=None if rms is None else float(rms) * 1e3, verdict=None,
                   line=f"prediction {prediction['path']}: every predicting run of scenario {name!r} failed; no "
                        "predicted range to compare with")
        return out
    # high null: a rig of the set failed (an unbounded error), so the range is open above
    if high is None:
        rng = f"{_fmt(low)} mm or more ({fit})"
    elif high == low:  # a prediction on one rig: no range
        rng = f"{_fmt(low)} mm (one rig, no range: tune --robust gives one)"
    else:
        rng = f"{_fmt(low)}-{_fmt(high)} mm ({fit})"
    if rms is None or not np.isfinite(rms):
        out.update(measured_rms_error_mm=None, verdict=None,
                   line=f"no measured RMS error (the run is too short for its metrics window): no comparison with "
                        f"the predicted {rng}")
        return out
    mm = float(rms) * 1e3
    out["measured_rms_error_mm"] = mm
    head = f"measured {_fmt(mm)} mm RMS"
    slack = 1e-9 * mm  # the same run repeated: equal up to rounding, not outside
    if high is not None and mm > high + slack:
        out["verdict"] = "above"
        out["line"] = (f"{head}: ABOVE the predicted {rng}: the model of the rig misses something; tune on the rig "
                       "(tune --io, docs/tuning.md)")
    elif mm < low - slack:
        out["verdict"] = "below"
        out["line"] = f"{head}: below the predicted {rng}: the rig tracks better than its model predicts"
    else:
        out["verdict"] = "inside"
        out["line"] = f"{head}: inside the predicted {rng}"
    return out


def replace_timing(io: IoConfig, **changes: Any) -> IoConfig:
    """``io`` with some ``[io.timing]`` fields changed (validated)."""
    return dataclasses.replace(io, timing=dataclasses.replace(io.timing, **changes))
