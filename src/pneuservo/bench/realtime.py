"""The real-time section of ``pneuservo bench`` (alone: ``pneuservo bench --only realtime``): :func:`bench_realtime`
returns its figures.

Each figure is a dict with the fields of :class:`pneuservo.bench.Measurement` (``name``,
``value``, ``unit``, ``description``, ``target``, ``direction``, ``details``); every one's
details hold the kernel (release, PREEMPT_RT or not), the machine and the load average
before and after, because on a shared machine the load moves these figures by orders of
magnitude. They are figures, never test assertions.

* lateness p50 / p99 / p99.9 / max and missed periods per 10,000 for each timing strategy
  (``sleep_spin``, ``sleep``, ``spin``) without and with the real-time settings, running
  the paper's controller against the ``sim`` backend paced at 1 kHz;
* loop overhead per period excluding I/O (a backend that answers at once), and the read,
  step and write times of the ``sim`` backend;
* HIL: UDP round trip p50 / p99 / p99.9 / max and lost packets per 10,000 against a plant
  server in another process (lockstep, the client paced at 1 kHz), and the misses of a
  client paced by a free-running server;
* the time from an injected fault to 5 V: in process (the fault's read to the end of the
  write of 5 V) and end to end through the HIL server (its NaN packet sent to its receipt
  of the 5 V command);
* the log writer's throughput (rows and bytes per second) and its longest block write;
* HIL tracking: the 1 Hz position run after a calibration, both through the free-running
  HIL server at 1 kHz, against the same pair in process (RMS ratio; full runs only).
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

import numpy as np

from ..constants import SAFE_COMMAND
from ..rt.config import BackendName, IoConfig, SafetyConfig, SimIo, TimingConfig, TimingStrategy, UdpIo, UdpMode
from ..rt.io import Capabilities, IOBackend, Sample
from .report import target_of

__all__ = ["bench_realtime", "bench_lateness", "bench_overhead", "bench_hil", "bench_logger", "bench_hil_tracking",
           "hil_tracking"]

#: never trip on timing: these runs measure it
_TOLERANT = SafetyConfig(max_consecutive_misses=1_000_000, max_miss_fraction=1.0, link_fault_limit=1_000_000)


def _machine() -> dict[str, Any]:
    from ..rt.realtime import kernel_description

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    except OSError:
        pass
    k = kernel_description()
    return {"cpu": cpu, "cpus": os.cpu_count(), "kernel": k["release"], "preempt_rt": k["preempt_rt"],
            "python": platform.python_version()}


def _m(name: str, value: float, unit: str, description: str, details: dict[str, Any], machine: dict[str, Any],
       load_before: list[float]) -> dict[str, Any]:
    target = target_of(name)
    return {"name": name, "value": float(value), "unit": unit, "description": description,
            "target": None if target is None else target[0], "direction": "" if target is None else target[2],
            "details": {**details, "machine": machine, "load_before": load_before,
                        "load_after": list(os.getloadavg())}}


class _InstantBackend(IOBackend):
    """A backend that answers at once (the loop's own overhead); optionally a NaN sample at ``fault_at``."""

    name = "instant"
    caps = Capabilities()

    def __init__(self, config, context=None, fault_at: int = -1):
        super().__init__(config, context)
        self.sample = Sample()
        self.fault_at = fault_at

    def open(self) -> None:
        pass

    def start(self, period: float) -> None:
        self.period = period

    def read(self, k: int) -> Sample:
        s = self.sample
        s.index, s.t = k, k * self.period
        s.x = math.nan if k == self.fault_at else 0.0254
        s.p1, s.p2 = 3.0e5, 2.5e5
        return s

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        return u1, u2

    def safe(self) -> None:
        pass


def _scenario(duration: float):
    from ..sim.scenario import Calibration, builtin_scenario

    return builtin_scenario("position_adaptive").replace(duration=duration, metrics_start=min(0.5, duration / 2),
                                                         calibration=Calibration.NONE)


def _runtime_run(setup, backend, io: IoConfig, strategy: str):
    """One Runtime run with an in-memory log; returns (outcome, table, column names)."""
    from ..rt.loop import Runtime
    from ..rt.recorder import MemoryRecorder, log_columns
    from ..rt.timing import MonotonicClock, make_pacer

    ctrl = setup.controller
    clock = MonotonicClock()
    pacer = make_pacer(strategy, setup.rig.control_period, clock, io.timing.late_limit, io.timing.spin)
    rec = MemoryRecorder(log_columns(ctrl.record), ctrl.record_index, setup.arrays.n_samples + 100)
    rt = Runtime(backend, ctrl.obj.step_array, ctrl.state, setup.arrays.ref, setup.rig.control_period, io.safety,
                 io.timing, pacer, rec, clock, install_signals=False)
    out = rt.run()
    return out, rec.rows(), rec.names


def _percentiles_us(v) -> dict[str, float]:
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)] * 1e6
    if not len(v):
        return {"p50": math.nan, "p99": math.nan, "p99.9": math.nan, "max": math.nan}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "p99.9": float(np.percentile(v, 99.9)), "max": float(v.max())}


def _start_hil_server(*args: str, timeout: float = 60.0) -> tuple[subprocess.Popen, int]:
    """Start ``pneuservo hil serve --port 0 ARGS`` in another process; returns it and its port."""
    proc = subprocess.Popen([sys.executable, "-m", "pneuservo", "hil", "serve", "--port", "0", *args],
                            stdout=subprocess.PIPE, text=True)
    end = time.monotonic() + timeout
    line = proc.stdout.readline()
    if "udp://" not in line or time.monotonic() > end:
        proc.kill()
        raise RuntimeError(f"the HIL server did not start: {line!r}")
    return proc, int(line.split("udp://", 1)[1].split()[0].rsplit(":", 1)[1])


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:  # pragma: no cover
        proc.kill()
        proc.wait()


def bench_lateness(duration: float, machine, say) -> list[dict[str, Any]]:
    """Lateness and misses of each strategy × real-time setting (sim backend paced at 1 kHz)."""
    from ..rt.backends.sim import SimBackend
    from ..rt.io import RunContext
    from ..sim.instance import instantiate
    from ..sim.plan import prepare

    out = []
    for strategy in ("sleep_spin", "sleep", "spin"):
        for realtime in (False, True):
            if strategy == "spin" and realtime:
                continue  # refused: RT throttling stalls a SCHED_FIFO spin (TimingConfig says why)
            name = f"rt_lateness_p99_{strategy}{'_rt' if realtime else ''}"
            say(name)
            load = list(os.getloadavg())
            io = IoConfig(sim=SimIo(realtime=True), safety=_TOLERANT,
                          timing=TimingConfig(strategy=TimingStrategy(strategy), realtime=realtime,
                                              cpu=(os.cpu_count() or 1) - 1 if realtime else -1))
            setup = instantiate(prepare(_scenario(duration)))
            backend = SimBackend(io, RunContext(setup))
            res, table, names = _runtime_run(setup, backend, io, strategy)
            col = {n: j for j, n in enumerate(names)}
            late = _percentiles_us(table[:, col["late"]])
            details = {"strategy": strategy, "realtime": realtime, "lateness_us": late,
                       "misses_per_10k": 1e4 * res.misses / max(res.periods, 1), "periods": res.periods,
                       "read_us": _percentiles_us(table[:, col["read_time"]]),
                       "step_us": _percentiles_us(table[:, col["step_time"]]),
                       "write_us": _percentiles_us(table[:, col["write_time"]]),
                       "rt_settings": [r.line() for r in res.rt_settings]}
            out.append(_m(name, late["p99"], "µs", f"p99 wake-up lateness, {strategy}"
                          f"{' + real-time settings' if realtime else ''} (sim backend, 1 kHz)", details, machine, load))
    return out


def bench_overhead(periods: int, machine) -> list[dict[str, Any]]:
    """Loop overhead per period excluding I/O; time from a NaN sample to the end of the 5 V write."""
    from ..sim.instance import instantiate
    from ..sim.plan import prepare

    load = list(os.getloadavg())
    io = IoConfig(safety=_TOLERANT, timing=TimingConfig(strategy=TimingStrategy.FREE))
    setup = instantiate(prepare(_scenario(periods * 1e-3)))
    res, table, names = _runtime_run(setup, _InstantBackend(io), io, "free")
    col = {n: j for j, n in enumerate(names)}
    io_time = float(np.mean(table[:, col["read_time"]]) + np.mean(table[:, col["write_time"]]))
    overhead = res.duration_s / max(res.samples, 1) - io_time
    step = _percentiles_us(table[:, col["step_time"]])
    out = [_m("rt_loop_overhead", overhead * 1e6, "µs", "loop time per period excluding read/write (controller, "
              "safety checks, log row, pacing bookkeeping)", {"periods": res.samples, "step_us": step}, machine, load)]
    load = list(os.getloadavg())
    fault_at = max(10, periods // 2)
    io2 = IoConfig(timing=TimingConfig(strategy=TimingStrategy.FREE))
    setup = instantiate(prepare(_scenario(periods * 1e-3)))
    res, table, names = _runtime_run(setup, _InstantBackend(io2, fault_at=fault_at), io2, "free")
    col = {n: j for j, n in enumerate(names)}
    row = int(np.nonzero(table[:, col["k"]] == fault_at)[0][0])
    dt = float(table[row, col["step_time"]] + table[row, col["write_time"]])
    out.append(_m("rt_fault_to_safe_in_process", dt / 1e-3, "periods", "a NaN sample's read to the end of the write of "
                  "5 V, in control periods (1 ms)", {"seconds": dt, "trip": res.trip.to_dict() if res.trip else None,
                                                     "u_after": [float(table[row, col["u1_cmd"]]),
                                                                 float(table[row, col["u2_cmd"]])]}, machine, load))
    return out


#: how long the first measurement of a HIL session may take to arrive, s (the server's start, not an exchange)
FIRST_SAMPLE_WAIT = 2.0


def _first_sample(backend) -> int:
    """Read the session's first measurement, each timed-out read retransmitting (as the loop's read does), for
    at most :data:`FIRST_SAMPLE_WAIT`; returns the reads that timed out first. A loaded machine may take the
    server longer than one timeout to send it: that is no round trip of the ones measured."""
    from ..rt.io import BackendError, SampleMissed

    end = time.monotonic() + FIRST_SAMPLE_WAIT
    missed = 0
    while True:
        try:
            backend.read(0)
            return missed
        except SampleMissed as exc:
            missed += 1
            if time.monotonic() >= end:
                raise BackendError(f"the HIL server sent no first measurement within {FIRST_SAMPLE_WAIT:g} s "
                                   f"({missed} reads timed out: {exc})") from None


def _ping_pong(backend, periods: int) -> tuple[np.ndarray, int]:
    """One command and its answer per 1 ms deadline; returns the round trips (s) and the unanswered count."""
    from ..rt.io import SampleMissed
    from ..rt.timing import MonotonicClock, SleepSpinPacer

    clock = MonotonicClock()
    backend.open()
    backend.start(1e-3)
    pacer = SleepSpinPacer(1_000_000, clock)
    rtt = np.full(periods, np.nan)
    lost = 0
    try:
        _first_sample(backend)
        pacer.start(clock.now_ns() + 1_000_000)
        k = 0
        for i in range(periods):
            k = pacer.wait(k) + 1
            t0 = clock.now_ns()
            backend.write(SAFE_COMMAND, SAFE_COMMAND)
            try:
                backend.read(k)
                rtt[i] = (clock.now_ns() - t0) * 1e-9
            except SampleMissed:
                lost += 1
    finally:
        backend.close()
    return rtt, lost


def bench_hil(duration: float, machine, say) -> list[dict[str, Any]]:
    """UDP round trip and loss (lockstep, paced client), free-running misses, fault to 5 V end to end."""
    from ..rt.backends.udp import UdpBackend
    from ..rt.io import RunContext
    from ..sim.instance import instantiate
    from ..sim.plan import prepare

    out = []
    say("HIL round trip (lockstep, paced at 1 kHz)")
    load = list(os.getloadavg())
    periods = int(round(duration * 1000))
    proc, port = _start_hil_server("--mode", "lockstep")
    try:
        io = IoConfig(backend=BackendName.UDP, udp=UdpIo(port=port, timeout=0.01))
        backend = UdpBackend(io, RunContext(instantiate(prepare(_scenario(duration)))))
        rtt, lost = _ping_pong(backend, periods)
    finally:
        _stop(proc)
    rtt_us = _percentiles_us(rtt)
    out.append(_m("rt_hil_rtt_p99", rtt_us["p99"], "µs", "UDP round trip over loopback: command sent to the plant "
                  "server's answer received (lockstep, one exchange per 1 ms period)",
                  {"rtt_us": rtt_us, "lost_per_10k": 1e4 * lost / periods, "periods": periods}, machine, load))
    out.append(_m("rt_hil_loss", 1e4 * lost / periods, "per 10k", "exchanges without an answer within 10 ms",
                  {"lost": lost, "periods": periods}, machine, load))

    say("HIL free-running (client paced by the plant) and fault to 5 V")
    load = list(os.getloadavg())
    with tempfile.TemporaryDirectory() as tmp:
        # a tolerant plant watchdog: a pause of the shared machine must not end the run before the fault
        proc, port = _start_hil_server("--mode", "free", "--test-hooks", "--log-dir", tmp, "--watchdog", "100")
        try:
            fault_at = int(duration * 1000 * 0.8)
            io = IoConfig(backend=BackendName.UDP, safety=_TOLERANT,
                          udp=UdpIo(port=port, mode=UdpMode.FREE, timeout=5e-3, faults=(f"nan@{fault_at}:0",)))
            setup = instantiate(prepare(_scenario(duration)))
            backend = UdpBackend(io, RunContext(setup))
            res, table, names = _runtime_run(setup, backend, io, "device")
        finally:
            _stop(proc)
        import json
        summaries = [json.loads(open(os.path.join(tmp, f)).read()) for f in sorted(os.listdir(tmp))]
    f2s = summaries[-1]["fault_to_safe_s"] if summaries else None
    out.append(_m("rt_hil_free_misses", 1e4 * res.misses / max(res.periods, 1), "per 10k",
                  "missed periods of a client paced by the free-running plant server",
                  {"periods": res.periods, "rtt_us": _percentiles_us(backend.round_trips())}, machine, load))
    out.append(_m("rt_fault_to_safe_hil", (f2s / 1e-3) if f2s is not None else math.nan, "periods",
                  "the plant server's NaN packet sent to its receipt of the 5 V command (free-running, 1 kHz)",
                  {"seconds": f2s, "server": summaries[-1] if summaries else None}, machine, load))
    return out


def bench_logger(rows: int, machine) -> list[dict[str, Any]]:
    """Rows and bytes per second the log writer process sustains; its longest block write."""
    from ..rt.recorder import StreamRecorder

    load = list(os.getloadavg())
    ncols = 60
    columns = [(f"c{j}", "-") for j in range(ncols - 27)]
    from ..rt.io import TRUTH_NAMES
    from ..rt.recorder import FIXED_COLUMNS

    columns = [*FIXED_COLUMNS, *((f"true_{n}", u) for n, u in TRUTH_NAMES), *columns]
    idx = np.arange(len(columns) - 27, dtype=np.int64)
    cstate = np.random.default_rng(0).random(len(idx))
    row, truth = np.zeros(19), np.zeros(8)
    with tempfile.TemporaryDirectory() as tmp:
        rec = StreamRecorder(columns, idx, os.path.join(tmp, "log.arrows"), {}, capacity=rows + 16, interval=0.1)
        rec.start()
        t0 = time.perf_counter()
        for k in range(rows):
            row[0] = k
            rec.commit(row, truth, cstate)
        t_commit = time.perf_counter() - t0
        info = rec.close()
        t_all = time.perf_counter() - t0
        size = os.path.getsize(os.path.join(tmp, "log.arrows"))
    return [_m("rt_logger_rows_per_s", rows / t_all, "rows/s", "log writer process: rows committed and streamed to "
               "disk per second (60 float64 columns)", {"bytes_per_s": size / t_all, "commit_us": t_commit / rows * 1e6,
                                                        "max_block_write_s": info.get("max_block_write_s"),
                                                        "lost": info.get("lost"), "rows": rows}, machine, load)]


def _short_learning(periods: float, frequencies: tuple[float, ...] | None = None):
    """The built-in deadband-learning scenario with ``periods`` periods per segment (and other frequencies)."""
    from ..sim.scenario import builtin_scenario

    learn = builtin_scenario("deadband_learning")
    ref = dataclasses.replace(learn.reference, lengths=(float(periods),),
                              frequencies=frequencies or learn.reference.frequencies)
    return learn.replace(reference=ref, duration=ref.segments()[-1].end, metrics_start=0.0)


def hil_tracking(learn, position, safety: SafetyConfig | None = None, timeout: float = 5e-3,
                 watchdog_periods: int = 50) -> dict[str, Any]:
    """Calibration ``learn`` then ``position``, through a free-running HIL server at real time and in process.

    The safety rules and the server's watchdog default to tolerant values: on a shared machine a
    pause of a few milliseconds happens every few seconds, and this measures tracking, not pauses.
    Returns the two RMS position errors (m), their ratio and both runs' reports.
    """
    from ..rt.session import RunOutput, learning_first, play, with_calibration
    from ..sim.execute import simulate
    from ..sim.metrics import scenario_metrics
    from ..sim.plan import prepare, prepare_learning
    from ..sim.run import build_rig

    cal_in = simulate(prepare_learning(build_rig(position), learn)).final.calibration
    rms_in = scenario_metrics(simulate(prepare(position, calibration=cal_in)), position)["rms_error"]
    safety = safety or SafetyConfig(max_consecutive_misses=50, max_miss_fraction=0.2, link_fault_limit=50)
    proc, port = _start_hil_server("--mode", "free", "--watchdog", str(watchdog_periods))
    try:
        io = IoConfig(backend=BackendName.UDP, safety=safety, udp=UdpIo(port=port, mode=UdpMode.FREE, timeout=timeout))
        plan = prepare(position, io=io, rig_defaults=False)
        learning = play(learning_first(plan, learn), RunOutput(install_signals=False))
        run = None
        if learning.calibration is not None:
            run = play(with_calibration(plan, learning.calibration), RunOutput(install_signals=False))
    finally:
        _stop(proc)
    rms_hil = (run.summary.get("metrics") or {}).get("rms_error", math.nan) if run is not None else math.nan
    return {"rms_in_process": rms_in, "rms_hil": rms_hil, "ratio": rms_hil / rms_in, "learning": learning, "run": run,
            "calibration_in_process": cal_in}


def bench_hil_tracking(machine, say, calibration_periods: float = 5.0, duration: float = 10.0) -> list[dict[str, Any]]:
    """Calibration then the 1 Hz position run, both through the free-running HIL server at 1 kHz, against in process."""
    from ..sim.scenario import Calibration, builtin_scenario

    say("HIL tracking: calibration + 1 Hz position run at 1 kHz")
    load = list(os.getloadavg())
    pos = builtin_scenario("position_adaptive").replace(duration=duration, calibration=Calibration.NONE)
    r = hil_tracking(_short_learning(calibration_periods), pos)
    learning, run = r["learning"], r["run"]
    return [_m("rt_hil_tracking_rms_ratio", r["ratio"], "-", "RMS position error through the free-running HIL "
               "server at 1 kHz / in process (calibration + 1 Hz run; within 10 %: 0.9-1.1)",
               {"rms_in_process_m": r["rms_in_process"], "rms_hil_m": r["rms_hil"],
                "calibration_exit": learning.exit_code, "run_exit": run.exit_code if run is not None else None,
                "misses": [learning.outcome.misses, run.outcome.misses if run is not None else None]},
               machine, load)]


def bench_realtime(quick: bool = False, progress: Callable[[str], Any] | None = None) -> list[dict[str, Any]]:
    """Every real-time figure (see the module docstring); ``quick``: 1 s runs, no HIL tracking run."""
    say = progress or (lambda name: None)
    machine = _machine()
    duration = 1.0 if quick else 10.0
    out: list[dict[str, Any]] = []
    out.extend(bench_lateness(duration, machine, say))
    say("loop overhead")
    out.extend(bench_overhead(2_000 if quick else 20_000, machine))
    out.extend(bench_hil(duration, machine, say))
    say("log writer throughput")
    out.extend(bench_logger(20_000 if quick else 200_000, machine))
    if not quick:
        out.extend(bench_hil_tracking(machine, say))
    return out
