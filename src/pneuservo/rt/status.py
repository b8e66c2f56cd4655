"""What the user sees of a run: the live one-line status, the end summary, the lateness histogram.

The live line is drawn by the log writer's process (:mod:`pneuservo.rt.drain`), never by the
loop: formatting text in the loop's process costs it its timing (the GIL). The summary and
the histogram are made after the run from the log. This module imports nothing heavy at
module level (the writer process imports it).
"""

from __future__ import annotations

import math
import os
from typing import Any

__all__ = ["LiveStatus", "timing_statistics", "lateness_figure", "summary_lines"]


class LiveStatus:
    """A Rich live line on stderr: time, tracking error, misses, safe state.

    Parameters
    ----------
    spec : dict
        ``period`` (s), ``mode`` (``position``, ``force_chamber``, ``force_net``; ``open_loop``: the
        commands are shown instead of an error), ``a1``, ``a2``
        (m²), ``f_atm`` (N), ``columns`` (log column name → index), ``title``, ``duration`` (s).
    """

    def __init__(self, spec: dict[str, Any]):
        from rich.console import Console
        from rich.live import Live
        from rich.text import Text

        self.spec = spec
        self._text = Text
        self.console = Console(stderr=True, highlight=False)
        if not self.console.is_terminal and "COLUMNS" not in os.environ:  # a log or pipe: one line, not cut at 80
            self.console.width = 200
        self.live = Live(Text(f"{spec.get('title', '')}: starting"), console=self.console, refresh_per_second=4,
                         transient=False)
        self.live.start()

    def error(self, row) -> tuple[float, str]:
        """The tracking error of a log row, in display units."""
        c, s = self.spec["columns"], self.spec
        ref = row[c["ref"]]
        if s["mode"] == "position":
            return (row[c["x_meas"]] - ref) * 1e3, "mm"
        f1 = row[c["p1_meas"]] * s["a1"]
        if s["mode"] == "force_chamber":
            return f1 - ref, "N"
        return f1 - row[c["p2_meas"]] * s["a2"] - s["f_atm"] - ref, "N"

    def update(self, row) -> None:
        c = self.spec["columns"]
        t = row[c["k"]] * self.spec["period"]
        if self.spec["mode"] == "open_loop":  # a valve-command programme (rt/programme.py): no reference to track
            shown = f"u1 = {row[c['u1_cmd']]:6.3f} V  u2 = {row[c['u2_cmd']]:6.3f} V"
        else:
            e, unit = self.error(row)
            shown = f"error = {e:+8.3f} {unit}"
        safe = row[c["safe"]] > 0
        state = "[bold red]SAFE (5 V)[/]" if safe else "[green]running[/]"
        line = (f"{self.spec.get('title', '')}  t = {t:7.2f} / {self.spec.get('duration', math.nan):.2f} s  "
                f"{shown}  missed = {int(row[c['missed']])}  {state}")
        self.live.update(self._text.from_markup(line))

    def stop(self) -> None:
        self.live.stop()
        if not self.console.is_terminal:  # Rich ends its last render with a newline only on a terminal
            self.console.line()


def _percentiles(values, unit_scale: float) -> dict[str, float]:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"p50": math.nan, "p99": math.nan, "p99.9": math.nan, "max": math.nan}
    return {"p50": float(np.percentile(v, 50)) * unit_scale, "p99": float(np.percentile(v, 99)) * unit_scale,
            "p99.9": float(np.percentile(v, 99.9)) * unit_scale, "max": float(v.max()) * unit_scale}


def timing_statistics(columns: dict[str, Any], periods: int, misses: int) -> dict[str, Any]:
    """Lateness and phase times (µs) of a run's log columns, and misses per 10,000 periods.

    Parameters
    ----------
    columns : dict
        ``late``, ``read_time``, ``step_time``, ``write_time`` arrays (s).
    periods : int
        Deadlines the run went through.
    misses : int
        Missed periods.
    """
    out = {"lateness_us": _percentiles(columns["late"], 1e6)}
    for name in ("read_time", "step_time", "write_time"):
        out[f"{name.split('_')[0]}_us"] = _percentiles(columns[name], 1e6)
    out["periods"] = int(periods)
    out["misses"] = int(misses)
    out["misses_per_10k"] = 1e4 * misses / periods if periods else math.nan
    return out


def lateness_figure(late_s, period: float, title: str = ""):
    """Histogram of the wake-up lateness (µs, log count axis) with the period marked.

    Returns
    -------
    (fig, ax)
        A bare :class:`matplotlib.figure.Figure` (no pyplot: nothing registered, nothing to close).
    """
    import numpy as np
    from matplotlib.figure import Figure

    v = np.asarray(late_s, dtype=float)
    v = v[np.isfinite(v)] * 1e6
    fig = Figure(figsize=(7, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    if len(v):
        top = max(float(v.max()), period * 1e6 * 1.05, 1.0)
        bins = np.linspace(0.0, top, 120)
        ax.hist(np.clip(v, 0.0, None), bins=bins, color="tab:blue", log=True)
        for q, style in ((99, "--"), (99.9, ":")):
            x = float(np.percentile(v, q))
            ax.axvline(x, color="k", ls=style, lw=0.9, label=f"p{q:g} = {x:.1f} µs")
    ax.axvline(period * 1e6, color="tab:red", lw=1.2, label=f"one period ({period * 1e6:.0f} µs)")
    ax.set_xlabel("wake-up lateness after the deadline [µs]")
    ax.set_ylabel("periods")
    ax.set_title(title or "lateness", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig, ax


def summary_lines(report: dict[str, Any]) -> list[str]:
    """The end-of-run summary, one string per line (``report``: a run report's ``summary`` dict)."""
    lines = [f"{report['title']}: {report['samples']} samples in {report['duration_s']:.2f} s "
             f"({report['backend']}, timing {report['strategy']})"]
    t = report.get("timing", {})
    if t:
        late = t["lateness_us"]
        lines.append(f"  lateness p50 {late['p50']:.1f} µs, p99 {late['p99']:.1f} µs, p99.9 {late['p99.9']:.1f} µs, "
                     f"max {late['max']:.1f} µs; missed {t['misses']} of {t['periods']} periods "
                     f"({t['misses_per_10k']:.1f} per 10k)")
        lines.append(f"  read p99 {t['read_us']['p99']:.1f} µs, step p99 {t['step_us']['p99']:.1f} µs, "
                     f"write p99 {t['write_us']['p99']:.1f} µs")
    for item in report.get("rt_settings", []):
        lines.append(f"  real-time: {item}")
    if report.get("metrics"):
        m = report["metrics"]
        if "rms_error" in m and m["rms_error"] is not None and math.isfinite(m["rms_error"]):
            scale, unit = (1e3, "mm") if m.get("unit") == "m" else (1.0, m.get("unit", ""))
            lines.append(f"  RMS error {m['rms_error'] * scale:.4g} {unit} from t = {report.get('metrics_start', 0):g} s")
    log = report.get("log", {})
    if log:
        lines.append(f"  log: {log.get('rows', 0)} rows, {log.get('lost', 0)} lost"
                     + ("" if log.get("complete", True) else " (stream incomplete: rows recovered from memory)"))
    return lines
