"""Benchmarks against the project's targets (``pneuservo bench``; README "Speed").

Each ``bench_*`` function measures one figure and returns it as a :class:`Measurement`
(value, unit, target, direction; every target is in one table, :data:`~pneuservo.bench.report.TARGETS`);
:func:`run_benchmarks` runs them all and returns a :class:`BenchReport` (a Rich table via :meth:`BenchReport.table`, JSON via
:meth:`BenchReport.to_json`; the README's speed table via :func:`~pneuservo.bench.report.render_speed_block`). Timings are the best of a few repeats (the least disturbed
by other load), except the figures compared with the C references: those and the C
programs are timed in turn, in rounds, and each is the median of its rounds (the ratios
then compare like with like). The machine load (``os.getloadavg``) is recorded before and
after, since on a shared machine it changes the figures.

What is measured
----------------
* plant substep: one RK4 substep of the rig (``rig_step`` with 10 substeps per call,
  both valves open), ns;
* controller step: ``AdaptiveController.step`` from Python (µs) and ``apc_step`` inside
  a compiled loop (ns);
* closed loop: real-time factor of the 10 s, 1 Hz position scenario
  (``position_adaptive`` with a learned deadband passed in; plant 10 kHz, control
  1 kHz), for the compiled loop alone and for the whole ``pneuservo.run(plan)`` (the plan
  prepared once; set-up, loop, result, no metrics);
* batch: simulated seconds per wall second, of the compiled loops alone on one core
  (vectorised blocks of 8 runs and one run at a time) and of
  :func:`pneuservo.runs.run` of a list of plans (set-up and metrics included) with 1 and 2
  worker processes (kept alive from batch to batch; the first batch, which starts them,
  apart), vectorised (the default) and not, and the 2-worker / 1-worker ratio;
* robustness study: wall time of ``pneuservo robustness --n 1000`` (full runs only);
* plant compile: a fresh process with an empty cache compiling ``rig_advance_sample``, then
  its time per 1 ms sample (full runs only; the figure to compare kernel layouts with);
* cold start: a fresh process with an empty ``NUMBA_CACHE_DIR`` running the scenario
  once (all compilation included); warm start: the same process command once the cache
  is filled; ``pneuservo --help``: a fresh process;
* memory: peak resident memory of a fresh process running a 1000-run batch without
  traces (the parent plus its largest worker), and the traced Python peak;
* real-time runtime: loop overhead, wake-up lateness per pacing strategy, UDP round trip,
  fault to 5 V, log writer rate (:mod:`pneuservo.bench.realtime`);
* live view: the loop's lateness with a browser page attached / without (full runs only,
  :mod:`pneuservo.bench.view`);
* identification: wall time, recovery error and held-back NRMSE of a fit to 60 s of
  simulated logs (full runs only, :mod:`pneuservo.bench.identify`);
* tuning: trials per minute and the storages' cost per trial; with ``--tuning`` what
  tuning buys on several rigs (:mod:`pneuservo.bench.tuning`);
* FMU paths: cost per control period of the exported controller and rig FMUs, their
  co-simulation and the ``fmu`` backend (full runs only, :mod:`pneuservo.bench.fmi`);
* transfer (``--transfer DIR``, alone): the documented chain on plants written independently of
  pneuservo (``tests/transfer`` of a source checkout), full length (:mod:`pneuservo.bench.transfer`);
* C references: the two C programs of ``reference_c/`` (a comparable 10-state pneumatic
  closed loop, single and SIMD batch), built with the system compiler and timed in the same
  run, and the ratios of pneuservo's figures to them (:mod:`~pneuservo.bench.c_reference`).

The real-time, view, identification, tuning and FMU groups run alone with :func:`run_group_benchmarks`
(``pneuservo bench --only NAME``, :data:`GROUPS`).

The compiled driver loops here are compiled on each call (``njit`` without ``cache``),
so a benchmark can never run against a stale cached caller.
"""

from __future__ import annotations

import os
from typing import Any, Callable

from .c_reference import bench_c_references, ratio_measurements
from .loops import (
    bench_batch,
    bench_closed_loop,
    bench_controller,
    bench_plant_substep,
    bench_robustness,
    nominal_calibration,
)
from .report import TARGETS, BenchReport, Measurement, machine_info
from .startup import bench_help, bench_memory, bench_plant_compile, bench_start, bench_warm_start

__all__ = ["Measurement", "BenchReport", "TARGETS", "GROUPS", "run_benchmarks", "run_group_benchmarks", "bench_plant_substep", "bench_controller",
           "bench_closed_loop", "bench_batch", "bench_start", "bench_warm_start", "bench_help", "bench_memory",
           "bench_plant_compile", "bench_c_references", "bench_robustness", "run_transfer_benchmarks"]


def run_transfer_benchmarks(folder: str | os.PathLike, quick: bool = False,
                            progress: Callable[[str], Any] | None = None, out_dir: str | os.PathLike | None = None,
                            trials: int | None = None) -> BenchReport:
    """Only the transfer benchmark (:func:`pneuservo.bench.transfer.bench_transfer`): the chain of
    ``folder/chain.py`` on each of its ``rig_*.py`` plants; ``quick``: one plant, short, few trials."""
    from .transfer import bench_transfer

    machine = machine_info()
    out = bench_transfer(folder, quick, progress or (lambda name: None), out_dir, trials)
    if hasattr(os, "getloadavg"):
        machine["load_after"] = list(os.getloadavg())
    machine["notes"] = []
    return BenchReport(out, machine, quick)


#: the groups of figures that run alone (``pneuservo bench --only NAME``); a full run has them all (view,
#: identification and the FMU paths not with ``quick``)
GROUPS = ("realtime", "view", "identify", "tuning", "fmi")


def _group(name: str, quick: bool, say: Callable[[str], Any], tuning: bool = False) -> list[Measurement]:
    """The figures of one of :data:`GROUPS` (``tuning``: with what tuning buys)."""
    if name == "realtime":
        from .realtime import bench_realtime

        return [Measurement(**d) for d in bench_realtime(quick, say)]
    if name == "view":
        from .view import bench_view

        return [Measurement(**d) for d in bench_view(quick, say)]
    if name == "identify":
        from .identify import bench_identify

        say("identification from 60 s of simulated logs")
        return [Measurement(**d) for d in bench_identify(quick)]
    if name == "tuning":
        import importlib.util
        import math

        if importlib.util.find_spec("optuna") is None:  # an optional extra: the figure says why it is missing
            return [Measurement("tuning_trials_per_minute", math.nan, "trials/min", "not measured: the tuning "
                                "benchmarks need the tune extra (pip install 'pneuservo[tune]')")]
        from .tuning import bench_tuning_quality, bench_tuning_throughput

        return bench_tuning_throughput(quick, say) + (bench_tuning_quality(quick, say) if tuning else [])
    if name == "fmi":
        import importlib.util
        import math

        if any(importlib.util.find_spec(m) is None for m in ("pythonfmu", "fmpy")):
            return [Measurement("fmi_controller_period", math.nan, "µs", "not measured: the FMU benchmarks need the "
                                "fmi extra (pip install 'pneuservo[fmi]')")]
        from .fmi import bench_fmi

        say("FMU paths: controller, rig, co-simulation, fmu backend")
        return [Measurement(**d) for d in bench_fmi(quick, say)]
    raise ValueError(f"benchmark group {name!r}: one of {', '.join(GROUPS)}")


def run_group_benchmarks(groups: tuple[str, ...] | list[str], quick: bool = False,
                         progress: Callable[[str], Any] | None = None, tuning: bool = False) -> BenchReport:
    """Only the figures of ``groups`` (names of :data:`GROUPS`, in their order there); ``tuning``: the tuning
    group with what tuning buys (:func:`pneuservo.bench.tuning.bench_tuning_quality`)."""
    machine = machine_info()
    say = progress or (lambda name: None)
    out: list[Measurement] = []
    for name in GROUPS:
        if name in groups:
            out.extend(_group(name, quick, say, tuning))
    if hasattr(os, "getloadavg"):
        machine["load_after"] = list(os.getloadavg())
    machine["notes"] = []
    return BenchReport(out, machine, quick)


def run_benchmarks(quick: bool = False, progress: Callable[[str], Any] | None = None,
                   tuning: bool = False) -> BenchReport:
    """Run every benchmark; ``quick`` uses tiny sizes (a smoke run, not figures to quote).

    ``tuning`` adds what tuning buys (:func:`pneuservo.bench.tuning.bench_tuning_quality`:
    hundreds of trials on several rigs, about 10 minutes; a few dozen with ``quick``).
    ``progress(name)`` is called before each benchmark starts. The C references are timed
    right before the pneuservo figures they are compared with, so that each ratio's two
    numbers see the same machine load.
    """
    from .c_reference import CReferences

    machine = machine_info()
    say = progress or (lambda name: None)
    out: list[Measurement] = []
    notes: list[str] = []
    say("building the C references")
    refs = CReferences()
    notes.extend(refs.notes)
    try:
        say("plant substep")
        out.append(bench_plant_substep(2_000 if quick else 20_000, 2 if quick else 5))
        say("controller step")
        out.extend(bench_controller(2_000 if quick else 50_000, 20_000 if quick else 500_000, 2 if quick else 5))
        if quick:  # the paper's controller with its initial deadband guess: no 80 s learning run
            cal = None
            from ..sim.scenario import builtin_scenario  # noqa: F401  (import time outside the timings)
        else:
            say("deadband calibration for the closed-loop runs")
            cal = nominal_calibration()
        say("closed loop, and the C single run between its rounds")
        duration = 3.0 if quick else 10.0
        out.extend(bench_closed_loop(duration, 1 if quick else 5, cal, rounds=1 if quick else 9,
                                     c_reference=lambda: refs.single(duration, 3 if quick else 5)))
        say("batch throughput: compiled loops")
        out.extend(bench_batch(8 if quick else 256, 3.0 if quick else 10.0, cal, pooled=False))
        say("batch throughput: pneuservo.run(plans), and the C SIMD batch on 2 threads between the 2-worker batches")
        out.extend(bench_batch(8 if quick else 256, 3.0 if quick else 10.0, cal, kernels=False, rounds=1 if quick else 3,
                               c_reference=lambda: refs.simd(64 if quick else 1000, 3.0 if quick else 10.0,
                                                             1 if quick else 3)))
    finally:
        refs.close()
    out.extend(ratio_measurements(out))
    if not quick:
        say("robustness study, 1000 rigs")
        out.append(bench_robustness(1000))
    say("--help")
    out.append(bench_help(1 if quick else 3))
    say("memory of a batch")
    out.append(bench_memory(20 if quick else 1000, 3.0 if quick else 10.0))
    out.extend(_group("realtime", quick, say))
    if not quick:  # tens of seconds each (alone: pneuservo bench --only view|identify [--quick])
        out.extend(_group("view", quick, say))
        out.extend(_group("identify", quick, say))
        out.extend(_group("fmi", quick, say))
    out.extend(_group("tuning", quick, say, tuning))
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
    machine["notes"] = notes
    return BenchReport(out, machine, quick)
