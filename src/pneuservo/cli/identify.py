"""``pneuservo identify`` (a rig model fitted to a user's logs) and ``pneuservo excitation`` (the programmes to record them)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ForceOption, RigOption, load_rig_option, number, user_errors, whole_number

# a log's name becomes part of an output file name: keep it to these characters
_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]+")


def _log_names(paths: list[Path]) -> list[str]:
    """Report names of the logs: their stems made safe for file names, numbered where two are alike."""
    names: list[str] = []
    for p in paths:
        base = _SAFE_NAME.sub("_", p.stem).strip("._") or "log"
        name, k = base, 2
        while name in names:
            name, k = f"{base}_{k}", k + 1
        names.append(name)
    return names


def _check_distinct(paths: list[Path]) -> None:
    """A ParameterError if one file is given twice (by any spelling): its data would count twice in the fit."""
    from ..params import ParameterError

    seen: dict[Path, Path] = {}
    for p in paths:
        key = p.resolve()
        if key in seen:
            also = "" if str(seen[key]) == str(p) else f" (as {seen[key]} and {p})"
            raise ParameterError(f"{p}: log given twice{also}; each log may be given once (its data would "
                                 "count twice and narrow the intervals)")
        seen[key] = p


@app.command("identify")
def identify_command(
    logs: Annotated[list[Path], typer.Argument(help="Logs: Parquet results (`pneuservo run`, `simulate`, `openloop`) "
                                                    "or CSV files.")],
    out: Annotated[Path, typer.Option("--out", help="Fitted rig file to write (TOML); the report and overlay PNGs "
                                                    "go beside it.")],
    start: Annotated[Optional[Path], typer.Option("--start", help="Starting rig (TOML): what you know of your rig "
                                                  "(geometry, supply, payload, loads, sensors). Default: the paper's rig.")] = None,
    fit: Annotated[Optional[list[str]], typer.Option("--fit", help="Rig field to fit, as `rig show` names it "
                                                     "(repeatable, or comma-separated). Default: each valve's "
                                                     "sonic_conductance, overlaps and leakage_fraction; coulomb and "
                                                     "viscous friction; dead volumes; moving_mass.")] = None,
    columns: Annotated[Optional[Path], typer.Option("--columns", help="Column map (TOML) for CSV logs: tables columns, "
                                                    "units and log (blocked = true|false); docs/identify.md.")] = None,
    holdout: Annotated[float, typer.Option("--holdout", help="Fraction of every log held back from the fit "
                                                            "(0–0.5).")] = 0.25,
    starts: Annotated[int, typer.Option("--starts", help="Multi-start first guesses besides the starting rig.")] = 16,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the multi-start draws (≥ 0).")] = 0,
    force: ForceOption = False,
) -> None:
    """Fit rig parameters to measured logs: the simulated rig replays the logged valve commands and must reproduce
    the logged position and pressures."""
    with user_errors():
        from ..files import check_output_dir, check_writable
        from ..identify.fields import DEFAULT_FIELDS
        from ..identify.fit import FitSettings, identify
        from ..identify.logs import load_column_map, read_log
        from ..identify.report import fit_report, output_paths, write_outputs
        from ..params import ParameterError
        from ..plant.rig_params import load_rig

        holdout = number("--holdout", holdout, 0.0, 0.5, "")
        starts = whole_number("--starts", starts, 0, 4096)
        seed = whole_number("--seed", seed, 0, 2**32 - 1)
        if out.suffix.lower() != ".toml":
            raise ParameterError(f"--out {out}: the fitted rig is a TOML file (name it *.toml)")
        _check_distinct(logs)
        check_output_dir(out.parent)
        names = _log_names(logs)
        for p in output_paths(out, names).values():  # fail before the fit, not after it
            check_writable(p, force)
        rig = load_rig(start) if start is not None else load_rig_option(None)
        cmap = load_column_map(columns) if columns is not None else None
        fields = DEFAULT_FIELDS if not fit else tuple(f.strip() for item in fit for f in item.split(",") if f.strip())
        measured = [read_log(p, rig.control_period, rig.sensors.position_range, rig.supply.pressure, cmap, name)
                    for p, name in zip(logs, names)]
        for log in measured:
            typer.echo(f"{log.name}: {log.duration:.1f} s, rod {'clamped' if log.blocked else 'free'}"
                       + "".join(f"; {note}" for note in log.notes))
        ident = identify(measured, rig, fields, FitSettings(holdout=holdout, starts=starts, seed=seed),
                         progress=typer.echo)
        paths = write_outputs(ident, out, overwrite=force)
        report = fit_report(ident)
        _print_summary(report)
        for p in paths.values():
            typer.echo(f"wrote {p}")


def _print_summary(report: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    errors = Table(title="normalised RMS error (RMS / measured range)")
    for col in ("log", "signal", "fitted", "held back"):
        errors.add_column(col)
    for log in report["logs"]:
        for sig, v in log["nrmse"].items():
            if v["fit"] == v["fit"] or v["held"] == v["held"]:  # not both NaN (a clamped rod's position)
                errors.add_row(log["name"], sig, *(f"{100 * x:.2f} %" if x == x else "–" for x in (v["fit"], v["held"])))
    fields = Table(title="fitted fields (95 % intervals, approximate)")
    for col in ("field", "start", "fitted", "±", "status"):
        fields.add_column(col)
    for row in report["fields"]:
        pm = row["relative_half_width"]
        fields.add_row(row["field"], f"{row['start']:.4g}", f"{row['value']:.4g}",
                       f"{100 * pm:.1f} %" if pm == pm and pm != float("inf") else "–", row["status"])
    console.print(errors)
    ratio = report["unexplained"]
    if ratio == ratio:
        console.print(f"unexplained error: {ratio:.1f}× the sensors' noise"
                      + (" — the model does not match these logs well (see the report)" if ratio > 10 else ""))
    console.print(fields)
    if report["undetermined"]:
        console.print("not determined well by these logs: " + ", ".join(report["undetermined"]))


@app.command("excitation")
def excitation_command(
    out: Annotated[Path, typer.Option("--out", help="Output folder for the programme files (and, with --simulate, "
                                                    "their simulated logs).")] = Path("out/excitation"),
    rig_file: RigOption = None,
    simulate: Annotated[bool, typer.Option("--simulate", help="Also play the programmes on the simulated rig: "
                                                              "Parquet logs `identify` reads, and PNGs.")] = False,
    short: Annotated[bool, typer.Option("--short", help="Shorter programmes (fewer levels).")] = False,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed of the simulated logs (≥ 0).")] = 0,
    force: ForceOption = False,
) -> None:
    """Write the recommended excitation for identification: a blocked-rod and a free-rod valve-command programme."""
    with user_errors():
        import numpy as np

        from ..files import check_output_dir, check_writable, save_figure
        from ..identify.excitation import impact_speeds, recommended_programmes, simulate_programme
        from ..sim.open_loop import OPEN_LOOP_GROUPS

        seed = whole_number("--seed", seed, 0)
        folder = check_output_dir(out)
        rig = load_rig_option(rig_file)
        programmes = recommended_programmes(rig, short=short)
        suffixes = (".toml", ".parquet", ".png") if simulate else (".toml",)
        for pr in programmes:
            for suffix in suffixes:
                check_writable(folder / f"{pr.name}{suffix}", force)
        for k, pr in enumerate(programmes):
            path = pr.save(folder / f"{pr.name}.toml", overwrite=force)
            typer.echo(f"{pr.name}: {pr.duration:.1f} s, rod {'clamped at mid-stroke' if pr.blocked else 'free'}")
            typer.echo(f"wrote {path}")
            if simulate:
                result = simulate_programme(rig, pr, seed=seed + k)
                speeds = impact_speeds(result)
                if speeds.size:
                    typer.echo(f"  on the simulated rig: {speeds.size} end-stop contacts, fastest at "
                               f"{float(np.max(speeds)):.2f} m/s")
                typer.echo(f"wrote {result.save(folder / f'{pr.name}.parquet', overwrite=force)}")
                fig, _ = result.plot(OPEN_LOOP_GROUPS)
                typer.echo(f"wrote {save_figure(fig, folder / f'{pr.name}.png', force, dpi=110)}")
