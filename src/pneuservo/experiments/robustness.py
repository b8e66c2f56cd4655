"""Monte Carlo robustness study: the paper's controller and the baselines on sampled rigs.

The paper's argument for an *adaptive* deadband compensator is that real valves differ
from one another and change with wear and supply. This study makes that concrete:

1. :func:`sample_rigs` draws ``n`` rigs from the default rig, each with its own valve
   overlaps (four values: both sides of both valves), leakage of each valve, supply
   pressure, payload mass, Coulomb and viscous friction and a constant load
   (:class:`RobustnessRanges`; uniform, seeded, reproducible);
2. every sampled rig gets **its own deadband calibration run** (the built-in
   ``deadband_learning`` scenario on that rig, rod blocked), frozen afterwards — the
   paper's calibrate-then-freeze workflow (§4.1): a controller that is calibrated on
   the nominal rig and then run on a different valve would test the calibration, not
   the controller. The baselines need no calibration (``pid_deadband`` uses its fixed
   nominal deadband inverse, which is the point of that baseline);
3. each rig runs the position scenario (default ``position_adaptive``: 1 Hz sine,
   38 mm p-p) with every controller of
   :data:`~pneuservo.experiments.reproduce.CONTROLLER_LABELS`, with the same sensor-noise
   seed for all controllers of a rig (paired comparison);
4. the RMS position errors over the steady-state window are summarised per controller
   (:meth:`RobustnessStudy.summary`, box plots by :meth:`RobustnessStudy.plot`).

Runs go through :func:`pneuservo.runs.run` as batches of plans (local processes or Dask).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..params import ParameterError, check_flag, check_number
from ..sim.rig_sampling import SAMPLE_KEYS, RobustnessRanges, rig_from_sample, sample_rigs

__all__ = ["RobustnessRanges", "RobustnessStudy", "sample_rigs", "rig_from_sample", "robustness_study",
           "SAMPLE_KEYS", "OUTPUT_FILES"]

#: files :meth:`RobustnessStudy.save` writes into its folder
OUTPUT_FILES = ("robustness_runs.csv", "robustness_summary.csv", "robustness.json", "robustness.md",
                "robustness_boxplot.png")

#: metric columns carried into the study's rows
_METRICS = ("rms_error", "max_error", "rms_norm", "amplitude_ratio", "phase_lag_deg", "saturation_fraction", "finite")


def _study_metrics(result: Any, scenario: Any) -> dict[str, Any]:
    from ..sim.metrics import scenario_metrics

    m = scenario_metrics(result, scenario)
    return {k: m.get(k, math.nan) for k in _METRICS}


@dataclass
class RobustnessStudy:
    """Samples, one row per (rig, controller) run, and the summary per controller."""

    samples: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    controllers: tuple[str, ...]
    seed: int
    scenario: str
    calibrated: bool
    wall_time: float = 0.0
    simulated_time: float = 0.0
    ranges: dict[str, Any] = field(default_factory=dict)

    def to_pandas(self):
        """The rows as a pandas DataFrame (pandas is not a dependency of pneuservo: install it to use this)."""
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - pandas is a test dependency
            raise ImportError("RobustnessStudy.to_pandas needs pandas (pip install pandas); the rows are in .rows") from None
        return pd.DataFrame(self.rows)

    def errors_mm(self, controller: str) -> np.ndarray:
        """RMS position errors of one controller over all rigs, mm (NaN for a diverged run)."""
        return np.array([r["rms_error"] * 1e3 if r["finite"] else math.nan
                         for r in self.rows if r["controller"] == controller])

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: median, quartiles, 90th percentile, max of the RMS error (mm), and
        how often it beats every other controller on the same rig."""
        by_rig: dict[int, dict[str, float]] = {}
        for r in self.rows:
            by_rig.setdefault(r["rig"], {})[r["controller"]] = r["rms_error"] if r["finite"] else math.inf
        out = []
        for c in self.controllers:
            e = self.errors_mm(c)
            ok = e[np.isfinite(e)]
            wins = sum(1 for d in by_rig.values() if c in d and d[c] <= min(d.values()))
            q = np.percentile(ok, [25, 50, 75, 90]) if ok.size else [math.nan] * 4
            out.append({
                "controller": c, "runs": int(e.size), "finite": int(ok.size),
                "median_mm": float(q[1]), "p25_mm": float(q[0]), "p75_mm": float(q[2]), "p90_mm": float(q[3]),
                "max_mm": float(ok.max()) if ok.size else math.nan,
                "mean_mm": float(ok.mean()) if ok.size else math.nan,
                "best_on_rig_fraction": wins / max(len(by_rig), 1),
                "calibration_at_bound": int(sum(1 for r in self.rows if r["controller"] == c and r["cal_at_bound"])),
            })
        return out

    def summary_markdown(self) -> str:
        """The summary as a Markdown table."""
        lines = [
            f"Robustness study: {len(self.samples)} sampled rigs × {len(self.controllers)} controllers, "
            f"scenario `{self.scenario}`, seed {self.seed}, "
            + ("each rig with its own deadband calibration run." if self.calibrated else "nominal deadband (no per-rig calibration)."),
            "",
            "| controller | runs | finite | median RMS / mm | IQR / mm | p90 / mm | max / mm | best on rig "
            "| deadband learning at bound |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for s in self.summary():
            lines.append(f"| {s['controller']} | {s['runs']} | {s['finite']} | {s['median_mm']:.3f} | "
                         f"{s['p25_mm']:.3f}–{s['p75_mm']:.3f} | {s['p90_mm']:.3f} | {s['max_mm']:.3f} | "
                         f"{100 * s['best_on_rig_fraction']:.0f} % | {s['calibration_at_bound']} |")
        return "\n".join(lines) + "\n"

    def plot(self):
        """Box plots of the RMS position error per controller; returns ``(fig, axes)``."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8, 4.5), layout="constrained")
        ax = fig.subplots(1, 1)
        data = [self.errors_mm(c) for c in self.controllers]
        data = [d[np.isfinite(d)] for d in data]
        ax.boxplot(data, tick_labels=list(self.controllers), showfliers=True, whis=(5, 95))
        ax.set_yscale("log")
        ax.set_ylabel("RMS position error / mm (log)")
        ax.set_title(f"{len(self.samples)} sampled rigs (overlap, leakage, supply, mass, friction, load); "
                     "whiskers 5–95 %", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3, which="both")
        return fig, np.array([ax])

    def to_json(self) -> dict[str, Any]:
        return {"seed": self.seed, "scenario": self.scenario, "calibrated": self.calibrated,
                "controllers": list(self.controllers), "ranges": self.ranges, "samples": self.samples,
                "summary": self.summary(), "runs": self.rows,
                "wall_time_s": self.wall_time, "simulated_time_s": self.simulated_time}

    def save(self, out_dir: str | os.PathLike, overwrite: bool = False) -> list[Path]:
        """Write ``robustness_runs.csv``, ``robustness_summary.csv``, ``robustness.json``,
        ``robustness.md`` and ``robustness_boxplot.png`` (nothing if any exists, unless
        ``overwrite``)."""
        import csv
        import io

        from ..files import check_writable, save_figure, write_json, write_text

        out = Path(out_dir)
        names = OUTPUT_FILES
        for name in names:
            check_writable(out / name, overwrite)

        def csv_text(rows: list[dict[str, Any]]) -> str:
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            return buf.getvalue()

        paths = [write_text(out / names[0], csv_text(self.rows), overwrite),
                 write_text(out / names[1], csv_text(self.summary()), overwrite),
                 write_json(out / names[2], self.to_json(), overwrite, indent=1),
                 write_text(out / names[3], self.summary_markdown(), overwrite)]
        fig, _ = self.plot()
        paths.append(save_figure(fig, out / names[4], overwrite, dpi=120))
        return paths


def robustness_study(
    n: int = 500,
    seed: int = 0,
    *,
    controllers: Sequence[str] | None = None,
    scenario: str = "position_adaptive",
    duration: float | None = None,
    ranges: RobustnessRanges | None = None,
    calibrate: bool = True,
    workers: int | None = None,
    backend: str = "local",
    client: Any = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], Any] | None = None,
    gains: Any = None,
) -> RobustnessStudy:
    """Sample ``n`` rigs and run every controller on each (see the module docstring).

    Parameters
    ----------
    n, seed : int
        Number of sampled rigs and the seed of the sampler (noise seeds derive from it).
    controllers : sequence of str, optional
        Labels of :data:`~pneuservo.experiments.reproduce.CONTROLLER_LABELS`; default all.
    scenario : str
        Built-in position scenario (or TOML path) every run uses.
    duration : float, optional
        Shorter or longer runs than the scenario's, s (the metrics window keeps its
        start, or starts one reference period before the end if that is earlier).
    ranges : RobustnessRanges, optional
    calibrate : bool
        Give each sampled rig its own deadband-learning run (the paper's workflow); if
        false the paper's controller starts from its nominal initial deadband.
    workers, backend, client, scheduler :
        As :func:`pneuservo.runs.run`.
    progress : callable, optional
        ``progress(done, total)`` over all runs (calibrations included).
    gains : GainsFile, optional
        Gains from ``pneuservo tune`` for the runs of its controller (the calibrations keep
        the shipped gains).
    """
    import time

    from ..runs import run
    from ..sim.plan import prepare, prepare_learning
    from ..sim.scenario import Calibration, Mode, resolve_scenario, with_gains
    from .reproduce import CONTROLLER_LABELS

    labels = tuple(CONTROLLER_LABELS) if controllers is None else tuple(controllers)
    if not labels:
        raise ParameterError("robustness_study: controllers is empty")
    unknown = [c for c in labels if c not in CONTROLLER_LABELS]
    if unknown:
        raise ParameterError(f"robustness_study: unknown controller {unknown[0]!r}; "
                             f"allowed: {', '.join(CONTROLLER_LABELS)}")
    base = resolve_scenario(scenario)
    if base.mode is not Mode.POSITION:
        raise ParameterError(f"robustness_study: scenario {scenario!r} is a {base.mode.value} scenario; "
                             "the study compares position controllers")
    base = base.replace(calibration=Calibration.NONE)
    if duration is not None:
        check_number("robustness_study: duration", duration, 0.0, math.inf, "s", lo_open=True, hi_open=True)
        period = 1.0 / getattr(base.reference, "frequency", 1.0)
        start = min(base.metrics_start, max(0.0, duration - period))  # keep one reference period
        base = base.replace(duration=float(duration), metrics_start=start)
    check_flag("robustness_study: calibrate", calibrate)  # a truthy "no" would calibrate
    samples = sample_rigs(n, seed, ranges)
    ranges = RobustnessRanges() if ranges is None else ranges
    needs_cal = calibrate and any(CONTROLLER_LABELS[c].get("controller") is None for c in labels)
    n_cal = len(samples) if needs_cal else 0
    total = n_cal + len(samples) * len(labels)
    t0 = time.perf_counter()
    common = dict(workers=workers, backend=backend, client=client, scheduler=scheduler)

    cals: list[Any] = [None] * len(samples)
    if needs_cal:
        learned = run([prepare_learning(rig_from_sample(s)) for s in samples],
                      progress=None if progress is None else (lambda d, _t: progress(d, total)), **common)
        cals = [f.calibration for f in learned.finals]
    plans = []
    for s, cal in zip(samples, cals):
        rig = rig_from_sample(s)
        for label in labels:
            changes = dict(CONTROLLER_LABELS[label])
            is_apc = changes.get("controller") is None
            sc = base.replace(seed=s["noise_seed"], **changes)
            if gains is not None and gains.controller == sc.controller.value:
                sc = with_gains(sc, gains)
            desc = {"rig": s["rig"], "controller": label}
            plans.append(prepare(sc, rig=rig, rig_defaults=False, calibration=cal if is_apc else None,
                                 description=desc))
    batch = run(plans, metrics=_study_metrics,
                progress=None if progress is None else (lambda d, _t: progress(n_cal + d, total)), **common)
    rows = []
    for row in batch.rows:
        s = samples[row["rig"]]
        full = {"rig": row["rig"], "controller": row["controller"]}
        full.update({k: row.get(k, math.nan) for k in _METRICS})
        full.update({k: s[k] for k, _ in SAMPLE_KEYS})
        full["noise_seed"] = s["noise_seed"]
        cal = cals[row["rig"]]
        if cal is None or CONTROLLER_LABELS[row["controller"]].get("controller") is not None:
            full.update(cal_d_n1=math.nan, cal_d_p1=math.nan, cal_d_n2=math.nan, cal_d_p2=math.nan)
        else:  # the learned deadband this run used, and whether learning ran into its upper bound
            full.update(cal_d_n1=cal.valve1.d_n, cal_d_p1=cal.valve1.d_p, cal_d_n2=cal.valve2.d_n,
                        cal_d_p2=cal.valve2.d_p)
        full["cal_at_bound"] = _at_bound(cal) if CONTROLLER_LABELS[row["controller"]].get("controller") is None else False
        rows.append(full)
    wall = time.perf_counter() - t0
    simulated = batch.simulated_time + n_cal * _calibration_duration()
    return RobustnessStudy(samples, rows, labels, int(seed), base.name, bool(needs_cal), wall, simulated,
                           {k: list(v) for k, v in dataclasses.asdict(ranges).items()})


def _at_bound(cal: Any) -> bool:
    """True if a learned boundary sits at the controller's projection bound ``d_max``."""
    if cal is None:
        return False
    d_max = float(cal.settings.get("d_max", math.inf))
    ds = (cal.valve1.d_n, cal.valve1.d_p, cal.valve2.d_n, cal.valve2.d_p)
    return bool(any(d >= d_max * (1.0 - 1e-4) for d in ds))


def _calibration_duration() -> float:
    from ..sim.scenario import builtin_scenario

    return builtin_scenario("deadband_learning").duration
