"""Fresh-process figures: cold and warm start, plant compile time, ``--help``, batch memory."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time

from .report import Measurement, measurement

__all__ = ["bench_start", "bench_warm_start", "bench_plant_compile", "bench_help", "bench_memory", "timed_python"]

_START_SCRIPT = """
import time
t0 = time.perf_counter()
from pneuservo.runs import run
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario
sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration={duration!r},
                                                   metrics_start={start!r})
t1 = time.perf_counter()
run(prepare(sc))
t2 = time.perf_counter()
print("BENCH", t1 - t0, t2 - t1)
"""


def timed_python(code: str, env: dict[str, str] | None = None, timeout: float = 900.0) -> tuple[float, str]:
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
        cold, out = timed_python(code, env)
        imp_c, run_c = out.split("BENCH")[1].split()
        warm = math.inf
        for _ in range(warm_repeats):
            w, out_w = timed_python(code, env)
            if w < warm:
                warm, (imp_w, run_w) = w, out_w.split("BENCH")[1].split()
    return [
        measurement("cold_start", cold, "s", "fresh process, empty Numba cache: import + compile + first 10 s run",
           import_s=float(imp_c), first_run_s=float(run_c)),
        measurement("warm_start", warm, "s", "fresh process, compiled cache: import + load kernels + 10 s run",
           import_s=float(imp_w), first_run_s=float(run_w)),
    ]


def bench_warm_start(duration: float = 10.0, repeats: int = 3, prefill: bool = True) -> Measurement:
    """Warm start with this process's own kernel cache (fresh process; ``prefill`` runs one
    process first so the cache surely holds every kernel the run needs)."""
    code = _START_SCRIPT.format(duration=duration, start=min(5.0, duration / 2))
    if prefill:
        timed_python(code)
    best, parts = math.inf, ("nan", "nan")
    for _ in range(repeats):
        w, out = timed_python(code)
        if w < best:
            best, parts = w, out.split("BENCH")[1].split()
    return measurement("warm_start", best, "s", "fresh process, compiled cache: import + load kernels + run",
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
        _, out = timed_python(_COMPILE_SCRIPT.format(n=n_samples), {"NUMBA_CACHE_DIR": cache})
    compile_s, per_sample = (float(v) for v in out.split("BENCH")[1].split())
    return [measurement("plant_compile", compile_s, "s", "fresh process, empty cache: compile rig_advance_sample"),
            measurement("plant_sample", per_sample * 1e6, "µs", "rig_advance_sample (10 RK4 substeps + filters) per 1 ms sample")]


def bench_help(repeats: int = 3) -> Measurement:
    """Wall time of ``pneuservo --help`` in a fresh process (best of ``repeats``)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pneuservo.cli", "--help"], capture_output=True, text=True)
        best = min(best, time.perf_counter() - t0)
        if proc.returncode != 0:
            raise RuntimeError(f"pneuservo --help failed: {proc.stderr[-500:]}")
    return measurement("help", best, "s", "pneuservo --help, fresh process")


_MEMORY_SCRIPT = """
import resource, tracemalloc
from pneuservo.runs import run
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario
sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration={duration!r},
                                                   metrics_start={start!r})
plan = prepare(sc, description={{"seed": 0}})
plans = [plan.with_seed(i) for i in range({n!r})]
run(plans[:1], workers=1)
tracemalloc.start()
res = run(plans, workers={workers!r})
cur, peak = tracemalloc.get_traced_memory()
me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
print("BENCH", me, kids, peak / 2**20, len(res.rows), res.wall_time)
"""


def bench_memory(n_runs: int = 1000, duration: float = 10.0, workers: int = 2) -> Measurement:
    """Peak memory of a fresh process running an ``n_runs`` batch without traces, MB."""
    code = _MEMORY_SCRIPT.format(n=n_runs, duration=duration, start=min(5.0, duration / 2), workers=workers)
    _, out = timed_python(code)
    me, kids, traced, rows, wall = (float(v) for v in out.split("BENCH")[1].split())
    return measurement("memory_1000_runs" if n_runs == 1000 else f"memory_{n_runs}_runs", me + kids, "MB",
              f"peak RSS of a {n_runs}-run batch ({duration:g} s runs, {workers} workers, no traces): "
              "parent + largest worker", parent_mb=me, largest_worker_mb=kids, traced_python_peak_mb=traced,
              rows=int(rows), wall_s=wall)


