"""Benchmarks against the project's targets (``pneuservo bench``, ``bench/bench_all.py``; README "Speed").

Each ``bench_*`` function measures one figure and returns it as a :class:`Measurement`
(value, unit, target, direction); :func:`run_benchmarks` runs them all and returns a
:class:`BenchReport` (a Rich table via :meth:`BenchReport.table`, JSON via
:meth:`BenchReport.to_json`). Timings are the best of a few repeats (the least disturbed
by other load); the machine load (``os.getloadavg``) is recorded before and after, since
on a shared machine it changes the figures.

What is measured
----------------
* plant substep: one RK4 substep of the rig (``rig_step`` with 10 substeps per call,
  both valves open), ns;
* controller step: ``AdaptiveController.step`` from Python (µs) and ``apc_step`` inside
  a compiled loop (ns);
* closed loop: real-time factor of the 10 s, 1 Hz position scenario
  (``position_adaptive`` with a learned deadband passed in; plant 10 kHz, control
  1 kHz), for the compiled loop alone and for the whole ``run_scenario`` (assembly,
  loop, result, no metrics);
* batch: simulated seconds per wall second, of the compiled loops alone on one core
  (vectorised blocks of 8 runs and one run at a time) and of
  :func:`pneuservo.sim.batch.run_batch` (set-up and metrics included) with 1 and 2
  worker processes, vectorised (the default) and not;
* plant compile: a fresh process with an empty cache compiling ``rig_advance_sample``, then
  its time per 1 ms sample (full runs only; the figure to compare kernel layouts with);
* cold start: a fresh process with an empty ``NUMBA_CACHE_DIR`` running the scenario
  once (all compilation included); warm start: the same process command once the cache
  is filled; ``pneuservo --help``: a fresh process;
* memory: peak resident memory of a fresh process running a 1000-run batch without
  traces (the parent plus its largest worker), and the traced Python peak.

The compiled driver loops here are compiled on each call (``njit`` without ``cache``),
so a benchmark can never run against a stale cached caller.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

__all__ = ["Measurement", "BenchReport", "TARGETS", "run_benchmarks", "bench_plant_substep",
           "bench_controller", "bench_closed_loop", "bench_batch", "bench_start", "bench_warm_start", "bench_help",
           "bench_memory", "bench_plant_compile"]

#: the targets (README, docs/performance.md): name → (target, unit, ">=" or "<=")
TARGETS: dict[str, tuple[float, str, str]] = {
    "closed_loop_rtf_kernel": (600.0, "× real time", ">="),
    "closed_loop_rtf_run_scenario": (600.0, "× real time", ">="),
    "batch_2_cores": (3000.0, "sim s / wall s", ">="),
    "cold_start": (5.0, "s", "<="),
    "warm_start": (1.0, "s", "<="),
    "help": (1.0, "s", "<="),
    "memory_1000_runs": (1024.0, "MB", "<="),
}


@dataclass
class Measurement:
    """One benchmark figure; ``margin`` ≥ 1 means the target is met."""

    name: str
    value: float
    unit: str
    description: str
    target: float | None = None
    direction: str = ""
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def margin(self) -> float | None:
        """measured / target for a "≥" target, target / measured for a "≤" one."""
        if self.target is None or not math.isfinite(self.value) or self.value <= 0:
            return None
        return self.value / self.target if self.direction == ">=" else self.target / self.value

    @property
    def met(self) -> bool | None:
        m = self.margin
        return None if m is None else m >= 1.0


def _m(name: str, value: float, unit: str, description: str, **details: Any) -> Measurement:
    target = TARGETS.get(name)
    if target is None:
        return Measurement(name, float(value), unit, description, details=details)
    return Measurement(name, float(value), unit, description, target[0], target[2], details)


def _best(fn: Callable[[], Any], repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


# --------------------------------------------------------------------------- in-process figures


def bench_plant_substep(n_samples: int = 20_000, repeats: int = 5) -> Measurement:
    """ns per RK4 substep (``rig_step`` with the rig's substeps per call, both valves open)."""
    import numba

    from .layouts import RigState
    from .plant import Rig, default_rig, rig_step

    @numba.njit
    def drive(x, inp, p, h, n_sub, n):
        for k in range(n):
            rig_step(k * h * n_sub, x, inp, p, h, n_sub)

    rig = Rig(default_rig())
    inp = rig.inputs(6.2, 3.9)
    x0 = rig.initial_state(p1=300e3, p2=250e3)
    x0[RigState.Z1], x0[RigState.Z2] = 1.2, -1.1
    x = x0.copy()
    drive(x, inp, rig.p, rig.h, rig.n_sub, 2)

    def run():
        x[:] = x0
        drive(x, inp, rig.p, rig.h, rig.n_sub, n_samples)

    t = _best(run, repeats)
    return _m("plant_substep", t / (n_samples * rig.n_sub) * 1e9, "ns", "one RK4 substep of the rig (10 per 1 ms sample)")


def bench_controller(n_python: int = 50_000, n_compiled: int = 500_000, repeats: int = 5) -> list[Measurement]:
    """The paper's controller step from Python (µs) and inside a compiled loop (ns)."""
    import numba
    import numpy as np

    from .control import AdaptiveController, apc_step
    from .layouts import N_REF, Ref

    @numba.njit
    def drive(state, params, n, stroke):
        meas = np.zeros(4)
        ref = np.zeros(N_REF)
        out = np.zeros(2)
        acc = 0.0
        for k in range(n):
            t = k * 1e-3
            meas[0] = t
            meas[1] = 0.5 * stroke + 0.01 * math.sin(6.283 * t)
            meas[2] = 3.0e5 + 2.0e4 * math.sin(12.0 * t)
            meas[3] = 2.8e5
            ref[Ref.X_D] = 0.5 * stroke
            apc_step(state, params, meas, ref, out)
            acc += out[0]
        return acc

    ctrl = AdaptiveController()
    L = ctrl.cylinder.stroke
    xs = [0.5 * L + 0.01 * math.sin(6.283 * k * 1e-3) for k in range(1000)]
    step = ctrl.step
    for k in range(1000):
        step(k * 1e-3, xs[k], 3e5, 2.8e5, 0.5 * L)

    def py():
        for k in range(n_python):
            step(k * 1e-3, xs[k % 1000], 3e5, 2.8e5, 0.5 * L)

    t_py = _best(py, repeats) / n_python
    ctrl.reset()
    drive(ctrl.state, ctrl.params, 10, L)
    t_c = _best(lambda: drive(ctrl.state, ctrl.params, n_compiled, L), repeats) / n_compiled
    return [_m("controller_step_python", t_py * 1e6, "µs", "AdaptiveController.step() called from Python"),
            _m("controller_step_compiled", t_c * 1e9, "ns", "apc_step inside a compiled loop")]


def _nominal_calibration():
    from .sim.run import learn_deadband

    cal, _ = learn_deadband()
    return cal


def bench_closed_loop(duration: float = 10.0, repeats: int = 3, calibration: Any = "learn") -> list[Measurement]:
    """Real-time factor of the 1 Hz position scenario: compiled loop alone, whole run_scenario.

    ``calibration``: a DeadbandCalibration, ``"learn"`` (learn one on the nominal rig first)
    or None (the controller's initial deadband guess).
    """
    from .sim.closed_loop import run_kernel_loop
    from .sim.run import prepare_run, run_scenario
    from .sim.scenario import Calibration, builtin_scenario

    cal = _nominal_calibration() if isinstance(calibration, str) else calibration
    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=duration,
                                                       metrics_start=min(5.0, duration / 2))
    run_scenario(sc, calibration=cal)  # compile / load
    best_k = math.inf
    for _ in range(repeats):
        setup = prepare_run(sc, cal)
        c = setup.controller
        t0 = time.perf_counter()
        run_kernel_loop(setup.arrays, c.kind, c.state, c.params, c.record_index)
        best_k = min(best_k, time.perf_counter() - t0)
    best_r = _best(lambda: run_scenario(sc, calibration=cal), repeats)
    n = int(round(duration / 1e-3))
    return [
        _m("closed_loop_rtf_kernel", duration / best_k, "× real time",
           f"compiled loop, {duration:g} s 1 Hz position scenario, plant 10 kHz, control 1 kHz",
           us_per_sample=best_k / n * 1e6),
        _m("closed_loop_rtf_run_scenario", duration / best_r, "× real time",
           "whole run_scenario (assembly + loop + result)", us_per_sample=best_r / n * 1e6),
    ]


def _batch_variants(n_runs: int, duration: float, calibration: Any):
    from .sim.batch import Variant
    from .sim.scenario import Calibration, builtin_scenario

    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=duration,
                                                       metrics_start=min(5.0, duration / 2))
    return [Variant(sc.replace(seed=i), calibration=calibration, description={"seed": i}) for i in range(n_runs)]


def bench_batch(n_runs: int = 256, duration: float = 10.0, calibration: Any = "learn",
                workers: tuple[int, ...] = (1, 2)) -> list[Measurement]:
    """Simulated seconds per wall second: the compiled kernels alone on one core (vectorised
    blocks and one run at a time, :func:`pneuservo.sim.block.run_setups`), then
    :func:`~pneuservo.sim.batch.run_batch` (set-up and metrics included) per worker count,
    vectorised and not; best of two each (``calibration`` as in :func:`bench_closed_loop`)."""
    from .sim.batch import run_batch
    from .sim.block import Workspace, run_setups
    from .sim.run import prepare_run

    cal = _nominal_calibration() if isinstance(calibration, str) else calibration
    variants = _batch_variants(n_runs, duration, cal)
    run_batch(variants[:8], workers=1)  # compile / load in this process (forked workers inherit)
    run_batch(variants[:2], workers=1, vectorise=False)
    out = []
    ws = Workspace()  # as a batch worker does: memory reused from block to block
    for vectorise, name in ((True, "batch_kernel_blocks_1_core"), (False, "batch_kernel_single_1_core")):
        def run(vectorise=vectorise):
            setups = [prepare_run(v.scenario, v.calibration) for v in variants]
            t0 = time.perf_counter()
            run_setups(setups, vectorise=vectorise, on_result=lambda i, rec, failed: None, workspace=ws)
            return time.perf_counter() - t0
        best = min(run() for _ in range(3))
        out.append(_m(name, n_runs * duration / best, "sim s / wall s",
                      f"compiled loops only, {n_runs} × {duration:g} s runs, "
                      + ("vectorised blocks of 8" if vectorise else "one run at a time"), wall_s=best, runs=n_runs))
    for w in workers:
        res = max((run_batch(variants, workers=w) for _ in range(2)), key=lambda r: r.throughput)
        name = f"batch_{w}_core" + ("s" if w > 1 else "")
        out.append(_m(name, res.throughput, "sim s / wall s",
                      f"run_batch, {n_runs} × {duration:g} s runs, {w} worker process{'es' if w > 1 else ''}, "
                      "set-up and metrics included", wall_s=res.wall_time, runs=n_runs))
    w = max(workers)
    res = max((run_batch(variants, workers=w, vectorise=False) for _ in range(2)), key=lambda r: r.throughput)
    out.append(_m(f"batch_{w}_cores_unvectorised" if w > 1 else "batch_1_core_unvectorised", res.throughput,
                  "sim s / wall s", f"as above, {w} worker(s), vectorise=False (one run at a time)",
                  wall_s=res.wall_time, runs=n_runs))
    return out


# --------------------------------------------------------------------------- fresh-process figures

_START_SCRIPT = """
import time
t0 = time.perf_counter()
from pneuservo.sim.run import run_scenario
from pneuservo.sim.scenario import Calibration, builtin_scenario
sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration={duration!r},
                                                   metrics_start={start!r})
t1 = time.perf_counter()
run_scenario(sc)
t2 = time.perf_counter()
print("BENCH", t1 - t0, t2 - t1)
"""


def _python(code: str, env: dict[str, str] | None = None, timeout: float = 900.0) -> tuple[float, str]:
    full_env = dict(os.environ)
    full_env.update(env or {})
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full_env, timeout=timeout)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed:\n{proc.stderr[-2000:]}")
    return wall, proc.stdout


def bench_start(duration: float = 10.0, warm_repeats: int = 3) -> list[Measurement]:
    """Cold start (empty Numba cache, fresh process) and warm start (filled cache, fresh process).

    Both are the wall time of a whole new Python process that imports pneuservo and runs
    the position scenario once (10 s simulated, ≈ 0.03 s of it is the loop).
    """
    code = _START_SCRIPT.format(duration=duration, start=min(5.0, duration / 2))
    with tempfile.TemporaryDirectory(prefix="pneuservo-bench-cache-") as cache:
        env = {"NUMBA_CACHE_DIR": cache}
        cold, out = _python(code, env)
        imp_c, run_c = out.split("BENCH")[1].split()
        warm = math.inf
        for _ in range(warm_repeats):
            w, out_w = _python(code, env)
            if w < warm:
                warm, (imp_w, run_w) = w, out_w.split("BENCH")[1].split()
    return [
        _m("cold_start", cold, "s", "fresh process, empty Numba cache: import + compile + first 10 s run",
           import_s=float(imp_c), first_run_s=float(run_c)),
        _m("warm_start", warm, "s", "fresh process, compiled cache: import + load kernels + 10 s run",
           import_s=float(imp_w), first_run_s=float(run_w)),
    ]


def bench_warm_start(duration: float = 10.0, repeats: int = 3, prefill: bool = True) -> Measurement:
    """Warm start with this process's own kernel cache (fresh process; ``prefill`` runs one
    process first so the cache surely holds every kernel the run needs)."""
    code = _START_SCRIPT.format(duration=duration, start=min(5.0, duration / 2))
    if prefill:
        _python(code)
    best, parts = math.inf, ("nan", "nan")
    for _ in range(repeats):
        w, out = _python(code)
        if w < best:
            best, parts = w, out.split("BENCH")[1].split()
    return _m("warm_start", best, "s", "fresh process, compiled cache: import + load kernels + run",
              import_s=float(parts[0]), first_run_s=float(parts[1]))


_COMPILE_SCRIPT = """
import time
t0 = time.perf_counter()
import numba, numpy as np
from pneuservo.layouts import RigState as S
from pneuservo.plant import N_SENSOR_STATE, Rig, default_rig, rig_advance_sample, sensors_init
rig = Rig(default_rig())
inp = rig.inputs(6.2, 3.9)
x0 = rig.initial_state(p1=300e3, p2=250e3)
x0[S.Z1], x0[S.Z2] = 1.2, -1.1
ss = np.zeros(N_SENSOR_STATE)
sensors_init(x0, rig.sp, 0.0, ss)
x = x0.copy()
t1 = time.perf_counter()
rig_advance_sample(0.0, x, inp, rig.p, rig.sp, rig.h, rig.n_sub, ss)
t2 = time.perf_counter()

@numba.njit
def drive(x, inp, p, sp, h, n_sub, n, ss):
    for k in range(n):
        rig_advance_sample(k * h * n_sub, x, inp, p, sp, h, n_sub, ss)

drive(x, inp, rig.p, rig.sp, rig.h, rig.n_sub, 2, ss)
best = 1e9
for _ in range(7):
    x[:] = x0
    a = time.perf_counter()
    drive(x, inp, rig.p, rig.sp, rig.h, rig.n_sub, {n!r}, ss)
    best = min(best, time.perf_counter() - a)
print("BENCH", t2 - t1, best / {n!r})
"""


def bench_plant_compile(n_samples: int = 20_000) -> list[Measurement]:
    """Compile time of the plant (``rig_advance_sample`` with everything it calls) in a fresh
    process with an empty Numba cache, and its time per 1 ms control sample afterwards.

    The figure to compare kernel layouts (inlining, ``_nrt``) with: both numbers come from
    the same process, so a layout that compiles faster but runs slower shows it.
    """
    with tempfile.TemporaryDirectory(prefix="pneuservo-bench-cache-") as cache:
        _, out = _python(_COMPILE_SCRIPT.format(n=n_samples), {"NUMBA_CACHE_DIR": cache})
    compile_s, per_sample = (float(v) for v in out.split("BENCH")[1].split())
    return [_m("plant_compile", compile_s, "s", "fresh process, empty cache: compile rig_advance_sample"),
            _m("plant_sample", per_sample * 1e6, "µs", "rig_advance_sample (10 RK4 substeps + filters) per 1 ms sample")]


def bench_help(repeats: int = 3) -> Measurement:
    """Wall time of ``pneuservo --help`` in a fresh process (best of ``repeats``)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pneuservo.cli", "--help"], capture_output=True, text=True)
        best = min(best, time.perf_counter() - t0)
        if proc.returncode != 0:
            raise RuntimeError(f"pneuservo --help failed: {proc.stderr[-500:]}")
    return _m("help", best, "s", "pneuservo --help, fresh process")


_MEMORY_SCRIPT = """
import resource, tracemalloc
from pneuservo.sim.batch import Variant, run_batch
from pneuservo.sim.scenario import Calibration, builtin_scenario
sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration={duration!r},
                                                   metrics_start={start!r})
variants = [Variant(sc.replace(seed=i), description={{"seed": i}}) for i in range({n!r})]
run_batch(variants[:1], workers=1)
tracemalloc.start()
res = run_batch(variants, workers={workers!r})
cur, peak = tracemalloc.get_traced_memory()
me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
print("BENCH", me, kids, peak / 2**20, len(res.rows), res.wall_time)
"""


def bench_memory(n_runs: int = 1000, duration: float = 10.0, workers: int = 2) -> Measurement:
    """Peak memory of a fresh process running an ``n_runs`` batch without traces, MB."""
    code = _MEMORY_SCRIPT.format(n=n_runs, duration=duration, start=min(5.0, duration / 2), workers=workers)
    _, out = _python(code)
    me, kids, traced, rows, wall = (float(v) for v in out.split("BENCH")[1].split())
    return _m("memory_1000_runs" if n_runs == 1000 else f"memory_{n_runs}_runs", me + kids, "MB",
              f"peak RSS of a {n_runs}-run batch ({duration:g} s runs, {workers} workers, no traces): "
              "parent + largest worker", parent_mb=me, largest_worker_mb=kids, traced_python_peak_mb=traced,
              rows=int(rows), wall_s=wall)


# --------------------------------------------------------------------------- report


@dataclass
class BenchReport:
    """All measurements of one :func:`run_benchmarks` call, with the machine's state."""

    measurements: list[Measurement]
    machine: dict[str, Any]
    quick: bool

    def to_json(self) -> dict[str, Any]:
        rows = []
        for m in self.measurements:
            d = asdict(m)
            d["margin"] = m.margin
            d["met"] = m.met
            rows.append(d)
        return {"quick": self.quick, "machine": self.machine, "measurements": rows}

    def save_json(self, path: str | os.PathLike, overwrite: bool = False):
        from .files import write_text

        return write_text(path, json.dumps(self.to_json(), indent=1, default=float) + "\n", overwrite)

    def table(self):
        """A Rich table: measured value, target, margin (≥ 1: met)."""
        from rich.table import Table

        load = self.machine.get("load_before", ["?"])[0], self.machine.get("load_after", ["?"])[0]
        t = Table(title=f"pneuservo bench{' --quick' if self.quick else ''} — {self.machine.get('cpu', '')}, "
                        f"{self.machine.get('cpus')} CPUs, load {load[0]} → {load[1]}")
        for col, kw in (("benchmark", {"style": "cyan"}), ("measured", {"justify": "right", "style": "bold"}),
                        ("unit", {}), ("target", {"justify": "right"}), ("margin", {"justify": "right"}),
                        ("what", {"overflow": "fold", "ratio": 1})):
            t.add_column(col, **kw)
        for m in self.measurements:
            target = "" if m.target is None else f"{m.direction} {m.target:g}"
            if m.margin is None:
                margin = ""
            else:
                colour = "green" if m.met else "red"
                margin = f"[{colour}]{m.margin:.2f}×[/]"
            t.add_row(m.name, f"{m.value:.4g}", m.unit, target, margin, m.description)
        return t


def _machine() -> dict[str, Any]:
    import numba

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cpus": os.cpu_count(), "python": platform.python_version(), "numba": numba.__version__,
            "platform": platform.platform(), "load_before": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run_benchmarks(quick: bool = False, progress: Callable[[str], Any] | None = None) -> BenchReport:
    """Run every benchmark; ``quick`` uses tiny sizes (a smoke run, not figures to quote).

    ``progress(name)`` is called before each benchmark starts.
    """
    machine = _machine()
    say = progress or (lambda name: None)
    out: list[Measurement] = []
    say("plant substep")
    out.append(bench_plant_substep(2_000 if quick else 20_000, 2 if quick else 5))
    say("controller step")
    out.extend(bench_controller(2_000 if quick else 50_000, 20_000 if quick else 500_000, 2 if quick else 5))
    if quick:  # the paper's controller with its initial deadband guess: no 80 s learning run
        cal = None
        from .sim.scenario import builtin_scenario  # noqa: F401  (import time outside the timings)
    else:
        say("deadband calibration for the closed-loop runs")
        cal = _nominal_calibration()
    say("closed loop")
    out.extend(bench_closed_loop(3.0 if quick else 10.0, 1 if quick else 5, cal))
    say("batch throughput")
    out.extend(bench_batch(8 if quick else 256, 3.0 if quick else 10.0, cal))
    say("--help")
    out.append(bench_help(1 if quick else 3))
    say("memory of a batch")
    out.append(bench_memory(20 if quick else 1000, 3.0 if quick else 10.0))
    if quick:  # compiling everything from scratch takes tens of seconds: warm start only
        say("warm start")
        out.append(bench_warm_start(3.0, 1, prefill=False))
    else:
        say("cold and warm start")
        out.extend(bench_start())
        say("plant compile time")
        out.extend(bench_plant_compile())
    if hasattr(os, "getloadavg"):
        machine["load_after"] = list(os.getloadavg())
    return BenchReport(out, machine, quick)
