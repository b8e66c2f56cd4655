"""``pneuservo identify`` (a rig model fitted to a user's logs) and ``pneuservo excitation`` (the programmes to record them)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ForceOption, RigOption, load_rig_option, number, user_errors, whole_number
from .fmu import PlantMapOption, PlantOption, check_plant_options, plant_io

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


def _names(items: list[str] | None, option: str) -> list[str] | None:
    """Field names of a repeatable, comma-separated ``option``; one that names none (``--fit ,``) is refused."""
    from ..params import ParameterError

    if not items:
        return None
    names = [f.strip() for item in items for f in item.split(",") if f.strip()]
    if not names:
        raise ParameterError(f"{option} {','.join(items)!r}: names no field (give FIELD or FIELD,FIELD)")
    return names


def _clamp_flags(paths: list[Path], blocked: list[Path], free: list[Path]) -> dict[Path, bool]:
    """Resolved log path → clamped (True) or free (False), from --blocked and --free; a path that is not
    one of the logs, or one given as both, is a ParameterError."""
    from ..params import ParameterError

    logs = {p.resolve(): p for p in paths}
    out: dict[Path, bool] = {}
    for option, items, value in (("--blocked", blocked, True), ("--free", free, False)):
        for item in items:
            key = item.resolve()
            if key not in logs:
                raise ParameterError(f"{option} {item}: not one of the logs given ({', '.join(str(p) for p in paths)})")
            if key in out and out[key] != value:
                raise ParameterError(f"{option} {item}: also given as {'--blocked' if out[key] else '--free'}; a log "
                                     "is either clamped or free")
            out[key] = value
    return out


@app.command("identify")
def identify_command(
    out: Annotated[Path, typer.Option("--out", help="Fitted rig file to write (TOML); the report and overlay PNGs "
                                                    "go beside it.")],
    logs: Annotated[Optional[list[Path]], typer.Argument(help="Logs: Parquet results (`pneuservo run`, `simulate`) "
                                                              "or CSV files (or --plant).")] = None,
    start: Annotated[Optional[Path], typer.Option("--start", help="Starting rig (TOML): what you know of your rig "
                                                  "(geometry, supply, payload, loads, sensors). Default: the paper's rig.")] = None,
    fit: Annotated[Optional[list[str]], typer.Option("--fit", help="Rig field to fit, as `rig show` names it "
                                                     "(repeatable, or comma-separated); fitted even if --start gives it. "
                                                     "Default: each valve's sonic_conductance, overlaps and "
                                                     "leakage_fraction; coulomb and viscous friction; dead volumes; "
                                                     "moving_mass; less those the --start file sets and --fix names.")] = None,
    fix: Annotated[Optional[list[str]], typer.Option("--fix", help="Rig field to hold at its --start value (repeatable, "
                                                     "or comma-separated; names as `rig show` prints them).")] = None,
    structure: Annotated[str, typer.Option("--structure", help="Model structure: basic (the fitted fields only), "
                                                               "extended (also each valve's critical_ratio, "
                                                               "subsonic_index and natural_frequency), auto (extended "
                                                               "tried when basic leaves > 10x the noise, kept if its "
                                                               "held-back error is >= 10 % lower).")] = "auto",
    blocked_logs: Annotated[Optional[list[Path]], typer.Option("--blocked", help="A LOG (one of the logs given) recorded "
                                                               "with the rod clamped (repeatable); overrides the column "
                                                               "map's [log] blocked for it.")] = None,
    free_logs: Annotated[Optional[list[Path]], typer.Option("--free", help="A LOG (one of the logs given) recorded with "
                                                            "the rod free (repeatable); overrides the column map's "
                                                            "[log] blocked for it.")] = None,
    columns: Annotated[Optional[Path], typer.Option("--columns", help="Column map (TOML) for CSV logs: tables columns, "
                                                    "units and log (blocked = true|false, for every CSV log without "
                                                    "--blocked/--free); docs/identify.md.")] = None,
    holdout: Annotated[float, typer.Option("--holdout", help="Fraction of every log held back from the fit "
                                                            "(0–0.5).")] = 0.25,
    starts: Annotated[int, typer.Option("--starts", help="Multi-start first guesses besides the starting rig.")] = 16,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the multi-start draws (≥ 0).")] = 0,
    workers: Annotated[Optional[int], typer.Option("--workers", help="Threads replaying the fit's candidates at once "
                                                   "(default: all CPUs; the fit does not depend on it).")] = None,
    plant: PlantOption = None,
    plant_map: PlantMapOption = None,
    short: Annotated[bool, typer.Option("--short", help="With --plant: the shorter excitation programmes (fewer "
                                                        "levels).")] = False,
    force: ForceOption = False,
) -> None:
    """Fit rig parameters to measured logs: the simulated rig replays the logged valve commands and must reproduce
    the logged position and pressures. With --plant model.fmu the logs are recorded first: the excitation
    programmes for the --start rig played on the FMU through the runtime (OUT's folder/excitation/)."""
    with user_errors():
        from ..params import ParameterError

        check_plant_options(plant, plant_map)
        if plant is not None:
            if logs:
                raise ParameterError(f"{logs[0]}: --plant records the logs on the FMU; give LOG files or --plant")
        elif short:
            raise ParameterError("--short: the excitation's length is for --plant (the logs given are as recorded)")
        elif not logs:
            raise ParameterError("LOG: give the logs to fit, or --plant model.fmu to record them on your FMU")
        from ..files import check_folder_writable, check_writable
        from ..identify.fields import fit_fields, make_fields, rig_file_keys
        from ..identify.fit import STRUCTURES, FitSettings, identify
        from ..identify.logs import load_column_map, read_log
        from ..identify.report import fit_report, output_paths, write_outputs
        from ..params import ParameterError, load_toml

        # every option checked before anything runs (with --plant: before the plant is driven)
        holdout = number("--holdout", holdout, 0.0, 0.5, "")
        starts = whole_number("--starts", starts, 0, 4096)
        seed = whole_number("--seed", seed, 0, 2**32 - 1)
        if workers is not None:
            workers = whole_number("--workers", workers, 1, 1024)
        if structure not in STRUCTURES:
            raise ParameterError(f"--structure {structure}: allowed: {', '.join(STRUCTURES)}")
        if out.suffix.lower() != ".toml":
            raise ParameterError(f"--out {out}: the fitted rig is a TOML file (name it *.toml)")
        check_folder_writable(out.parent)
        rig = load_rig_option(start)
        start_keys = rig_file_keys(load_toml(start, "rig file")) if start is not None else set()
        cmap = load_column_map(columns) if columns is not None else None
        if cmap is not None and (plant is not None or not any(Path(q).suffix.lower() == ".csv" for q in logs)):
            raise ParameterError(f"--columns {columns}: the column map is for CSV logs; "
                                 + ("--plant records Parquet logs" if plant is not None else "no log given is a .csv"))
        choice = fit_fields(start_keys, _names(fit, "--fit"), _names(fix, "--fix"))
        make_fields(choice.fit, rig)  # a bad --fit name: refused before the logs are read
        if plant is not None:
            from ..identify.excitation import recommended_programmes

            programmes = list(recommended_programmes(rig, short=short))
            names = _log_names([Path(f"{pr.name}.parquet") for pr in programmes])  # the logs it will record
        else:
            _check_distinct(logs)
            names = _log_names(logs)
        for p in output_paths(out, names).values():  # fail before the fit, not after it
            check_writable(p, force)
        if plant is not None:
            logs = _record_on_plant(plant, plant_map, start, programmes, out.parent, force)  # named as `names`
        clamp = _clamp_flags(logs, blocked_logs or [], free_logs or [])
        measured = [read_log(p, rig.control_period, rig.sensors.position_range, rig.supply.pressure, cmap, name,
                             blocked=clamp.get(p.resolve()))
                    for p, name in zip(logs, names)]
        for log in measured:
            typer.echo(f"{log.name}: {log.duration:.1f} s, rod {'clamped' if log.blocked else 'free'}"
                       + "".join(f"; {note}" for note in log.notes))
        if choice.held:
            typer.echo("held fixed: " + ", ".join(f"{name} ({why})" for name, why in choice.held.items()))
        ident = identify(measured, rig, choice.fit, FitSettings(holdout=holdout, starts=starts, seed=seed, workers=workers or 0),
                         progress=typer.echo, structure=structure, extension=choice.extension, held=choice.held)
        from ..files import output_set

        with output_set(out.parent, "identify", force) as outputs:  # the rig file and its reports whole or none
            staged = write_outputs(ident, outputs.folder / out.name, overwrite=force)
        paths = {k: outputs.final(v) for k, v in staged.items()}
        for p in paths.values():
            typer.echo(f"wrote {p}")
        _print_summary(fit_report(ident))  # the verdict last, where it is seen


def _print_summary(report: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    st = report["structure"]
    def pct(x: float) -> str:
        return f"{100 * x:.2f} %" if x == x else "–"  # NaN: nothing held back (--holdout 0)

    for row in st["tried"]:
        if "cost" in row:
            console.print(f"structure {row['name']}: {row['unexplained']:.1f}× the noise fitted, worst NRMSE "
                          f"{pct(row['nrmse_worst']['fit'])} fitted, {pct(row['nrmse_worst']['held'])} "
                          "held back", markup=False, highlight=False)
    console.print(f"chosen structure: {st['chosen']} ({st['reason']})", markup=False, highlight=False)
    errors = Table(title="normalised RMS error (RMS / measured range)")
    for col in ("log", "signal", "fitted", "held back"):
        errors.add_column(col)
    for log in report["logs"]:
        for sig, v in log["nrmse"].items():
            if v["fit"] == v["fit"] or v["held"] == v["held"]:  # not both NaN (a clamped rod's position)
                errors.add_row(log["name"], sig, pct(v["fit"]), pct(v["held"]))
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
    if report["held_fixed"]:
        console.print("held fixed: " + ", ".join(f"{r['field']} ({r['reason']})" for r in report["held_fixed"]))
    v = report["verdict"]
    headline = {"good": "GOOD to tune on", "usable": "USABLE, with care",
                "not good enough": "NOT GOOD ENOUGH to tune on"}[v["level"]]
    console.print(f"verdict: {headline}: {v['reason']}", markup=False, highlight=False)


def _record_on_plant(plant: Path, plant_map: Optional[Path], start: Optional[Path], programmes: list, folder: Path,
                     force: bool) -> list[Path]:
    """``identify --plant``: the ``programmes`` played on the FMU (``run PROGRAMME --plant``), written with their logs
    to ``folder/excitation/``; returns the logs (Parquet). Every programme's problems and output files are checked
    before the first is played."""
    from ..files import check_output_dir
    from ..params import ParameterError
    from ..plant import default_rig
    from ..rt.config import load_io_config
    from ..rt.programme import programme_problem
    from .rt import _check_outputs, _play_programme, _rig_of

    where = check_output_dir(folder / "excitation")
    paths = [where / f"{pr.name}.toml" for pr in programmes]
    _check_outputs(where, force, [pr.name for pr in programmes], paths)
    cfg = load_io_config(plant_io(where, plant, plant_map, start, force))
    rig = _rig_of(cfg) or default_rig()
    for pr in programmes:
        problem = programme_problem(pr, cfg, rig, pr.blocked)
        if problem:
            raise ParameterError(problem)
    logs = []  # once a programme has played (rt._drive), plant_io.toml stays: it records how the logs were made
    for pr, path in zip(programmes, paths):
        pr.save(path, overwrite=force)
        _play_programme(path, cfg, where, force, False, pr.blocked)
        logs.append(where / f"{pr.name}.parquet")
    return logs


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

        from ..files import check_folder_writable, check_writable, save_figure
        from ..identify.excitation import impact_speeds, recommended_programmes, simulate_programme
        from ..params import ParameterError
        from ..sim.open_loop import OPEN_LOOP_GROUPS

        seed = whole_number("--seed", seed, 0)
        if seed != 0 and not simulate:
            raise ParameterError(f"--seed {seed}: the sensor-noise seed of the simulated logs; give --simulate too")
        folder = check_folder_writable(out)
        rig = load_rig_option(rig_file)
        programmes = recommended_programmes(rig, short=short)
        suffixes = (".toml", ".parquet", ".png") if simulate else (".toml",)
        for pr in programmes:
            for suffix in suffixes:
                check_writable(folder / f"{pr.name}{suffix}", force)
        from ..files import output_set

        written = []
        with output_set(folder, "excitation", force) as outputs:  # the programmes (and their logs) whole or none
            for k, pr in enumerate(programmes):
                written.append(pr.save(outputs.folder / f"{pr.name}.toml", overwrite=force))
                typer.echo(f"{pr.name}: {pr.duration:.1f} s, rod {'clamped at mid-stroke' if pr.blocked else 'free'}")
                if simulate:
                    result = simulate_programme(rig, pr, seed=seed + k)
                    speeds = impact_speeds(result)
                    if speeds.size:
                        typer.echo(f"  on the simulated rig: {speeds.size} end-stop contacts, fastest at "
                                   f"{float(np.max(speeds)):.2f} m/s")
                    written.append(result.save(outputs.folder / f"{pr.name}.parquet", overwrite=force))
                    fig, _ = result.plot(OPEN_LOOP_GROUPS)
                    written.append(save_figure(fig, outputs.folder / f"{pr.name}.png", force, dpi=110))
        for path in written:
            typer.echo(f"wrote {outputs.final(path)}")
