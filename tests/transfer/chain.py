"""The documented user chain run through the CLI against an independent plant behind ``--io``.

docs/identify.md and docs/tuning.md: ``excitation`` → ``run`` the two programmes on the rig (rod
clamped, rod free) → ``identify`` → ``tune --rig`` the fitted rig → ``calibrate --io`` →
commissioning on the rig (``tune --io io.toml --calibration cal.toml --gains tune/gains.toml``, a few
trials, on every set-up the scenarios need: ``--setup io_position_loaded.toml:position_loaded`` …) → ``run`` the position scenarios with the starting, the tuned and the commissioned gains. A
calibration that does not converge (exit 4) is learned again with the tuned gains, their g_f halved,
then the shipped gains at g_f 0.08 and 0.05: the remedy docs/realtime.md gives (``calibrate --io
--gains FILE``; ``calibrated_with`` names the file that converged). The "rig" is a plant of this folder
(``rig_a.py`` …) behind ``[io] backend = "plant"``; every command goes through
:func:`cli_runner.run_cli` (``pneuservo.cli.main`` in this process, as a user's shell would call it).

Scenario disturbances act only on pneuservo's own simulated rig, so the loaded and step-load
runs get their load from the plant's options instead: ``position_loaded`` (a weight on a vertical
rod pointing down, ``Weight`` in ``sim/disturbances.py``) runs on the plant with ``vertical``,
``rod_down`` and ``payload_mass`` = weight / g; ``position_step_load`` (``StepLoad``) with
``step_load_time`` and ``step_load_force``; both as ``rig_scenario`` moves them to the rig of the
I/O file (the weight and the force scale with the rig's force capacity). The loaded set-up's I/O file
names ``known_position_loaded.toml``, ``known.toml`` with that payload and mounting, as docs/tuning.md
tells a user to describe a set-up that carries a payload (the controller's mass estimate starts there).

Figures of each run, from its log over the scenario's steady-state window (t ≥ metrics_start),
on the *measured* position: ``rms_mm`` (x_meas − x_d), ``chatter`` (mean |Δu| per sample,
averaged over the two valves, V), ``saturation`` (share of samples with a valve at 0 or 10 V),
and the run summary's own RMS and prediction verdict. "default" runs have no ``--gains`` (the
rig's starting gains: docs/tuning.md, "Rig-aware defaults"); "tuned" runs ``--gains tune/gains.toml``
(the model only), "commissioned" ``--gains commission/gains.toml``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

#: the tuning set (docs/tuning.md) and the scenario each plant-option set stands in for
SCENARIOS = ("position_adaptive", "position_sine_5hz", "position_loaded", "position_step_load")
G_STANDARD = 9.80665


class ChainStepFailed(RuntimeError):
    """A CLI step exited non-zero; ``record`` holds its command, exit code and output tail."""

    def __init__(self, record: dict):
        super().__init__(f"{' '.join(record['command'])}: exit code {record['exit_code']}: {record['tail']}")
        self.record = record


def _write_toml(path: Path, data: dict) -> None:
    path.write_text(tomli_w.dumps(data), encoding="utf-8")


def load_options(scenario: str, known_path: Path) -> dict[str, Any]:
    """Plant options that make the plant carry what ``scenario`` asks of pneuservo's simulated rig."""
    from pneuservo.plant import load_rig
    from pneuservo.sim.disturbances import StepLoad, Weight
    from pneuservo.sim.rig_defaults import rig_scenario
    from pneuservo.sim.scenario import builtin_scenario

    moved = rig_scenario(builtin_scenario(scenario), load_rig(known_path))
    extra: dict[str, Any] = {}
    for d in moved.disturbances:
        if isinstance(d, Weight):
            extra.update(vertical=True, rod_down=d.orientation == "rod_down", payload_mass=d.weight / G_STANDARD)
        elif isinstance(d, StepLoad):
            if d.ramp != 0.0:
                raise ValueError(f"{scenario}: a ramped step load is not modelled by the plants")
            extra.update(step_load_time=d.time, step_load_force=d.force)
        else:
            raise ValueError(f"{scenario}: disturbance {d.kind!r} has no plant option")
    return extra


def log_figures(parquet: Path, metrics_start: float) -> dict[str, float]:
    """RMS error (mm, measured position; also as % of the reference's peak-to-peak ``pp_mm``), chatter (V/sample)
    and saturated share of a run's log after ``metrics_start``."""
    import pandas as pd

    df = pd.read_parquet(parquet, columns=["t", "x_meas", "x_d", "u1", "u2"])
    w = df["t"].to_numpy() >= metrics_start - 1e-9
    e = (df["x_meas"].to_numpy() - df["x_d"].to_numpy())[w]
    pp = float(np.ptp(df["x_d"].to_numpy()[w]) * 1e3) if np.any(w) else math.nan
    u1, u2 = df["u1"].to_numpy()[w], df["u2"].to_numpy()[w]
    sat = np.mean((u1 <= 0.0) | (u1 >= 10.0) | (u2 <= 0.0) | (u2 >= 10.0)) if len(u1) else math.nan
    rms = float(np.sqrt(np.mean(e**2)) * 1e3) if len(e) else math.nan
    return {"rms_mm": rms, "pp_mm": pp, "rms_pct_pp": 100.0 * rms / pp if pp > 0 else math.nan,
            "max_mm": float(np.max(np.abs(e)) * 1e3) if len(e) else math.nan,
            "chatter": float(0.5 * (np.mean(np.abs(np.diff(u1))) + np.mean(np.abs(np.diff(u2))))) if len(u1) > 1
            else math.nan,
            "saturation": float(sat), "samples": int(np.count_nonzero(w))}


def run_chain(plant_target: str, options: dict, known_rig: dict, workdir: Path, short: bool = True,
              tune_trials: int = 32, scenarios: tuple[str, ...] = SCENARIOS, tune_args: tuple[str, ...] = (),
              identify_args: tuple[str, ...] = (), workers: int | None = None, stop_on_failure: bool = True,
              rig_tune_trials: int = 0, commission_trials: int = 8, rig_tune_scenarios: tuple[str, ...] = (),
              commission_setups: bool = True, payload_in_setup_rig: bool = True) -> dict:
    """Run the documented chain on the plant ``plant_target`` ("FILE.py:make_plant") with ``options``.

    Parameters
    ----------
    plant_target : str
        The plant callable, ``"/abs/path/rig_a.py:make_plant"``.
    options : dict
        Its keyword arguments (geometry, seed, …) for every run.
    known_rig : dict
        What the user knows of the rig, as rig TOML tables (``{"cylinder": {...}, "mechanics": {...}, ...}``):
        written to ``known.toml``, the ``--start`` of ``identify`` and the ``[io] rig``.
    workdir : Path
        Folder for every file of the chain (created; files in it are replaced).
    short : bool
        ``excitation --short``.
    tune_trials : int
        ``tune --trials``.
    scenarios : tuple of str
        Position scenarios run with and without the tuned gains.
    tune_args, identify_args : tuple of str
        Extra CLI options of ``tune`` and ``identify``.
    workers : int, optional
        ``tune --workers``.
    stop_on_failure : bool
        Stop at the first failing step (its record in ``failures``) instead of going on.
    rig_tune_trials : int
        If > 0, also ``tune --io io.toml --calibration cal.toml --trials N`` (tuning on the plant itself,
        what identify's verdict recommends when the fit is not good enough) and run every scenario with
        those gains too (label ``tuned_on_rig``).
    rig_tune_scenarios : tuple of str
        The scenarios of that study on the plant (``--scenario`` each; default: ``tune --io``'s own, the 1 Hz and
        5 Hz sines).
    commission_trials : int
        If > 0 (default 8), commission the tuned gains on the plant: ``tune --io io.toml --calibration cal.toml
        --gains tune/gains.toml --trials N`` (its default scenarios, the 1 Hz and 5 Hz sines), and run every
        scenario with the gains it keeps too (label ``commissioned``; its summary under ``commission``).
    commission_setups : bool
        Commission on every set-up of ``scenarios`` (default): each load scenario is measured on the plant carrying
        that load (``--setup io_<scenario>.toml:<scenario>``), as docs/tuning.md tells a user whose rig runs in
        several set-ups; False: the rig as it stands only (the two sines), the loads left to the model check.
    payload_in_setup_rig : bool
        The I/O file of a set-up that carries a payload names a rig file of its own, ``known_<scenario>.toml``:
        ``known.toml`` with the payload and the orientation the user hangs (default; docs/tuning.md: the
        controller's starting mass is that rig's moving mass plus payload); False: ``known.toml`` itself.

    Returns
    -------
    dict
        ``steps`` (command, exit code, seconds, output tail), ``failures``, ``identify`` (verdict,
        unexplained error, worst NRMSE, fitted fields), ``tune`` (summary, prediction), ``runs``
        (per scenario: ``default``, ``tuned``, ``commissioned`` and ``tuned_on_rig`` figures, see the module
        docstring), ``commission`` (the commissioning's ``measured_on_rig`` record).
    """
    from cli_runner import run_cli

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    out: dict[str, Any] = {"steps": [], "failures": [], "identify": None, "tune": None, "commission": None,
                           "runs": {}}

    def cli(*args, tolerated: tuple[int, ...] = ()) -> bool:
        """Run one step; an exit code in ``tolerated`` returns False without counting as a failure."""
        t0 = time.perf_counter()
        res = run_cli([*map(str, args)], cwd=workdir)
        tail = " | ".join(line.strip() for line in res.output.strip().splitlines()[-6:])
        rec = {"command": ["pneuservo", *map(str, args)], "exit_code": res.exit_code,
               "seconds": round(time.perf_counter() - t0, 2), "tail": tail}
        out["steps"].append(rec)
        if res.exit_code in tolerated:
            return False
        if res.exit_code != 0:
            out["failures"].append(rec)
            if stop_on_failure:
                raise ChainStepFailed(rec)
            return False
        return True

    known = workdir / "known.toml"
    _write_toml(known, known_rig)
    stroke = float(known_rig["cylinder"]["stroke"])
    safety = {"x_min": -min(0.002, 0.1 * stroke), "x_max": stroke + min(0.002, 0.1 * stroke)}

    def io_file(name: str, extra: dict, rig: str = "known.toml") -> str:
        _write_toml(workdir / name, {"io": {"backend": "plant", "rig": rig,
                                            "plant": {"target": plant_target, "options": {**options, **extra}},
                                            "safety": safety}})
        return name

    def setup_rig(scenario: str, extra: dict) -> str:
        """The rig file of the set-up that carries ``extra``'s payload (what the user knows they hang)."""
        if not (payload_in_setup_rig and "payload_mass" in extra):
            return "known.toml"
        orientation = "rod_down" if extra.get("rod_down") else "rod_up"
        mechanics = {**known_rig["mechanics"], "payload_mass": extra["payload_mass"], "orientation": orientation}
        _write_toml(workdir / f"known_{scenario}.toml", {**known_rig, "mechanics": mechanics})
        return f"known_{scenario}.toml"

    io = io_file("io.toml", {})
    try:
        cli("excitation", "--out", "exc", "--rig", "known.toml", *(["--short"] if short else []), "--force")
        cli("run", "exc/identify_blocked.toml", "--io", io, "--rod-clamped", "--out", "rec", "--no-status", "--force")
        cli("run", "exc/identify_free.toml", "--io", io, "--out", "rec", "--no-status", "--force")
        cli("identify", "rec/identify_blocked.parquet", "rec/identify_free.parquet", "--start", "known.toml",
            "--out", "fit/rig.toml", "--force", *identify_args)
        report = json.loads((workdir / "fit" / "rig.report.json").read_text())
        out["identify"] = {"verdict": report.get("verdict"), "unexplained": report.get("unexplained"),
                           "nrmse_worst": report.get("nrmse_worst"),
                           "fields": {f.get("field", str(i)): {k: f.get(k) for k in ("start", "value", "status")}
                                      for i, f in enumerate(report.get("fields", []))
                                      if isinstance(f, dict)}}
        cli("tune", "--rig", "fit/rig.toml", "--out", "tune", "--trials", tune_trials, "--force",
            *(["--workers", workers] if workers else []), *tune_args)
        summary = workdir / "tune" / "tune_summary.json"
        prediction = workdir / "tune" / "prediction.json"
        out["tune"] = {"summary": json.loads(summary.read_text()) if summary.exists() else None,
                       "prediction": json.loads(prediction.read_text()) if prediction.exists() else None}
        if not cli("calibrate", "--io", io, "--out", "cal.toml", "--force", tolerated=(4,)):
            # docs/realtime.md: a learning that did not converge (exit 4) is learned again with the tuned gains,
            # then with their force-loop gain g_f halved, then with the shipped gains at g_f 0.08 and 0.05 V/(N·m)
            # (the remedy its message and docs/realtime.md give)
            import tomllib

            tuned = tomllib.loads((workdir / "tune" / "gains.toml").read_text())
            header = {k: tuned[k] for k in ("schema", "schema_version", "controller")}
            tries = [("tune/gains.toml", None),
                     ("cal_gains_tuned_gf_half.toml", {**tuned, "gains": {**tuned["gains"],
                                                                          "g_f": 0.5 * tuned["gains"]["g_f"]}}),
                     ("cal_gains_gf0.08.toml", {**header, "gains": {"g_f": 0.08}}),
                     ("cal_gains_gf0.05.toml", {**header, "gains": {"g_f": 0.05}})]
            for i, (name, table) in enumerate(tries):
                if table is not None:
                    _write_toml(workdir / name, table)
                out["calibrated_with"] = name
                last = i == len(tries) - 1
                if cli("calibrate", "--io", io, "--gains", name, "--out", "cal.toml", "--force",
                       tolerated=() if last else (4,)):
                    break
        labels = [("default", ()), ("tuned", ("--gains", "tune/gains.toml"))]
        import shutil

        shutil.rmtree(workdir / "commission", ignore_errors=True)  # a journal left there would resume its study
        setups = {scenario: io_file(f"io_{scenario}.toml", extra, setup_rig(scenario, extra)) for scenario in scenarios
                  if (extra := load_options(scenario, known))}
        setup_args = [a for name, path in setups.items() for a in ("--setup", f"{path}:{name}")] \
            if commission_setups else []
        if commission_trials > 0 and cli("tune", "--io", io, "--calibration", "cal.toml", "--gains", "tune/gains.toml",
                                         "--trials", commission_trials, "--rest", 0, *setup_args, "--out", "commission",
                                         "--force"):
            labels.append(("commissioned", ("--gains", "commission/gains.toml")))
            commission = json.loads((workdir / "commission" / "tune_summary.json").read_text())
            out["commission"] = commission.get("measured_on_rig")
        rig_scenarios = [a for name in rig_tune_scenarios for a in ("--scenario", name)]
        if rig_tune_trials > 0 and cli("tune", "--io", io, "--calibration", "cal.toml", "--trials", rig_tune_trials,
                                       *rig_scenarios, "--out", "tune_io", "--force"):
            labels.append(("tuned_on_rig", ("--gains", "tune_io/gains.toml")))
        for scenario in scenarios:
            extra = load_options(scenario, known)
            io_s = setups.get(scenario, io)
            row: dict[str, Any] = {"plant_options": extra}
            for label, gains in labels:
                folder = f"runs/{scenario}_{label}"
                ok = cli("run", scenario, "--io", io_s, "--calibration", "cal.toml", *gains, "--out", folder,
                         "--no-status", "--force")
                if not ok:
                    row[label] = None
                    continue
                summ = json.loads((workdir / folder / f"{scenario}_summary.json").read_text())
                figs = log_figures(workdir / folder / f"{scenario}.parquet", float(summ.get("metrics_start", 0.0)))
                figs["completed"] = summ.get("completed")
                figs["summary_rms_mm"] = (summ.get("metrics") or {}).get("rms_error", math.nan) * 1e3
                pred = summ.get("prediction") or {}
                figs["prediction_verdict"] = pred.get("verdict")
                figs["prediction_line"] = pred.get("line")
                row[label] = figs
            out["runs"][scenario] = row
    except ChainStepFailed:
        pass
    return out


def known_rig(plant) -> dict:
    """What a user would write in ``known.toml`` for ``plant`` (one of this folder's plants): its datasheet geometry,
    moving mass, payload and supply, the sensor range; valves, friction and dead-volume details stay unknown
    (dead volumes are given: a user can measure them)."""
    g = plant.geometry
    stroke = g["stroke"]
    return {"cylinder": {"bore": g["bore"], "rod_diameter": g["rod"], "stroke": stroke,
                         "dead_volume_base": g["dead_volume_base"], "dead_volume_rod": g["dead_volume_rod"]},
            "mechanics": {"moving_mass": g["moving_mass"], "payload_mass": g["payload_mass"],
                          "spring_free_position": 0.5 * stroke, "blocked_position": 0.5 * stroke},
            "supply": {"pressure": g["supply_pressure"]}, "sensors": {"position_range": stroke}}


def main(argv=None) -> int:
    """``python tests/transfer/chain.py A|B|C WORKDIR [--trials N] [--full] [--seed S] [--commission-trials N]
    [--rig-trials N [--rig-scenario NAME ...]]``: the chain, figures as JSON."""
    import argparse
    import importlib

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("rig", choices=["A", "B", "C"])
    parser.add_argument("workdir", type=Path)
    parser.add_argument("--trials", type=int, default=32)
    parser.add_argument("--full", action="store_true", help="the full excitation programmes (default: --short)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--rig-trials", type=int, default=0, help="also tune --io on the plant with this budget")
    parser.add_argument("--rig-scenario", action="append", default=[],
                        help="a scenario of that study on the plant (repeatable; default: tune --io's own)")
    parser.add_argument("--commission-trials", type=int, default=8,
                        help="commission the tuned gains on the plant (tune --io --gains) with this budget (0: skip)")
    parser.add_argument("--no-commission-setups", action="store_true",
                        help="commission on the rig as it stands only (the two sines), not on its load set-ups")
    args = parser.parse_args(argv)
    module = importlib.import_module(f"transfer.rig_{args.rig.lower()}")
    options = {"seed": args.seed}
    target = f"{Path(module.__file__).resolve()}:make_plant"
    res = run_chain(target, options, known_rig(module.make_plant(**options)), args.workdir, short=not args.full,
                    tune_trials=args.trials, workers=args.workers, stop_on_failure=False,
                    rig_tune_trials=args.rig_trials, commission_trials=args.commission_trials,
                    rig_tune_scenarios=tuple(args.rig_scenario), commission_setups=not args.no_commission_setups)
    (args.workdir / "chain.json").write_text(json.dumps(res, indent=1, default=str), encoding="utf-8")
    for s in res["steps"]:
        print(s["exit_code"], f"{s['seconds']:7.2f} s", " ".join(s["command"]))
    if res["identify"]:
        print("identify:", res["identify"]["verdict"], "unexplained", res["identify"]["unexplained"])
    for name, row in res["runs"].items():
        for label in ("default", "tuned", "commissioned", "tuned_on_rig"):
            if label not in row:
                continue
            r = row[label]
            print(f"{name:20s} {label:12s}", "failed" if r is None else
                  f"rms {r['rms_mm']:.3f} mm ({r['rms_pct_pp']:.2f} % p-p)  chatter {r['chatter']:.4f} V  saturation {r['saturation']:.3f}  "
                  f"prediction {r['prediction_verdict']}")
    for f in res["failures"]:
        print("FAILED:", " ".join(f["command"]), "->", f["exit_code"], f["tail"])
    return 1 if res["failures"] else 0


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: cli_runner, transfer
    raise SystemExit(main())
