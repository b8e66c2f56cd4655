"""Benchmarks of ``pneuservo tune``: throughput, storage overheads, and what tuning buys (docs/tuning.md).

Throughput (:func:`bench_tuning_throughput`, in every ``pneuservo bench``):

* trials of the four-scenario set per minute: a study on the paper's rig, population 16, all
  CPUs, in-memory storage, after one warm-up round (target ≥ 60/min);
* Optuna's and each storage's own cost per trial: the same batched ask/tell loop with a
  stand-in cost that takes no time, in memory, in a journal file and in a PostgreSQL server
  started for the benchmark (:mod:`pneuservo.bench.postgres`; skipped with a note where none
  can be started).

Quality (:func:`bench_tuning_quality`, ``pneuservo bench --tuning``; minutes):

* the paper's rig, 400 trials: tuned cost / shipped cost on the scenario set (target < 1);
* 8 rigs drawn by the robustness sampler (seed 0): per-rig tuning vs the shipped gains on that
  rig; the figure is the number of rigs where tuning won (target 8);
* robust mode (8 sampled rigs, 90th percentile): the tuned gains in the robustness study
  (100 rigs, its own seed) against the shipped ones, median and p90 ratios (target ≤ 1);
* rigs of other sizes (the paper's and ``examples/rigs/*.toml``): calibration with the
  rig-aware programme, tuning on a 1 Hz sine spanning 40 % of the stroke, its RMS error as %
  of peak-to-peak (target ≤ 1 %).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from .report import Measurement, measurement

__all__ = ["bench_tuning_throughput", "bench_tuning_quality", "sine_40_percent"]

#: rig files of other sizes the quality benchmark tunes for (beside the paper's rig)
RIG_FILES = ("bore40_stroke100.toml", "bore16_stroke30.toml")


def _examples() -> Path:
    return Path(__file__).resolve().parents[3] / "examples" / "rigs"


def sine_40_percent(rig: Any) -> Any:
    """``position_adaptive`` (1 Hz sine) spanning 40 % of ``rig``'s stroke about mid-stroke."""
    from ..sim.scenario import builtin_scenario

    sc = builtin_scenario("position_adaptive")
    L = rig.cylinder.stroke
    return sc.replace(name="sine_40pct", reference=dataclasses.replace(sc.reference, amplitude=0.2 * L, offset=0.5 * L))


def _free_cost(pairs):
    """A stand-in cost that takes no time (the storage benchmarks time the loop around it)."""
    return {t: (sum(math.log(v) ** 2 for v in over["apc"]["gains"].values()), []) for t, over in pairs}


class _NoSimulation:
    controller = "apc"
    simulated_seconds_per_trial = 0.0


def bench_tuning_throughput(quick: bool = False, say: Callable[[str], Any] = lambda s: None) -> list[Measurement]:
    """Trials per minute of the four-scenario set, and Optuna's and the storages' cost per trial."""
    from ..plant.rig_params import default_rig
    from ..tuning.space import default_space
    from ..tuning.study import StudyConfig, run_study
    from ..tuning.tune import build_objective, start_values

    out: list[Measurement] = []
    rig = default_rig()
    say("tuning: calibration and warm-up round")
    obj = build_objective("apc", rig)
    space = default_space("apc", rig)
    start = start_values("apc", rig, space)
    pop = 16
    run_study(obj, space, StudyConfig(trials=pop, population=pop), start=start)  # warm: pool, kernels
    n = 2 * pop if quick else 8 * pop
    say(f"tuning: {n} trials of the four-scenario set")
    o = run_study(obj, space, StudyConfig(trials=n, population=pop, seed=1), start=start)
    out.append(measurement("tuning_trials_per_minute", 60.0 * o.trials_this_run / o.wall_time, "trials/min",
                           f"trials of the four-scenario set ({obj.runs_per_trial} runs, "
                           f"{obj.simulated_seconds_per_trial:.0f} s simulated each) per minute, population {pop}, "
                           "in-memory storage", wall_s=o.wall_time, optuna_s=o.optuna_seconds,
                           evaluation_s=o.simulation_seconds, trials=o.trials_this_run))
    m = 64 if quick else 400
    stores: list[tuple[str, Any]] = [("memory", None)]
    tmp = tempfile.TemporaryDirectory(prefix="pneuservo-bench-")
    stores.append(("journal", str(Path(tmp.name) / "study.log")))
    from .postgres import ServerUnavailable, temporary_server

    server = None
    try:
        server = temporary_server()
        stores.append(("postgresql", server.__enter__()))
    except ServerUnavailable as exc:
        server = None
        out.append(Measurement("tuning_overhead_postgresql", math.nan, "ms/trial", f"not measured: {exc}"))
    try:
        for name, url in stores:
            say(f"tuning: Optuna and {name} storage, {m} trials")
            t0 = time.perf_counter()
            o = run_study(_NoSimulation(), space, StudyConfig(name=f"bench-{name}", storage=url, trials=m,
                                                              population=pop), evaluate=_free_cost)
            wall = time.perf_counter() - t0
            out.append(measurement(f"tuning_overhead_{name}", 1e3 * wall / o.trials_this_run, "ms/trial",
                                   f"Optuna (TPE, {len(space)} dimensions) and the {name} storage per trial, "
                                   f"population {pop}, {m} trials, evaluation excluded", trials=m))
    finally:
        if server is not None:
            server.__exit__(None, None, None)
        tmp.cleanup()
    return out


def _tuned(controller, rig, trials, seed=0, **kw):
    from ..tuning.study import StudyConfig
    from ..tuning.tune import tune

    return tune(controller, rig, StudyConfig(trials=trials, seed=seed), **kw)


def bench_tuning_quality(quick: bool = False, say: Callable[[str], Any] = lambda s: None) -> list[Measurement]:
    """What tuning buys on the paper's rig, on sampled rigs, in robust mode, on rigs of other sizes."""
    from ..experiments.robustness import robustness_study
    from ..plant.rig_params import default_rig, load_rig
    from ..sim.rig_sampling import rig_from_sample, sample_rigs
    from ..tuning.report import tuned_gains_file

    out: list[Measurement] = []
    budget = 48 if quick else 400
    say(f"tuning quality: the paper's rig, {budget} trials")
    r = _tuned("apc", default_rig(), budget)
    c = r.comparison
    out.append(measurement("tuning_default_rig_cost_ratio", c["tuned"]["cost"] / c["shipped"]["cost"], "×",
                           f"tuned / shipped cost on the four-scenario set, paper's rig, {budget} TPE trials",
                           shipped=c["shipped"], tuned=c["tuned"], best_trial=r.outcome.best_trial,
                           wall_s=r.outcome.wall_time))

    n_rigs = 2 if quick else 8
    per_rig = 32 if quick else 400
    wins, rows = 0, []
    for i, s in enumerate(sample_rigs(n_rigs, seed=0)):
        say(f"tuning quality: sampled rig {i + 1}/{n_rigs}, {per_rig} trials")
        rr = _tuned("apc", rig_from_sample(s), per_rig)
        won = rr.comparison["tuned"]["cost"] < rr.comparison["shipped"]["cost"]
        wins += int(won)
        rows.append({"rig": i, "shipped": rr.comparison["shipped"]["cost"], "tuned": rr.comparison["tuned"]["cost"]})
    out.append(measurement("tuning_sampled_rigs_won", wins, "rigs",
                           f"of {n_rigs} rigs from the robustness sampler (seed 0), per-rig tuning ({per_rig} trials) "
                           "beat the shipped gains on that rig", rigs=rows, target_rigs=n_rigs))

    robust_rigs = 2 if quick else 8
    say(f"tuning quality: robust mode, {robust_rigs} sampled rigs, p90")
    rb = _tuned("apc", default_rig(), budget, robust=robust_rigs, aggregate="percentile", percentile=90.0,
                robust_seed=1)
    gains = tuned_gains_file(rb)
    n_study = 10 if quick else 100
    say(f"tuning quality: robustness study of {n_study} rigs, shipped and tuned gains")
    shipped = robustness_study(n_study, seed=7, controllers=["apc"])
    tuned = robustness_study(n_study, seed=7, controllers=["apc"], gains=gains)
    s0, s1 = shipped.summary()[0], tuned.summary()[0]
    for q in ("median", "p90"):
        out.append(measurement(f"tuning_robust_{q}_ratio", s1[f"{q}_mm"] / s0[f"{q}_mm"], "×",
                               f"robust-mode gains / shipped gains: {q} RMS error over the robustness study's "
                               f"{n_study} rigs (seed 7; tuned on {robust_rigs} rigs of seed 1)",
                               shipped_mm=s0[f"{q}_mm"], tuned_mm=s1[f"{q}_mm"]))

    rigs = [("paper", default_rig())] + [(f, load_rig(_examples() / f)) for f in RIG_FILES
                                         if (_examples() / f).is_file()]
    for name, rig in rigs:
        say(f"tuning quality: {name}, 40 % stroke sine, {budget} trials")
        sine = sine_40_percent(rig)
        rr = _tuned("apc", rig, budget, scenarios=[sine])
        pc = {k: 100 * v["per_scenario"][0]["rms_norm"] for k, v in rr.comparison.items()}
        out.append(measurement(f"tuning_sine40_{Path(name).stem}", pc["tuned"], "% p-p",
                               f"{name}: 1 Hz sine over 40 % of the {rig.cylinder.stroke * 1e3:.0f} mm stroke after "
                               f"rig-aware calibration and {budget} trials (shipped {pc['shipped']:.3f} %, start "
                               f"{pc['start']:.3f} %)", shipped_pct=pc["shipped"], start_pct=pc["start"],
                               bore_mm=rig.cylinder.bore * 1e3, mass_kg=rig.mechanics.total_mass))
    return out
