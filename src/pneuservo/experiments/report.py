"""What ``pneuservo reproduce`` writes besides its figures: ``report.md`` (:func:`render_report`) and the
README's generated result tables (:func:`render_readme_blocks`: the marked blocks ``reproduce --readme
FILE`` replaces, :func:`update_readme_blocks`), from a :class:`~pneuservo.experiments.reproduce.Reproduction`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..files import marked_block, replace_marked_blocks
from .reproduce import (
    CALIBRATION,
    CONTROLLER_LABELS,
    PAPER_DEADBAND,
    Claim,
    Reproduction,
    paper_deadband_errors,
    threshold_text,
)

__all__ = ["render_report", "render_readme_blocks", "readme_block", "update_readme_blocks", "README_BLOCKS",
           "POSITION_LABELS", "README_TAG"]


def _fmt(v: Any, scale: float = 1.0, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v * scale:.{digits}f}"


def _range(c: Claim) -> str:
    if len(c.values) > 1:
        return f"{c.value:.3g} [{c.minimum:.3g} – {c.maximum:.3g}]"
    return f"{c.value:.3g}"


def _cell(text: str) -> str:
    """``text`` for a Markdown table cell (a bare ``|`` would end the cell)."""
    return text.replace("|", "\\|")


def _share(c: Claim) -> str:
    return f"{sum(c.holds)}/{len(c.holds)}" if c.holds else ("1/1" if c.passed else "0/1")


#: the README's names of the position experiments
POSITION_LABELS = {
    "position_adaptive": "1 Hz sine",
    "position_loaded": "1 Hz sine, 16.9 N weight, vertical",
    "position_sine_5hz": "5 Hz sine",
    "position_impacts": "1 Hz sine with impacts",
    "position_step_load": "1 Hz sine, 25 N step load at 6 s",
    "position_square_1hz": "1 Hz square",
    "position_sawtooth_1hz": "1 Hz sawtooth",
}
README_BLOCKS = ("claims", "position-rms")
#: the tag of the README's blocks ``reproduce --readme`` writes (``<!-- reproduce:NAME:begin -->``)
README_TAG = "reproduce"


def render_readme_blocks(rep: Reproduction) -> dict[str, str]:
    """The README's generated blocks (name → Markdown, without the markers): ``claims`` (the count
    and the claims table) and ``position-rms`` (RMS position error per experiment and controller,
    the median over the seeds)."""
    n = rep.n_seeds
    passed = sum(c.passed for c in rep.claims)
    failed = [c for c in rep.claims if not c.passed]
    head = f"**{passed} of the {len(rep.claims)} checks pass** over {n} noise seed{'s' if n > 1 else ''}"
    head += (f"; {len(failed)} claim{'s' if len(failed) > 1 else ''} of the paper "
             f"{'are' if len(failed) > 1 else 'is'} not reproduced:" if failed else ":")
    lines = [head, "", "| claim (paper figure) | measured | median [min – max] | threshold | threshold from | "
             "holds on | result |", "|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for c in rep.claims:
        origin, _, why = c.threshold_source.partition(": ")
        if why and f"{origin}: {why}" not in notes:
            notes.append(f"{origin}: {why}")
        note = notes.index(f"{origin}: {why}") + 1 if why else None
        lines.append(f"| {_cell(c.text)} ({c.figure}) | {_cell(c.measured)} | {_range(c)} | {threshold_text(c)} | "
                     f"{origin}{f' [{note}]' if note else ''} | {_share(c)} | "
                     f"{'pass' if c.passed else '**not reproduced**'} |")
    lines += ["", "Thresholds:", ""] + [f"{i}. {n}" for i, n in enumerate(notes, 1)]
    claims = "\n".join(lines)
    labels = [label for label in CONTROLLER_LABELS]
    names = {"apc": "paper's controller", "apc_no_model": "without model adaptation", "pid": "PID",
             "pid_deadband": "PID + fixed deadband inverse", "smc": "sliding mode"}
    lines = [f"Median over the {n} noise seed{'s' if n > 1 else ''}; the best of each row in bold.", "",
             f"| experiment | {' | '.join(names.get(lb, lb) for lb in labels)} |", "|---" * (len(labels) + 1) + "|"]
    seeds = rep.seed_runs()
    done = []
    for r in rep.rows:
        name = r["scenario"]
        if r["unit"] != "m" or name in done or not any(x["scenario"] == name and x["controller"] == "pid"
                                                       for x in rep.rows):
            continue
        done.append(name)
        rms = []
        for lb in labels:
            values = [s.row(name, lb)["rms_error"] for s in seeds]
            rms.append(float(np.median(values)) * 1e3)
        best = min(range(len(rms)), key=lambda i: rms[i] if math.isfinite(rms[i]) else math.inf)
        cells = [f"**{v:.2f}**" if i == best else f"{v:.2f}" for i, v in enumerate(rms)]
        lines.append(f"| {POSITION_LABELS.get(name, name)} ({r['figure']}) | {' | '.join(cells)} |")
    return {"claims": claims, "position-rms": "\n".join(lines)}


def readme_block(text: str, name: str) -> str:
    """The text between ``<!-- reproduce:NAME:begin -->`` and ``…:end -->`` in ``text``
    (:func:`pneuservo.files.marked_block`)."""
    return marked_block(text, README_TAG, name)


def update_readme_blocks(text: str, blocks: dict[str, str]) -> str:
    """``text`` with each marked block replaced by ``blocks[name]`` (:func:`pneuservo.files.replace_marked_blocks`)."""
    return replace_marked_blocks(text, README_TAG, blocks)


def _paper_deadband_table(rep: Reproduction) -> list[str]:
    """Rows comparing each learned boundary with paper Eq. 32: seed index 0, and the range over the seeds."""
    runs = [s.deadband for s in rep.seed_runs() if s.deadband]
    errors = [paper_deadband_errors(db) for db in runs]
    n = len(runs)
    head = "| valve | boundary | Eq. 32 [V] | learned d [V] | off Eq. 32 [%] |"
    if n > 1:
        head += f" learned d over {n} seeds: median [min – max] [V] | off Eq. 32 over the seeds [%] |"
    out = [head, "|---" * (5 + 2 * (n > 1)) + "|"]
    for key, paper in PAPER_DEADBAND.items():
        valve = "base" if key.endswith("1") else "rod"
        d = [db["learned"][key] for db in runs]
        off = [e[key] for e in errors]
        row = f"| {valve} | {key[:3]} | {paper:.3f} | {d[0]:.3f} | {off[0]:+.1f} |"
        if n > 1:
            row += (f" {np.median(d):.3f} [{min(d):.3f} – {max(d):.3f}] | {min(off):+.1f} … {max(off):+.1f} |")
        out.append(row)
    return out


def render_report(rep: Reproduction) -> str:
    """``report.md``: claims with numbers, deadband learning, metrics tables."""
    lines = ["# pneuservo — reproduction of the paper's experiments (simulated rig)", ""]
    passed = sum(c.passed for c in rep.claims)
    lines += [f"Claims checked over {rep.n_seeds} noise seed{'s' if rep.n_seeds > 1 else ''} (seed index k: every "
              f"scenario's seed + k, the calibration's too): **{passed} of {len(rep.claims)} pass**. A claim passes "
              "when it holds on every seed (the share it must hold on is in the table).", "",
              "| claim | figure | measured | median [min–max] | threshold | holds on (needed) | result | threshold from |",
              "|---|---|---|---|---|---|---|---|"]
    for c in rep.claims:
        lines.append(f"| {_cell(c.text)} | {c.figure} | {_cell(c.measured)} | {_range(c)} | {threshold_text(c)} | "
                     f"{_share(c)} ({c.required_share:.0%}) | {'pass' if c.passed else '**FAIL**'} | "
                     f"{c.threshold_source} |")
    if rep.n_seeds > 1:
        lines += ["", "The tables below are the runs of seed index 0 (the shipped seeds: the figures' runs); "
                  "`metrics.json` holds every seed's runs."]
    db = rep.deadband
    if db:
        lines += ["", "## Deadband learning (Fig. 4)", "",
                  "Boundaries at the end of each segment (V) and RMS chamber-force error over the segment (N):", "",
                  "| segment | f [Hz] | d_n1 | d_p1 | b0_1 | d_n2 | d_p2 | b0_2 | RMS f̃1 | RMS f̃2 |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for i, s in enumerate(db["segments"]):
            lines.append(f"| {i} | {s['frequency']:g} | {s['d_n1']:.3f} | {s['d_p1']:.3f} | {s['b0_1']:.3f} | "
                         f"{s['d_n2']:.3f} | {s['d_p2']:.3f} | {s['b0_2']:.3f} | {s['rms_f1']:.2f} | {s['rms_f2']:.2f} |")
        frac = db["model_zero_flow_fraction"]
        lines += ["", "The learned calibration (the end of the run, frozen for the other experiments) against the paper's "
                  "learned values (Eq. 32, hardware):", ""]
        lines += _paper_deadband_table(rep)
        lines += ["", f"Against the simulated valves' true overlaps (the model's linear region meets zero flow at "
                  f"{frac:.2f}·d):", "", "| valve | boundary | {:.2f}·d [V] | true overlap [V] | error [V] |".format(frac),
                  "|---|---|---|---|---|"]
        for v, name in (("valve1", "base"), ("valve2", "rod")):
            c = db["comparison"][v]
            for k in ("n", "p"):
                lines.append(f"| {name} | d_{k} | {c[f'estimate_{k}']:.3f} | {c[f'true_{k}']:.3f} | "
                             f"{c[f'abs_error_{k}']:+.3f} |")
    force = [r for r in rep.rows if r["unit"] == "N" and r["scenario"] != CALIBRATION]
    if force:
        lines += ["", "## Force tracking (blocked rod, deadband frozen)", "",
                  "| experiment | figure | RMS f̃1 [N] | max f̃1 [N] | RMS/p-p [%] | amplitude ratio | phase lag [deg] | RMS f̃2 [N] |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in force:
            lines.append(f"| {r['scenario']} | {r['figure']} | {_fmt(r['rms_error'])} | {_fmt(r['max_error'])} | "
                         f"{_fmt(r['rms_norm'], 100, 1)} | {_fmt(r.get('amplitude_ratio'), 1, 3)} | "
                         f"{_fmt(r.get('phase_lag_deg'), 1, 1)} | {_fmt(r['rms_error_rod'])} |")
    pos = [r for r in rep.rows if r["unit"] == "m"]
    if pos:
        lines += ["", "## Position tracking: the paper's controller against the baselines", "",
                  "RMS and max position error over the steady-state window; `apc` is the paper's controller, "
                  "`apc_no_model` the same without 2nd-order model adaptation (Fig. 10), `pid` PID without "
                  "deadband compensation, `pid_deadband` PID with a fixed nominal deadband inverse, `smc` sliding mode.",
                  "", "| experiment | figure | controller | RMS [mm] | max [mm] | RMS/p-p [%] | amplitude ratio | phase lag [deg] |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in pos:
            lines.append(f"| {r['scenario']} | {r['figure']} | {r['controller']} | {_fmt(r['rms_error'], 1e3)} | "
                         f"{_fmt(r['max_error'], 1e3)} | {_fmt(r['rms_norm'], 100, 1)} | "
                         f"{_fmt(r.get('amplitude_ratio'), 1, 3)} | {_fmt(r.get('phase_lag_deg'), 1, 1)} |")
    lines += ["", "All numbers are measured on the simulated default rig by `pneuservo reproduce`; "
              "the metric definitions are in the README.", ""]
    return "\n".join(lines)
