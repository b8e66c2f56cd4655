"""Gains on rigs that are not pneuservo's: the documented chain on independently written plants.

``pneuservo bench --transfer DIR`` (DIR: a folder holding ``chain.py`` and ``rig_*.py`` plants, such as
``tests/transfer`` of a source checkout; the plants are not installed with the package) runs
``run_chain`` of ``DIR/chain.py`` (``excitation`` → ``run --io`` the two programmes → ``identify`` →
``tune --rig fit/rig.toml`` → ``calibrate --io`` → ``run --io`` the position scenarios with each gain
set; docs/identify.md, docs/tuning.md) on each plant, at full length (``excitation`` without
``--short``, :data:`FULL_TRIALS` trials, ``tune``'s default), and turns its figures into
:class:`~pneuservo.bench.report.Measurement` rows per plant (targets:
:data:`~pneuservo.bench.report.TARGETS`, the ``transfer_*`` entries):

* ``transfer_<rig>_1hz_rms_pct_<gains>``: RMS error of the 1 Hz sine (``position_adaptive``) on the
  plant's measured position, % of the reference's peak-to-peak, per gain set;
* ``transfer_<rig>_<scenario>_rms_ratio_<gains>``: RMS error with the chain's gains (``tuned``, and any
  other set the chain runs, e.g. ``commissioned``) / with the shipped ones (the rig's starting gains,
  no ``--gains``), per scenario;
* ``transfer_<rig>_chatter_ratio_<gains>``: the worst over the scenarios of the measured chatter
  (mean |Δu| per sample) / the chatter limit the tuning rejects trials above, computed from the
  shipped gains' chatter on the same plant and scenario
  (:func:`pneuservo.tuning.objective.chatter_limit`);
* ``transfer_<rig>_chatter_vs_shipped_<gains>``: the worst over the scenarios of the measured chatter / the
  shipped gains' on the same plant and scenario, where the shipped run completed without a valve saturated in
  more than :data:`~pneuservo.tuning.objective.REFERENCE_SATURATION_MAX` of its samples (commissioning's own
  rule: no more chatter than the shipped gains);
* ``transfer_<rig>_prediction_inside_<gains>``: scenarios whose measured RMS error fell inside the
  predicted range (the run summary's verdict against ``prediction.json``), of those with a verdict;
* ``transfer_<rig>_prediction_width_ratio``: the widest predicted range, high / low RMS error over
  the rig set, of the scenarios;
* ``transfer_<rig>_identify_tunable`` (1 or 0) and ``transfer_<rig>_identify_unexplained`` (the
  squared error left / the sensors' noise): identify's verdict on the fit;
* ``transfer_<rig>_chain_wall``: the wall time of the whole chain, s;
* ``transfer_<rig>_failed_step``: a step that exited non-zero (its command and output tail).

``quick``: the first plant only, the short programmes, :data:`QUICK_TRIALS` trials (a smoke run).
"""

from __future__ import annotations

import contextlib
import importlib.util
import inspect
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator

from ..params import ParameterError
from .report import Measurement, target_of

__all__ = ["bench_transfer", "transfer_measurements", "check_transfer_dir", "FULL_TRIALS", "QUICK_TRIALS"]

#: ``tune --trials`` of a full run (``tune``'s own default) and of a quick one
FULL_TRIALS = 400
QUICK_TRIALS = 16
#: plant options of every run (``python tests/transfer/chain.py`` uses the same seed)
PLANT_OPTIONS = {"seed": 1}
#: the label of the runs with the shipped gains (no ``--gains``) in ``run_chain``'s ``runs``
SHIPPED_LABELS = ("shipped", "default")
ONE_HZ = "position_adaptive"


def check_transfer_dir(folder: str | Path, option: str = "--transfer") -> tuple[Path, list[Path]]:
    """``folder`` and its ``rig_*.py`` plants (sorted) after checking it holds ``chain.py``, at least one plant,
    and ``cli_runner.py`` in its parent folder (which ``chain.py`` imports); else a ParameterError naming ``option``."""
    p = Path(folder)
    if not p.is_dir():
        raise ParameterError(f"{option} {p}: no such folder (expected a folder holding chain.py and rig_*.py plants, "
                             "such as tests/transfer of a source checkout)")
    rigs = sorted(p.glob("rig_*.py"))
    missing = [name for name, ok in (("chain.py", (p / "chain.py").is_file()), ("rig_*.py", bool(rigs)),
                                     ("../cli_runner.py", (p.parent / "cli_runner.py").is_file())) if not ok]
    if missing:
        raise ParameterError(f"{option} {p}: no {', '.join(missing)} there (expected a folder holding chain.py and "
                             "rig_*.py plants, such as tests/transfer of a source checkout)")
    return p.resolve(), [r.resolve() for r in rigs]


def _import_file(name: str, path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ParameterError(f"--transfer: {path} cannot be imported as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up by name
    try:
        spec.loader.exec_module(module)
    except Exception:
        sys.modules.pop(name, None)
        raise
    return module


@contextlib.contextmanager
def _chain_imports(folder: Path) -> Iterator[None]:
    """``sys.path`` with ``folder``'s parent (tests/: ``chain.py`` imports ``cli_runner`` from there, also when
    ``run_chain`` runs) and no ``__pycache__`` written into the user's folder (nothing outside the output folder)."""
    parent = str(folder.parent)
    saved_bytecode = sys.dont_write_bytecode
    sys.path.insert(0, parent)
    sys.dont_write_bytecode = True
    try:
        yield
    finally:
        sys.dont_write_bytecode = saved_bytecode
        with contextlib.suppress(ValueError):
            sys.path.remove(parent)


@contextlib.contextmanager
def _step_progress(say: Callable[[str], Any]) -> Iterator[None]:
    """A progress line per CLI step of the chain: ``run_chain`` takes no callback, and it looks
    ``cli_runner.run_cli`` up when it runs, so a wrapper there sees each command first."""
    import cli_runner

    original = cli_runner.run_cli

    def run_cli(args, *a, **kw):
        say("transfer:   pneuservo " + " ".join(map(str, args)))
        return original(args, *a, **kw)

    cli_runner.run_cli = run_cli
    try:
        yield
    finally:
        cli_runner.run_cli = original


def _m(rig: str, kind: str, value: float, unit: str, description: str, suffix: str = "", **details: Any) -> Measurement:
    name = f"transfer_{rig}_{kind}" + (f"_{suffix}" if suffix else "")
    t = target_of(name)
    return Measurement(name, float(value), unit, description, *((None, "") if t is None else (t[0], t[2])), details)


def _short(scenario: str) -> str:
    return scenario.removeprefix("position_")


def _number(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) and x is not None and math.isfinite(float(x)) else math.nan


def _peak_to_peak_m(result: dict, scenario: str, known_toml: Path | None) -> float:
    """The reference's peak-to-peak (m) of ``scenario`` on the rig: from ``prediction.json``, else the catalogue
    scenario moved to the rig of ``known.toml`` (as ``run --io`` moves it)."""
    pred = ((result.get("tune") or {}).get("prediction") or {}).get("scenarios") or {}
    amp = _number((pred.get(scenario) or {}).get("amplitude_m"))
    if math.isfinite(amp):
        return 2.0 * abs(amp)
    if known_toml is not None and known_toml.is_file():
        from ..plant.rig_params import load_rig
        from ..sim.rig_defaults import rig_scenario
        from ..sim.scenario import builtin_scenario

        ref = rig_scenario(builtin_scenario(scenario), load_rig(known_toml)).reference
        return 2.0 * abs(float(getattr(ref, "amplitude", math.nan)))
    return math.nan


def _worst(values: dict[str, float]) -> str:
    """The key of the largest value (a ratio), NaN (no ratio) counting as none; the first key if all are NaN."""
    return max(values, key=lambda k: values[k] if not math.isnan(values[k]) else -1.0)


def transfer_measurements(rig: str, result: dict, wall_s: float, known_toml: Path | None = None,
                          config: dict | None = None) -> list[Measurement]:
    """The Measurements of one plant from ``run_chain``'s ``result`` (extra keys and gain labels are tolerated).

    ``rig``: the plant's short name (``a`` for ``rig_a.py``); ``wall_s``: the chain's wall time, s;
    ``known_toml``: the chain's ``known.toml`` (the rig the scenarios are moved to; for the 1 Hz
    peak-to-peak when ``prediction.json`` is missing); ``config``: how the chain ran (in the details).
    """
    from ..tuning.objective import REFERENCE_SATURATION_MAX, chatter_limit

    out: list[Measurement] = []
    config = config or {}
    steps = result.get("steps") or []
    out.append(_m(rig, "chain_wall", wall_s, "s", f"rig_{rig}.py: the whole chain ({len(steps)} CLI steps, "
                  f"{config.get('trials', '?')} trials, {'short' if config.get('short') else 'full'} programmes)",
                  steps=[{"command": " ".join(s.get("command", [])), "seconds": s.get("seconds"),
                          "exit_code": s.get("exit_code")} for s in steps], **config))
    for i, f in enumerate(result.get("failures") or []):
        cmd = " ".join(f.get("command", []))
        out.append(Measurement(f"transfer_{rig}_failed_step" + (f"_{i + 1}" if i else ""),
                               float(f.get("exit_code", 1) or 1), "exit code",
                               f"rig_{rig}.py: FAILED `{cmd}`: {f.get('tail', '')}", 0.0, "<=",
                               {"command": cmd, "tail": f.get("tail")}))
    ident = result.get("identify")
    if ident:
        v = ident.get("verdict")
        tunable = v.get("tunable") if isinstance(v, dict) else None
        level = v.get("level") if isinstance(v, dict) else v
        out.append(_m(rig, "identify_tunable", math.nan if tunable is None else float(bool(tunable)), "yes=1",
                      f"rig_{rig}.py: identify's verdict on the fit: {level}", verdict=v))
        out.append(_m(rig, "identify_unexplained", _number(ident.get("unexplained")), "× noise",
                      f"rig_{rig}.py: squared error the fit leaves / what the sensors' noise explains",
                      nrmse_worst=ident.get("nrmse_worst")))
    runs: dict = result.get("runs") or {}
    labels: list[str] = []
    for row in runs.values():
        for k, v in row.items():
            # a gain set's figures (None: its run failed); other entries (plant_options, …) are not runs
            if (v is None or (isinstance(v, dict) and "rms_mm" in v)) and k not in labels:
                labels.append(k)
    base = next((b for b in SHIPPED_LABELS if b in labels), None)
    others = [k for k in labels if k != base]
    if ONE_HZ in runs:
        pp_mm = 1e3 * _peak_to_peak_m(result, ONE_HZ, known_toml)
        for label in labels:
            r = runs[ONE_HZ].get(label)
            rms = _number((r or {}).get("rms_mm"))
            out.append(_m(rig, "1hz_rms_pct", 100.0 * rms / pp_mm if pp_mm > 0 else math.nan, "% p-p",
                          f"rig_{rig}.py, {'shipped' if label == base else label} gains: 1 Hz sine RMS error "
                          f"(measured position) / its {pp_mm:.1f} mm peak-to-peak" + ("" if r else ": run failed"),
                          suffix="shipped" if label == base else label, rms_mm=rms, peak_to_peak_mm=pp_mm))
    pred = ((result.get("tune") or {}).get("prediction") or {}).get("scenarios") or {}
    widths = {}
    for sc, entry in pred.items():
        r = (entry or {}).get("rms_error_mm") or {}
        low, high = _number(r.get("low")), r.get("high")
        # high null: a rig of the set failed, the range is open above
        widths[sc] = math.inf if high is None and math.isfinite(low) else (_number(high) / low if low > 0 else math.nan)
    if widths:
        worst = _worst(widths)
        out.append(_m(rig, "prediction_width_ratio", widths[worst], "×",
                      f"rig_{rig}.py: widest predicted RMS range (high / low over the tuning's rig set), {worst}",
                      per_scenario=widths))
    if base is None:
        return out
    for label in others:
        chatter: dict[str, float] = {}
        against_shipped: dict[str, float] = {}
        verdicts: dict[str, Any] = {}
        for sc, row in runs.items():
            b, r = row.get(base), row.get(label)
            ratio = _number((r or {}).get("rms_mm")) / _number((b or {}).get("rms_mm")) if b and r else math.nan
            out.append(_m(rig, f"{_short(sc)}_rms_ratio", ratio, "×",
                          f"rig_{rig}.py, {sc}: RMS error with the {label} gains / with the shipped ones"
                          + ("" if b and r else f": the {'shipped' if not b else label} run failed"),
                          suffix=label,
                          rms_mm=(r or {}).get("rms_mm"), shipped_rms_mm=(b or {}).get("rms_mm")))
            if b and r:  # no limit (the shipped run failed or saturated): no ratio, rather than a met 0
                limit = chatter_limit(_number(b.get("chatter")), _number(b.get("saturation", 0.0)))
                chatter[sc] = _number(r.get("chatter")) / limit if math.isfinite(limit) else math.nan
                smooth = _number(b.get("saturation", 0.0)) <= REFERENCE_SATURATION_MAX and _number(b.get("chatter")) > 0
                against_shipped[sc] = _number(r.get("chatter")) / _number(b.get("chatter")) if smooth else math.nan
            if r and r.get("prediction_verdict") is not None:
                verdicts[sc] = r["prediction_verdict"]
        if chatter:
            worst = _worst(chatter)
            out.append(_m(rig, "chatter_ratio", chatter[worst], "×",
                          f"rig_{rig}.py, {label} gains: chatter / the tuning's chatter limit from the shipped gains' "
                          f"chatter, worst scenario {worst}", suffix=label, per_scenario=chatter))
        if against_shipped:
            worst = _worst(against_shipped)
            out.append(_m(rig, "chatter_vs_shipped", against_shipped[worst], "×",
                          f"rig_{rig}.py, {label} gains: chatter / the shipped gains' chatter on the same set-up "
                          f"(no more limit cycling than they have), worst scenario {worst}", suffix=label,
                          per_scenario=against_shipped))
        if verdicts:
            inside = sum(v == "inside" for v in verdicts.values())
            out.append(Measurement(f"transfer_{rig}_prediction_inside_{label}", float(inside), "scenarios",
                                   f"rig_{rig}.py, {label} gains: measured RMS inside the predicted range "
                                   f"({', '.join(f'{_short(s)} {v}' for s, v in verdicts.items())})",
                                   float(len(verdicts)), ">=", {"verdicts": verdicts}))
    return out


def bench_transfer(folder: str | Path, quick: bool = False, say: Callable[[str], Any] = lambda s: None,
                   out_dir: str | Path | None = None, trials: int | None = None) -> list[Measurement]:
    """Run ``folder``'s chain on each of its plants (the first one only with ``quick``) and measure it.

    ``out_dir``: keep each plant's files in ``out_dir/rig_<x>`` (else a temporary folder, removed);
    ``trials``: ``tune --trials`` (default :data:`FULL_TRIALS`, :data:`QUICK_TRIALS` with ``quick``).
    A step that fails is a ``transfer_<rig>_failed_step`` measurement, not an exception.
    """
    folder, rigs = check_transfer_dir(folder)
    trials = trials or (QUICK_TRIALS if quick else FULL_TRIALS)
    if quick:
        rigs = rigs[:1]
    out: list[Measurement] = []
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="pneuservo-transfer-")
        root = Path(tmp.name)
    else:
        root = Path(out_dir)
    try:
        with _chain_imports(folder):
            chain = _import_file("pneuservo_bench_transfer_chain", folder / "chain.py")
            accepted = inspect.signature(chain.run_chain).parameters
            for path in rigs:
                rig = path.stem.removeprefix("rig_")
                config = {"short": quick, "trials": trials, "plant_options": dict(PLANT_OPTIONS)}
                say(f"transfer: {path.name}, {'short' if quick else 'full'} programmes, {trials} trials")
                workdir = root / path.stem
                t0 = time.perf_counter()
                try:
                    module = _import_file(f"pneuservo_bench_transfer_{path.stem}", path)
                    known = chain.known_rig(module.make_plant(**PLANT_OPTIONS))
                    kwargs: dict[str, Any] = dict(plant_target=f"{path}:make_plant", options=dict(PLANT_OPTIONS),
                                                  known_rig=known, workdir=workdir, short=quick, tune_trials=trials,
                                                  stop_on_failure=False)
                    if "progress" in accepted:
                        kwargs["progress"] = say
                    with _step_progress(say):
                        result = chain.run_chain(**kwargs)
                except Exception as exc:  # the plant or the chain itself broke: one failed row, not a traceback
                    lines = str(exc).strip().splitlines()
                    out.append(Measurement(f"transfer_{rig}_failed_step", 1.0, "exit code",
                                           f"{path.name}: {type(exc).__name__}: {lines[-1] if lines else ''}",
                                           0.0, "<=", {"exception": type(exc).__name__, "message": str(exc)[-2000:]}))
                    continue
                wall = time.perf_counter() - t0
                if out_dir is not None:  # the figures beside the files they came from
                    import json

                    from ..files import jsonable, write_text

                    write_text(workdir / "chain.json", json.dumps(jsonable(result), indent=1, default=str) + "\n", True)
                out.extend(transfer_measurements(rig, result, wall, workdir / "known.toml", config))
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out
