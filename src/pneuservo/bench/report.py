"""Benchmark figures and their report: :class:`Measurement` (value, unit, target, margin), :class:`BenchReport`;
the README's speed table generated from a report (:func:`render_speed_block`, the rows of :data:`SPEED_ROWS`;
``pneuservo bench --readme FILE`` writes it between ``<!-- bench:speed:begin -->`` and ``…:end -->``)."""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

__all__ = ["Measurement", "BenchReport", "TARGETS", "target_of", "measurement", "best_time", "machine_info",
           "command_line", "SpeedRow", "SPEED_ROWS", "README_TAG", "SPEED_BLOCK", "render_speed_block",
           "load_bench_json"]

#: Every benchmark's target, one table (README, docs/performance.md and the guides that quote them): figure name →
#: (target, unit, ">=" or "<="). A name with ``*`` is a family (``fnmatch``: ``*`` stands for any text, e.g. a
#: rig's name); :func:`target_of` looks a figure up here.
TARGETS: dict[str, tuple[float, str, str]] = {
    # simulation speed, start-up, memory (loops.py, startup.py)
    "closed_loop_rtf_kernel": (600.0, "× real time", ">="),
    "closed_loop_rtf_run_scenario": (600.0, "× real time", ">="),
    # the design budgets of one plant substep and one controller step called from Python (loops.py)
    "plant_substep": (250.0, "ns", "<="),
    "controller_step_python": (5.0, "µs", "<="),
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
    "transfer_*_chatter_vs_shipped*": (1.0, "×", "<="),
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
            "platform": platform.platform(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "command": command_line(),
            "load_before": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def command_line(argv: list[str] | None = None) -> str:
    """The command that is running (``sys.argv`` by default), with the program named ``pneuservo`` when it is
    pneuservo's console script or ``python -m pneuservo``."""
    import shlex
    import sys

    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return ""
    program = os.path.basename(argv[0])
    if program == "pneuservo" or argv[0].endswith(os.path.join("pneuservo", "__main__.py")):
        program = "pneuservo"
    return shlex.join([program, *argv[1:]])




#: the tag and name of the README's generated speed table: ``<!-- bench:speed:begin -->`` … ``<!-- bench:speed:end -->``
README_TAG = "bench"
SPEED_BLOCK = "speed"


@dataclass(frozen=True)
class SpeedRow:
    """One row of the README's speed table: ``label`` (what is measured, full-run sizes), ``measured`` (a template
    whose ``{figure:unit}`` fields are figure names of a full :func:`~pneuservo.bench.run_benchmarks` report, each
    followed by the unit it is shown with, e.g. ``{cold_start: s}``) and
    ``judged`` (the figures the target column states, in order; None: a figure without a target, "–")."""

    label: str
    measured: str
    judged: tuple[str | None, ...]


#: the README's headline figures, in the table's order (docs/performance.md describes every figure)
SPEED_ROWS: tuple[SpeedRow, ...] = (
    SpeedRow("batch (`pneuservo.run(plans)`, 256 × 10 s runs, set-up and metrics included), 2 workers / C SIMD batch, "
             "2 threads",
             "{batch_2_cores} / {c_simd_2_threads} sim s per wall s: {ratio_batch_2_cores_to_c_simd:×}",
             ("ratio_batch_2_cores_to_c_simd",)),
    SpeedRow("the same, 2 workers / 1 worker", "{batch_scaling_2_vs_1:×}", (None,)),
    SpeedRow("closed loop, 10 s 1 Hz position scenario, compiled loop / C single run",
             "{closed_loop_rtf_kernel:×} / {c_single_rtf:×} real time: {ratio_closed_loop_kernel_to_c_single:×}",
             ("ratio_closed_loop_kernel_to_c_single",)),
    SpeedRow("whole `pneuservo.run(plan)` / C single run",
             "{closed_loop_rtf_run_scenario:×} / {c_single_rtf:×}: {ratio_run_scenario_to_c_single:×}",
             ("ratio_run_scenario_to_c_single",)),
    SpeedRow("robustness study, 1000 rigs (`pneuservo robustness --n 1000`, 2 workers)", "{robustness_1000_rigs: s}",
             ("robustness_1000_rigs",)),
    SpeedRow("cold start (fresh process, empty cache: import + compile + first 10 s run)", "{cold_start: s}",
             ("cold_start",)),
    SpeedRow("warm start (fresh process, cached kernels: import + load + 10 s run)", "{warm_start: s}", ("warm_start",)),
    SpeedRow("plant: one RK4 substep (10 per 1 ms sample)", "{plant_substep: ns}", ("plant_substep",)),
    SpeedRow("controller step from Python / inside a compiled loop",
             "{controller_step_python: µs} / {controller_step_compiled: ns}", ("controller_step_python", None)),
    SpeedRow("`pneuservo --help` (fresh process)", "{help: s}", ("help",)),
    SpeedRow("1000-run batch, peak memory, no traces (parent + largest worker)", "{memory_1000_runs: MB}",
             ("memory_1000_runs",)),
)


def _decimals(value: float) -> int:
    """Decimals shown for a figure: about three significant digits, none from 100 up."""
    return 0 if abs(value) >= 100 else 1 if abs(value) >= 10 else 2


def _meets(value: float, target: float, direction: str) -> bool:
    return value >= target if direction == ">=" else value <= target


def _shown(value: float, target: tuple[float, str, str] | None) -> str:
    """``value`` as the table shows it; with more decimals when the rounded figure would seem to meet a target the
    figure misses (or the reverse), so the shown number always agrees with its met / missed mark."""
    digits = _decimals(value)
    text = f"{value:.{digits}f}"
    while target is not None and digits < 6 and _meets(float(text), target[0], target[2]) != _meets(value, target[0], target[2]):
        digits += 1
        text = f"{value:.{digits}f}"
    return text


def _target_text(target: tuple[float, str, str] | None) -> str:
    if target is None:
        return "–"
    value, unit, direction = target
    sign = "≥" if direction == ">=" else "≤"
    return f"{sign} {value:g}{unit}" if unit == "×" else f"{sign} {value:g} {unit}"


def _figure_target(m: Measurement) -> tuple[float, str, str] | None:
    """The figure's target as its report states it, else the one table's (a report saved before the figure had
    one); the unit the one table states it in."""
    table = target_of(m.name)
    if m.target is not None and m.direction:
        return (m.target, table[1] if table else m.unit, m.direction)
    return table


def _speed_row(row: SpeedRow, by_name: dict[str, Measurement]) -> str:
    import string

    fields = [(f, unit or "") for _, f, unit, _ in string.Formatter().parse(row.measured) if f]
    present = all(f in by_name and math.isfinite(by_name[f].value) for f, _ in fields)
    targets = [None if f is None else _figure_target(by_name[f]) if f in by_name else target_of(f) for f in row.judged]
    target_cells = " / ".join(_target_text(t) for t in targets)
    if not present:
        return f"| {row.label} | not measured | {target_cells} | – |"
    judged = {f: t for f, t in zip(row.judged, targets) if f is not None and t is not None}
    text, missed = "", []
    for literal, f, unit, _ in string.Formatter().parse(row.measured):
        text += literal
        if not f:
            continue
        value = by_name[f].value
        cell = _shown(value, judged.get(f)) + (unit or "")
        if f in judged and not _meets(value, judged[f][0], judged[f][2]):
            missed.append(f)
            cell = f"**{cell}**"
        text += cell
    met = "–" if not judged else "**no**" if missed else "yes"
    return f"| {row.label} | {text} | {target_cells} | {met} |"


def _machine_line(machine: dict[str, Any], quick: bool) -> str:
    def load(key: str) -> str:
        value = machine.get(key)
        return f"{value[0]:.2f}" if value else "?"

    line = (f"Measured by `{machine.get('command') or 'pneuservo bench'}` on {machine.get('date') or 'an unrecorded date'}: "
            f"{machine.get('cpu') or 'an unrecorded CPU'}, {machine.get('cpus', '?')} CPUs, load average (1 min) "
            f"{load('load_before')} before, {load('load_after')} after; Python {machine.get('python', '?')}, "
            f"Numba {machine.get('numba', '?')}.")
    return line + (" A --quick run: tiny sizes, not figures to quote." if quick else "")


def render_speed_block(report: BenchReport) -> str:
    """The README's speed table (the body of its ``bench:speed`` block) from ``report``: a line naming the machine,
    date and command (the report's ``machine``), then one row per :data:`SPEED_ROWS` entry: the measured figures
    with units (bold: a missed target), the targets (:data:`TARGETS`) and whether they are met."""
    by_name = {m.name: m for m in report.measurements}
    lines = [_machine_line(report.machine, report.quick), "", "| benchmark | measured | target | met |",
             "|---|---:|---:|:---:|"]
    lines += [_speed_row(row, by_name) for row in SPEED_ROWS]
    lines += ["", "Figures in bold miss their target; each ratio's two figures are the medians of rounds timed in turn "
              "in the same run."]
    return "\n".join(lines)


def load_bench_json(path: str | os.PathLike, option: str = "--from-json") -> BenchReport:
    """The :class:`BenchReport` a ``pneuservo bench --out`` JSON file holds (:meth:`BenchReport.to_json`);
    :class:`~pneuservo.params.ParameterError` naming ``option`` and the file when it is not one."""
    from ..params import ParameterError

    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise ParameterError(f"{option} {path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParameterError(f"{option} {path}: not a JSON file ({exc.__class__.__name__})") from None
    fields = {"name", "value", "unit", "description", "target", "direction", "details"}
    try:
        rows = data["measurements"]
        measurements = [Measurement(**{k: v for k, v in row.items() if k in fields}) for row in rows]
        if not all(isinstance(m.name, str) and isinstance(m.value, (int, float)) for m in measurements):
            raise TypeError
        machine, quick = dict(data["machine"]), bool(data["quick"])
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ParameterError(f"{option} {path}: not a pneuservo bench JSON file (needs 'quick', 'machine' and "
                             "'measurements' with each figure's name, value, unit and description)") from None
    for m in measurements:
        m.value = float(m.value)
    return BenchReport(measurements, machine, quick)
