"""Figures in the paper's layout. Every function returns ``(fig, axes)``; only the CLI saves.

Layouts (paper §4): deadband learning (Fig. 4) shows the learned boundaries and the
force RMS error per period; force tracking (Fig. 5-9) shows the desired and actual
base-chamber force and the valve command; position tracking (Fig. 10-17) shows
desired and actual position, the valve commands, the chamber forces and the adapted
parameters. :func:`plot_comparison` overlays the controllers of one scenario.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..sim.result import SimResult

__all__ = ["plot_deadband_learning", "plot_force_tracking", "plot_position_tracking", "plot_comparison",
           "plot_result"]


def _figure(rows: int, figsize: tuple[float, float], **grid):
    """A bare Figure (no pyplot: no backend switch, nothing registered globally) and its axes column."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(rows, 1, sharex=True, squeeze=False, **grid)[:, 0]


def _title(fig, result: SimResult, extra: str = "") -> None:
    sc = result.metadata.get("scenario", {})
    text = f"{sc.get('paper_figure', '')} {sc.get('name', '')}".strip()
    fig.suptitle(text + (f" — {extra}" if extra else ""), fontsize=10)


def plot_deadband_learning(result: SimResult, period_t: np.ndarray, period_rms: np.ndarray,
                           true_overlaps: dict | None = None):
    """Fig. 4: boundaries d_n, d_p of both valves and the per-period force RMS error.

    ``true_overlaps`` (simulation only) draws the valves' true overlaps, scaled to the
    model's boundary ((n/(n−1)) · overlap, the boundary whose linear region meets zero
    flow at the overlap).
    """
    fig, axes = _figure(3, (8, 7))
    t = result.t
    for ax, valve, name in ((axes[0], 1, "base"), (axes[1], 2, "rod")):
        ax.plot(t, result[f"d_n{valve}"], label=f"d_n ({name})")
        ax.plot(t, result[f"d_p{valve}"], label=f"d_p ({name})")
        ax.plot(t, result[f"b0_{valve}"], label=f"b0 ({name})", lw=0.8, alpha=0.7)
        if true_overlaps:
            for key, style in (("n", ":"), ("p", "--")):
                v = true_overlaps.get(f"{key}{valve}")
                if v is not None:
                    ax.axhline(v, color="k", ls=style, lw=0.8, label=f"true-equivalent d_{key}")
        ax.set_ylabel("V")
        ax.legend(fontsize=7, ncol=3, loc="upper right")
        ax.grid(True, alpha=0.3)
    axes[2].semilogy(period_t, period_rms, "o-", ms=3, label="RMS f̃1 per period")
    axes[2].set_ylabel("N")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(fontsize=7)
    axes[2].grid(True, which="both", alpha=0.3)
    _title(fig, result, "deadband learning")
    return fig, axes


def plot_force_tracking(result: SimResult, chamber: int = 1):
    """Fig. 5-9: desired vs actual chamber force, and that chamber's valve command."""
    fig, axes = _figure(2, (8, 5), gridspec_kw={"height_ratios": [2, 1]})
    t = result.t
    axes[0].plot(t, result[f"f{chamber}_d"], "k--", lw=1.0, label=f"f{chamber} desired")
    axes[0].plot(t, result[f"f{chamber}"], lw=1.0, label=f"f{chamber} actual")
    axes[0].set_ylabel("N")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, result[f"u{chamber}"], lw=0.8, label=f"u{chamber}")
    axes[1].axhline(5.0, color="k", lw=0.5)
    axes[1].set_ylabel("V")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    _title(fig, result, "base-chamber force tracking" if chamber == 1 else "rod-chamber force tracking")
    return fig, axes


def plot_position_tracking(result: SimResult):
    """Fig. 10-17: position, valve commands, chamber forces (desired/actual), adapted Θ."""
    has_theta = "theta_m" in result
    n = 4 if has_theta else 3
    fig, axes = _figure(n, (8, 2.1 * n + 0.5))
    t = result.t
    axes[0].plot(t, 1e3 * result["x_d"], "k--", lw=1.0, label="x desired")
    axes[0].plot(t, 1e3 * result["x"], lw=1.0, label="x actual")
    if np.any(result["f_ext"] != 0):
        ax2 = axes[0].twinx()
        ax2.plot(t, result["f_ext"], color="tab:red", lw=0.7, alpha=0.6, label="external force")
        ax2.set_ylabel("N", color="tab:red")
    axes[0].set_ylabel("mm")
    axes[0].legend(fontsize=8, loc="upper left")
    axes[1].plot(t, result["u1"], lw=0.7, label="u1 (base)")
    axes[1].plot(t, result["u2"], lw=0.7, label="u2 (rod)")
    axes[1].axhline(5.0, color="k", lw=0.5)
    axes[1].set_ylabel("V")
    axes[1].legend(fontsize=8, loc="upper right")
    if "f1_d" in result:
        axes[2].plot(t, result["f1_d"], "--", lw=0.8, color="tab:blue", label="f1 desired")
        axes[2].plot(t, result["f2_d"], "--", lw=0.8, color="tab:orange", label="f2 desired")
    axes[2].plot(t, result["f1"], lw=0.8, color="tab:blue", label="f1")
    axes[2].plot(t, result["f2"], lw=0.8, color="tab:orange", label="f2")
    axes[2].set_ylabel("N")
    axes[2].legend(fontsize=7, ncol=2, loc="upper right")
    if has_theta:
        ax = axes[3]
        for name, label in (("theta_m", "m [kg]·100"), ("theta_c", "c [N·s/m]"), ("theta_k", "k [N/m]/100"),
                            ("theta_eta", "η [N]")):
            scale = {"theta_m": 100.0, "theta_k": 0.01}.get(name, 1.0)
            ax.plot(t, scale * result[name], lw=0.9, label=label)
        ax.set_ylabel("Θ (scaled)")
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    _title(fig, result)
    return fig, axes


def plot_comparison(results: Sequence[tuple[str, SimResult]], last_seconds: float = 3.0):
    """Position tracking of several controllers on one scenario: x and error, last seconds."""
    fig, axes = _figure(2, (8, 5))
    first = results[0][1]
    sel = first.t >= first.t[-1] - last_seconds
    axes[0].plot(first.t[sel], 1e3 * first["x_d"][sel], "k--", lw=1.2, label="desired")
    for label, res in results:
        s = res.t >= res.t[-1] - last_seconds
        axes[0].plot(res.t[s], 1e3 * res["x"][s], lw=0.9, label=label)
        axes[1].plot(res.t[s], 1e3 * res["e_x"][s], lw=0.9, label=label)
    axes[0].set_ylabel("x [mm]")
    axes[1].set_ylabel("error [mm]")
    axes[1].set_xlabel("time [s]")
    axes[0].legend(fontsize=7, ncol=3)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    _title(fig, first, "controllers compared")
    return fig, axes


def plot_result(result: SimResult):
    """The paper-layout figure for any result (position or force mode)."""
    if result.metadata.get("mode") == "position":
        return plot_position_tracking(result)
    return plot_force_tracking(result, 1)
