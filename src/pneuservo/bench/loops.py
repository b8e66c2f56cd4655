"""In-process speed figures: plant substep, controller step, closed loop, batch throughput."""

from __future__ import annotations

import math
import statistics
import time
from typing import Any, Callable

from .report import Measurement, best_time, measurement

__all__ = ["bench_plant_substep", "bench_controller", "bench_closed_loop", "bench_batch", "bench_robustness",
           "nominal_calibration"]


def bench_plant_substep(n_samples: int = 20_000, repeats: int = 5) -> Measurement:
    """ns per RK4 substep (``rig_step`` with the rig's substeps per call, both valves open)."""
    import numba

    from ..layouts import RigState
    from ..plant import Rig, default_rig, rig_step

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

    t = best_time(run, repeats)
    return measurement("plant_substep", t / (n_samples * rig.n_sub) * 1e9, "ns", "one RK4 substep of the rig (10 per 1 ms sample)")


def bench_controller(n_python: int = 50_000, n_compiled: int = 500_000, repeats: int = 5) -> list[Measurement]:
    """The paper's controller step from Python (µs) and inside a compiled loop (ns)."""
    import numba
    import numpy as np

    from ..control import AdaptiveController, apc_step
    from ..layouts import N_REF, Ref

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

    t_py = best_time(py, repeats) / n_python
    ctrl.reset()
    drive(ctrl.state, ctrl.params, 10, L)
    t_c = best_time(lambda: drive(ctrl.state, ctrl.params, n_compiled, L), repeats) / n_compiled
    return [measurement("controller_step_python", t_py * 1e6, "µs", "AdaptiveController.step() called from Python"),
            measurement("controller_step_compiled", t_c * 1e9, "ns", "apc_step inside a compiled loop")]


def nominal_calibration():
    """The deadband the learning run learns on the nominal rig (paper §4.1)."""
    from ..runs import run
    from ..sim.plan import prepare_learning

    return run(prepare_learning()).final.calibration


def bench_closed_loop(duration: float = 10.0, repeats: int = 3, calibration: Any = "learn",
                      c_reference: Callable[[], Measurement | None] | None = None,
                      rounds: int = 1) -> list[Measurement]:
    """Real-time factor of the 1 Hz position scenario: compiled loop alone, whole ``pneuservo.run(plan)``
    (the plan prepared once, as a caller who runs it repeatedly does).

    ``calibration``: a DeadbandCalibration, ``"learn"`` (learn one on the nominal rig first)
    or None (the controller's initial deadband guess). Each of ``rounds`` rounds times
    ``c_reference()`` (the C single run, if given) and then ``repeats`` runs of each, and
    takes the median of the repeats; the figures are the medians over the rounds (the C
    reference's too), so that a ratio of two of them compares like with like under the same
    machine load: this VM's speed moves by ±20 % from one second to the next.
    """
    from ..runs import run
    from ..sim.closed_loop import run_kernel_loop
    from ..sim.instance import instantiate
    from ..sim.plan import prepare
    from ..sim.scenario import Calibration, builtin_scenario

    cal = nominal_calibration() if isinstance(calibration, str) else calibration
    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=duration,
                                                       metrics_start=min(5.0, duration / 2))
    plan = prepare(sc, calibration=cal)
    run(plan)  # compile / load

    def kernel_time() -> float:
        setup = instantiate(plan)
        c = setup.controller
        t0 = time.perf_counter()
        run_kernel_loop(setup.arrays, c.kind, c.state, c.params, c.record_index)
        return time.perf_counter() - t0

    def scenario_time() -> float:
        t0 = time.perf_counter()
        run(plan)
        return time.perf_counter() - t0

    kernel, whole, c_runs = [], [], []
    for _ in range(max(1, rounds)):
        c = c_reference() if c_reference is not None else None
        if c is not None:
            c_runs.append(c)
        kernel.append(duration / statistics.median(kernel_time() for _ in range(repeats)))
        whole.append(duration / statistics.median(scenario_time() for _ in range(repeats)))
    n = int(round(duration / 1e-3))
    rk, rw = statistics.median(kernel), statistics.median(whole)
    out = [
        measurement("closed_loop_rtf_kernel", rk, "× real time",
           f"compiled loop, {duration:g} s 1 Hz position scenario, plant 10 kHz, control 1 kHz "
           f"(median of {len(kernel)} rounds of {repeats})", us_per_sample=duration / rk / n * 1e6, rounds=kernel),
        measurement("closed_loop_rtf_run_scenario", rw, "× real time",
           f"whole pneuservo.run(plan) (set-up + loop + result; median of {len(whole)} rounds of {repeats})",
           us_per_sample=duration / rw / n * 1e6, rounds=whole),
    ]
    if c_runs:
        values = [m.value for m in c_runs]
        median = sorted(c_runs, key=lambda m: m.value)[len(c_runs) // 2]
        out.insert(0, Measurement(median.name, statistics.median(values), median.unit,
                                  f"{median.description}; median of {len(values)} rounds timed between the pneuservo "
                                  "closed-loop timings", median.target, median.direction,
                                  {**median.details, "rounds": values,
                                   "ratio_kernel_per_round": [k / v for k, v in zip(kernel, values)],
                                   "ratio_run_scenario_per_round": [w / v for w, v in zip(whole, values)]}))
    return out


def _batch_plans(n_runs: int, duration: float, calibration: Any):
    """``n_runs`` plans of the 1 Hz position scenario, ``duration`` s each, noise seeds 0 … n_runs − 1."""
    from ..sim.plan import prepare
    from ..sim.scenario import Calibration, builtin_scenario

    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=duration,
                                                       metrics_start=min(5.0, duration / 2))
    plan = prepare(sc, calibration=calibration, description={"seed": 0})
    return [plan.with_seed(i) for i in range(n_runs)]


def bench_batch(n_runs: int = 256, duration: float = 10.0, calibration: Any = "learn",
                workers: tuple[int, ...] = (1, 2), kernels: bool = True, pooled: bool = True,
                c_reference: Callable[[], Measurement | None] | None = None, rounds: int = 3) -> list[Measurement]:
    """Simulated seconds per wall second: the compiled kernels alone on one core (vectorised
    blocks and one run at a time, :func:`pneuservo.sim.block.run_setups`; ``kernels``), then
    :func:`pneuservo.runs.run` of a list of plans (set-up and metrics included) per worker count,
    vectorised and not (``pooled``); best of several each (``calibration`` as in
    :func:`bench_closed_loop`).

    The worker processes persist from batch to batch (as in a tuning loop): the first
    multi-worker batch starts them and is timed apart (``batch_2_cores_first``). With
    ``c_reference`` (a function timing the C SIMD batch) the C reference and the 2-worker
    batch are timed in turn, ``rounds`` times, and each figure is the median of its rounds,
    so that their ratio sees the same machine load.
    """
    from ..runs import run
    from ..sim.batch import shutdown_workers
    from ..sim.block import Workspace, run_setups
    from ..sim.instance import instantiate

    cal = nominal_calibration() if isinstance(calibration, str) else calibration
    plans = _batch_plans(n_runs, duration, cal)
    run(plans[:8], workers=1)  # compile / load in this process (forked workers inherit)
    run(plans[:2], workers=1, vectorise=False)
    out = []
    if kernels:
        ws = Workspace()  # as a batch worker does: memory reused from block to block
        for vectorise, name in ((True, "batch_kernel_blocks_1_core"), (False, "batch_kernel_single_1_core")):
            def kernels_time(vectorise=vectorise):
                setups = [instantiate(p) for p in plans]
                t0 = time.perf_counter()
                run_setups(setups, vectorise=vectorise, on_result=lambda i, rec, failed: None, workspace=ws)
                return time.perf_counter() - t0
            best = min(kernels_time() for _ in range(3))
            out.append(measurement(name, n_runs * duration / best, "sim s / wall s",
                          f"compiled loops only, {n_runs} × {duration:g} s runs, "
                          + ("vectorised blocks of 8" if vectorise else "one run at a time"), wall_s=best, runs=n_runs))
    if not pooled:
        return out
    shutdown_workers()  # the first multi-worker batch below starts the pool
    by_workers = {}
    c_figures: list[Measurement] = []
    for w in workers:
        name = f"batch_{w}_core" + ("s" if w > 1 else "")
        first = run(plans, workers=w)
        results = []
        for _ in range(rounds):
            if c_reference is not None and w == max(workers):
                c = c_reference()
                c_figures.extend([c] if c is not None else [])
            results.append(run(plans, workers=w))
        throughput = statistics.median(r.throughput for r in results)
        by_workers[w] = throughput
        out.append(measurement(name, throughput, "sim s / wall s",
                      f"pneuservo.run(plans), {n_runs} × {duration:g} s runs, {w} worker process{'es' if w > 1 else ''} "
                      f"(kept from batch to batch), set-up and metrics included; median of {rounds}",
                      wall_s=statistics.median(r.wall_time for r in results), runs=n_runs,
                      all=[r.throughput for r in results]))
        if w > 1:
            out.append(measurement(f"{name}_first", first.throughput, "sim s / wall s",
                          f"as {name}, the first batch (starts the {w} worker processes)", wall_s=first.wall_time))
    if c_figures:  # the median of the C figures timed between the 2-worker batches
        values = [m.value for m in c_figures]
        m0 = c_figures[0]
        out.append(Measurement(m0.name, statistics.median(values), m0.unit,
                               f"{m0.description}; median of {len(values)} rounds timed between the {max(workers)}-worker "
                               "batches", m0.target, m0.direction, {**m0.details, "rounds": values}))
    if 1 in by_workers and len(by_workers) > 1:
        w = max(by_workers)
        out.append(measurement(f"batch_scaling_{w}_vs_1", by_workers[w] / by_workers[1], "×",
                      f"pneuservo.run(plans) throughput on {w} workers / on 1 (ideal: {w})"))
    w = max(workers)
    res = max((run(plans, workers=w, vectorise=False) for _ in range(2)), key=lambda r: r.throughput)
    out.append(measurement(f"batch_{w}_cores_unvectorised" if w > 1 else "batch_1_core_unvectorised", res.throughput,
                  "sim s / wall s", f"as above, {w} worker(s), vectorise=False (one run at a time)",
                  wall_s=res.wall_time, runs=n_runs))
    return out


def bench_robustness(n: int = 1000, workers: int = 2) -> Measurement:
    """Wall time of the robustness study on ``n`` sampled rigs (each calibrated, then every
    controller: ``pneuservo robustness --n n``), s."""
    from ..experiments.robustness import robustness_study

    study = robustness_study(n, seed=0, workers=workers)
    return measurement(f"robustness_{n}_rigs", study.wall_time, "s",
                       f"robustness study, {n} rigs × (deadband learning + 5 controllers × 10 s), {workers} workers",
                       simulated_s=study.simulated_time, sim_s_per_wall_s=study.simulated_time / study.wall_time)
