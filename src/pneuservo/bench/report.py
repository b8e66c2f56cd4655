"""Benchmark figures and their report: :class:`Measurement` (value, unit, target, margin), :class:`BenchReport`."""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

__all__ = ["Measurement", "BenchReport", "TARGETS", "target_of", "measurement", "best_time", "machine_info"]

#: Every benchmark's target, one table (README, docs/performance.md and the guides that quote them): figure name →
#: (target, unit, ">=" or "<="). A name with ``*`` is a family (``fnmatch``: ``*`` stands for any text, e.g. a
#: rig's name); :func:`target_of` looks a figure up here.
TARGETS: dict[str, tuple[float, str, str]] = {
    # simulation speed, start-up, memory (loops.py, startup.py)
    "closed_loop_rtf_kernel": (600.0, "× real time", ">="),
    "closed_loop_rtf_run_scenario": (600.0, "× real time", ">="),
    "cold_start": (5.0, "s", "<="),
    "warm_start": (0.7, "s", "<="),
    "help": (1.0, "s", "<="),
    "memory_1000_runs": (1024.0, "MB", "<="),
    # twice as fast as the 500 rigs in 46 s of docs/performance.md (before the persistent pool)
    "robustness_1000_rigs": (46.0, "s", "<="),
    # ratios to the C references timed in the same run (c_reference.py)
    "ratio_closed_loop_kernel_to_c_single": (1.0, "×", ">="),
    "ratio_run_scenario_to_c_single": (0.9, "×", ">="),
    "ratio_batch_2_cores_to_c_simd": (0.6, "×", ">="),
    # the real-time runtime (realtime.py; docs/realtime.md)
    "rt_loop_overhead": (10.0, "µs", "<="),
    "rt_lateness_p99_sleep_spin_rt": (100.0, "µs", "<="),
    "rt_fault_to_safe_hil": (2.0, "periods", "<="),
    "rt_fault_to_safe_in_process": (2.0, "periods", "<="),
    # the loop's lateness with a browser attached within 10 % of without (view.py; docs/view.md)
    "view_lateness_p99_ratio": (1.10, "-", "<="),
    "view_lateness_p99_ratio_rt": (1.10, "-", "<="),
    "view_lateness_p99_ratio_rt_pinned": (1.10, "-", "<="),
    # identification from 60 s of logs in under 2 minutes, and what it recovers (identify.py; docs/identify.md)
    "identify_wall_60s": (120.0, "s", "<="),
    "identify_recovery_error_*": (10.0, "%", "<="),
    "identify_heldback_nrmse_*": (2.0, "%", "<="),
    # tuning (tuning.py; docs/tuning.md)
    "tuning_trials_per_minute": (60.0, "trials/min", ">="),
    "tuning_default_rig_cost_ratio": (1.0, "×", "<="),
    "tuning_sampled_rigs_won": (8.0, "rigs", ">="),
    "tuning_robust_median_ratio": (1.0, "×", "<="),
    "tuning_robust_p90_ratio": (1.0, "×", "<="),
    "tuning_sine40_*": (1.0, "% p-p", "<="),
    # the chain on plants that are not pneuservo's (transfer.py, ``bench --transfer``):
    # ``transfer_<rig>_<figure>[_<gains>]``; the chatter ratio's target is "< 1" (below the tuning's chatter
    # limit), written as ≤ 1: a margin has no strict form
    "transfer_*_1hz_rms_pct*": (0.5, "% p-p", "<="),
    "transfer_*_rms_ratio*": (1.10, "×", "<="),
    "transfer_*_chatter_ratio*": (1.0, "×", "<="),
    "transfer_*_prediction_width_ratio*": (3.0, "×", "<="),
}


def target_of(name: str) -> tuple[float, str, str] | None:
    """``(target, unit, direction)`` of the figure ``name`` in :data:`TARGETS` (its own entry, else the first family
    that matches), or None: a figure without a target."""
    import fnmatch

    if name in TARGETS:
        return TARGETS[name]
    return next((t for pattern, t in TARGETS.items() if "*" in pattern and fnmatch.fnmatchcase(name, pattern)), None)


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
        if self.target is None or not math.isfinite(self.value) or self.value < 0:
            return None
        if self.value == 0:  # nothing at all: meets any "≤" target, misses any "≥" one
            return math.inf if self.direction == "<=" else 0.0
        return self.value / self.target if self.direction == ">=" else self.target / self.value

    @property
    def met(self) -> bool | None:
        m = self.margin
        return None if m is None else m >= 1.0


def measurement(name: str, value: float, unit: str, description: str, **details: Any) -> Measurement:
    """A :class:`Measurement` with its target from :data:`TARGETS` (none if it has none)."""
    target = target_of(name)
    if target is None:
        return Measurement(name, float(value), unit, description, details=details)
    return Measurement(name, float(value), unit, description, target[0], target[2], details)


def best_time(fn: Callable[[], Any], repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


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
        from ..files import write_text

        return write_text(path, json.dumps(self.to_json(), indent=1, default=float) + "\n", overwrite)

    def table(self):
        """A Rich table: measured value, target, margin (≥ 1: met)."""
        from rich.table import Table

        load = self.machine.get("load_before", ["?"])[0], self.machine.get("load_after", ["?"])[0]
        t = Table(title=f"pneuservo bench{' --quick' if self.quick else ''} — {self.machine.get('cpu', '')}, "
                        f"{self.machine.get('cpus')} CPUs, load {load[0]} → {load[1]}")
        for col, kw in (("benchmark", {"style": "cyan", "overflow": "fold"}), ("measured", {"justify": "right", "style": "bold"}),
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


def machine_info() -> dict[str, Any]:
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


