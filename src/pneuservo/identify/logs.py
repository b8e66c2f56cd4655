"""Measured logs for identification: read a log (:func:`pneuservo.sim.logs.open_log`), check it, put it on one time base.

A :class:`MeasuredLog` is what the fit replays: the valve commands ``u1``, ``u2`` (complete,
one per control sample), the external force and supply pressure where they were logged,
and the measured position and chamber pressures (NaN where a sample is missing or was
excluded), on a uniform grid of the rig's control period, plus whether the rod was clamped.

Sources (:func:`read_log`):

* Parquet files written by :meth:`pneuservo.sim.result.SimResult.save` — ``pneuservo
  simulate`` / ``openloop`` in simulation and ``pneuservo run`` on hardware write the same
  schema (``sim/result.py``, ``rt/results.py``): columns ``t, u1, u2, x_meas, p1_meas,
  p2_meas`` and, when known, ``f_ext``, ``p_supply``; SI units in the schema;
* runtime log streams (``pneuservo run``'s ``<stem>.arrows``, as far as they are complete): the
  loop's ``u1, u2, x_meas, p1_meas, p2_meas`` at ``t = k · period``;
* CSV files: by default pneuservo's own ``name [unit]`` header (``SimResult.to_csv``);
  any other CSV through a column map (:class:`ColumnMap`, a TOML file) naming the column of
  each signal, its unit and whether the rod was clamped.

Reading is :mod:`pneuservo.sim.logs`'s (one reader for every kind of log); this module adds the
checks a fit needs. Every problem is a :class:`~pneuservo.params.ParameterError` of one line naming the file, the
signal and what is wrong: a missing column, a CSV that is not UTF-8, a column that is
ambiguous (a header twice, one signal under two headers) or read for two signals, a unit
that is not the signal's (or values that cannot be in the declared unit: positions beyond
the stroke, pressures that are not absolute, commands outside 0–10 V), NaN or infinite commands, a time base that is not a
whole multiple of the control period, a log too short, a rod that never moves. Missing
periods (a real-time loop's skipped samples) are filled with the held command and no
measurement; NaN stretches in the measurements are excluded from the fit; both are
listed in :attr:`MeasuredLog.notes` for the report.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..params import ParameterError
from ..plant.mechanics import MechanicsParams
from ..sim.logs import (
    OPTIONAL_SIGNALS,
    REQUIRED_SIGNALS,
    SIGNAL_UNITS,
    ColumnMap,
    LogError,
    check_regular_file,
    load_column_map,
    log_kind,
    open_log,
)

__all__ = ["MeasuredLog", "ColumnMap", "read_log", "load_column_map", "valve_exercised", "describe_commands",
           "REQUIRED_SIGNALS", "OPTIONAL_SIGNALS", "SIGNAL_UNITS", "MIN_SAMPLES", "MAX_GAP_SAMPLES"]

#: the shortest log the fit accepts, samples (1 s at 1 kHz)
MIN_SAMPLES = 1000
#: longest gap of missing periods that is filled (the command held), samples; a longer one is an error
MAX_GAP_SAMPLES = 100

# a step this far (fraction of the period) from a whole number of periods is not on the grid
_GRID_TOLERANCE = 0.01
# a free rod has moved if x_meas spans more than this (m) ...
_MIN_TRAVEL = 2.5e-4
# ... and a clamped rod has not if it spans less than this (m)
_MAX_CLAMPED_TRAVEL = 5e-4
# a command channel varies if it spans more than this, V
_MIN_COMMAND_SPAN = 0.05
# rod travel, m, over which both chamber pressures must change (their volumes do)
_SWEEP = 5e-3
# a chamber pressure responds if it spans more than this, Pa
_MIN_PRESSURE_SPAN = 3.0e3
# a measured signal with more NaN than this fraction is unusable
_MAX_NAN_FRACTION = 0.5


@dataclass
class MeasuredLog:
    """One log on a uniform time base, ready to replay.

    Attributes
    ----------
    name : str
        Label in reports (the file's stem).
    source : str
        The file it came from.
    period : float
        Control period, s (every row is one period after the previous).
    t : ndarray, shape (n,)
        Sample times, s.
    u1, u2 : ndarray, shape (n,)
        Valve commands, V (0–10, 5 = centre); complete.
    f_ext : ndarray, shape (n,)
        External force on the rod, N (zeros when not logged).
    p_supply : ndarray, shape (n,) or None
        Supply pressure, Pa absolute; None when not logged (the rig's supply is used).
    x, p1, p2 : ndarray, shape (n,)
        Measured rod position (m) and chamber pressures (Pa absolute); NaN where missing.
    blocked : bool
        The rod was clamped (a blocked-rod experiment).
    notes : list of str
        What was filled or excluded, for the report.
    """

    name: str
    source: str
    period: float
    t: np.ndarray
    u1: np.ndarray
    u2: np.ndarray
    f_ext: np.ndarray
    p_supply: np.ndarray | None
    x: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    blocked: bool
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.t)

    @property
    def duration(self) -> float:
        """Length of the log, s."""
        return (self.n - 1) * self.period

    def measured(self) -> np.ndarray:
        """Measured signals as an (n, 3) array: x (m), p1, p2 (Pa); NaN where missing."""
        return np.column_stack([self.x, self.p1, self.p2])

    def clamp_position(self) -> float:
        """Where the rod was clamped, m (the median measured position)."""
        return float(np.nanmedian(self.x))


# --------------------------------------------------------------------------- reading


def read_log(path: str | os.PathLike, period: float, position_range: float, supply_pressure: float,
             columns: ColumnMap | None = None, name: str | None = None, blocked: bool | None = None) -> MeasuredLog:
    """Read and check one log.

    Parameters
    ----------
    path : str or PathLike
        A ``.parquet`` result (pneuservo's schema), an ``.arrows`` runtime log stream or a ``.csv`` file.
    period : float
        The rig's control period, s; the log's time steps must be whole multiples of it.
    position_range : float
        Full scale of the position sensor, m (the stroke): measured positions must lie in it.
    supply_pressure : float
        The rig's nominal supply, Pa absolute (pressures far above it are not in Pa).
    columns : ColumnMap, optional
        How to read a CSV (ignored for Parquet and streams, whose columns and units are pneuservo's).
    name : str, optional
        Label in reports (default: the file's stem).
    blocked : bool, optional
        Whether the rod was clamped in this log (``--blocked`` / ``--free``), overriding the
        column map's ``[log] blocked``; None: from the log (a Parquet result's rig metadata,
        else the column map, else free). A Parquet log whose metadata says otherwise is refused.

    Raises
    ------
    ParameterError
        One line naming the file and the problem.
    """
    p = Path(path)
    label = name or p.stem
    # never open a FIFO or a device: reading one blocks or never ends
    check_regular_file(p, str(p), missing="no such log file", hint="; a log must be a .parquet or .csv file on disk")
    suffix = p.suffix.lower()
    if suffix not in (".parquet", ".arrows", ".csv"):
        raise ParameterError(f"{p}: a log must be a .parquet result or a .csv file (or an .arrows log stream of "
                             f"pneuservo run), not {p.suffix or 'a file without suffix'!r}")
    kind = log_kind(p) if suffix == ".csv" else None
    if kind not in (None, "csv"):  # a Parquet file or a log stream: read as a CSV it would skip their checks
        raise ParameterError(f"{p}: {'a Parquet file' if kind == 'parquet' else 'an Arrow log stream'} named .csv; "
                             f"name it .{'parquet' if kind == 'parquet' else 'arrows'}")
    try:
        res = open_log(p, columns=columns if suffix == ".csv" else None)
    except (LogError, OSError) as exc:
        text = str(exc)
        raise ParameterError(text if str(p) in text else f"{p}: {text}") from None
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many types for a damaged file
        raise ParameterError(f"{p}: not a readable pneuservo result ({type(exc).__name__})") from None
    if suffix == ".csv":
        raw = {"t": np.asarray(res.t, dtype=np.float64), **{sig: res[sig] for sig in res.names}}
        own = (columns or ColumnMap()).blocked
    else:
        raw, own = _pneuservo_signals(p, res)
        if blocked is not None and own is not None and own != blocked:
            raise ParameterError(f"{p}: the log's own metadata says the rod was {'clamped' if own else 'free'} "
                                 f"(mechanics.blocked = {str(own).lower()}), but it is given as "
                                 f"{'clamped (--blocked)' if blocked else 'free (--free)'}; drop that option")
    blocked = own if blocked is None else blocked
    if suffix != ".csv" and res.metadata.get("complete") is False and len(raw["t"]) < MIN_SAMPLES:
        # a stream cut inside a record batch (a copy stopped early, a full disk) reads only its whole batches
        raise ParameterError(f"{p}: the log stream is cut short: {len(raw['t'])} whole samples before its damaged end; "
                             f"a log needs at least {MIN_SAMPLES} ({MIN_SAMPLES * period:g} s)")
    return _checked(p, label, raw, blocked, period, position_range, supply_pressure)


def _pneuservo_signals(p: Path, res) -> tuple[dict[str, np.ndarray], bool | None]:
    """The measured signals of a Parquet result or a log stream (pneuservo's names, SI), and whether its metadata
    says the rod was clamped (None: not said)."""
    raw: dict[str, np.ndarray] = {}
    for sig in REQUIRED_SIGNALS + OPTIONAL_SIGNALS:
        if sig != "t" and sig not in res:
            if sig in REQUIRED_SIGNALS:
                raise ParameterError(f"{p}: no column {sig!r} (a log needs {', '.join(REQUIRED_SIGNALS)}); "
                                     f"it has {', '.join(res.names[:12])}{' …' if len(res.names) > 12 else ''}")
            continue
        values = np.asarray(res.t if sig == "t" else res[sig])
        if _kind_name(values) is not None:  # text ("5.0" would convert), booleans, dates: not a signal
            raise ParameterError(f"{p}: column {sig!r} holds {_kind_name(values)}, not numbers; every signal of a log "
                                 "is one number per sample")
        try:
            raw[sig] = values.astype(np.float64)
        except (TypeError, ValueError):  # a column of lists in a damaged file
            raise ParameterError(f"{p}: column {sig!r} does not hold one number per sample") from None
        if raw[sig].ndim != 1:
            raise ParameterError(f"{p}: column {sig!r} does not hold one number per sample")
        unit = res.units.get(sig, "")
        if sig != "t" and unit != SIGNAL_UNITS[sig]:
            raise ParameterError(f"{p}: column {sig!r} is in {unit!r}; pneuservo logs are in SI ({SIGNAL_UNITS[sig]!r})")
    blocked = None
    rig = res.metadata.get("rig") if isinstance(res.metadata, dict) else None
    mech = rig.get("mechanics") if isinstance(rig, dict) else None  # damaged metadata: not known, as for a CSV
    if isinstance(mech, dict) and isinstance(mech.get("blocked"), bool):
        blocked = mech["blocked"]
    return raw, blocked


def _kind_name(values: np.ndarray) -> str:
    """What a column holds that is not numbers (text, bytes, true/false, dates), for messages; None: numbers
    or objects left to the conversion (lists fail it)."""
    if values.dtype.kind == "O" and values.size and isinstance(values.flat[0], (str, bytes, bool)):
        return {str: "text", bytes: "bytes", bool: "true/false values"}[type(values.flat[0])]
    return {"U": "text", "S": "bytes", "b": "true/false values", "M": "dates", "m": "durations"}.get(values.dtype.kind)


# --------------------------------------------------------------------------- checks


def _span(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.max() - finite.min()) if finite.size else 0.0


def _stretches(bad: np.ndarray, t: np.ndarray) -> str:
    """``"t = 1.200–1.350 s"`` of the first stretch of True in ``bad`` (and how many more)."""
    idx = np.flatnonzero(bad)
    breaks = np.flatnonzero(np.diff(idx) > 1)
    first_end = idx[breaks[0]] if breaks.size else idx[-1]
    more = f" and {breaks.size} more stretch{'es' if breaks.size > 1 else ''}" if breaks.size else ""
    return f"t = {t[idx[0]]:.3f}–{t[first_end]:.3f} s{more}"


def _time_grid(p: Path, t: np.ndarray, period: float) -> np.ndarray:
    """Sample index (in periods from the first row) of every row; errors name a step off the grid."""
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ParameterError(f"{p}: t is NaN or infinite at row {i + 2}; the time column must be complete")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise ParameterError(f"{p}: t does not increase at row {i + 3} (t = {t[i + 1]:.6g} s after {t[i]:.6g} s)")
    median = float(np.median(dt))
    if abs(median - period) > _GRID_TOLERANCE * period:
        hint = " (t in ms?)" if abs(median - 1000 * period) < 0.05 * 1000 * period else ""
        raise ParameterError(f"{p}: the time step is {median:.6g} s, the rig's control period is {period:g} s{hint}; "
                             "log at the control rate or set control_period in the --start rig")
    steps = dt / period
    whole = np.rint(steps)
    off = np.abs(steps - whole) > _GRID_TOLERANCE
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        raise ParameterError(f"{p}: non-uniform time base: row {i + 3} (t = {t[i + 1]:.6g} s) is {dt[i]:.6g} s after "
                             f"the previous one; every step must be a whole multiple of the {period:g} s control period")
    if np.any(whole > MAX_GAP_SAMPLES + 1):
        i = int(np.flatnonzero(whole > MAX_GAP_SAMPLES + 1)[0])
        raise ParameterError(f"{p}: non-uniform time base: a gap of {dt[i]:.6g} s at t = {t[i]:.6g} s (at most "
                             f"{MAX_GAP_SAMPLES} missing periods are filled); split the log there")
    return np.concatenate([[0], np.cumsum(whole.astype(np.int64))])


def _checked(p: Path, label: str, raw: dict[str, np.ndarray], blocked: bool | None, period: float,
             position_range: float, supply_pressure: float) -> MeasuredLog:
    notes: list[str] = []
    n_rows = len(raw["t"])
    if n_rows < MIN_SAMPLES:
        raise ParameterError(f"{p}: {n_rows} samples; a log needs at least {MIN_SAMPLES} ({MIN_SAMPLES * period:g} s)")
    k = _time_grid(p, raw["t"], period)
    n = int(k[-1]) + 1
    t = raw["t"][0] + np.arange(n) * period
    missing = n - n_rows
    if missing:
        notes.append(f"{missing} missing control periods (gaps in t) filled with the held command, "
                     "their measurements excluded")
    # commands: complete, 0–10 V; a missing period holds the last command (the DAC holds it)
    held = np.searchsorted(k, np.arange(n), side="right") - 1  # the row whose command holds at each period
    cmds = {}
    for sig in ("u1", "u2"):
        v = raw[sig]
        bad = ~np.isfinite(v)
        if np.any(bad):
            raise ParameterError(f"{p}: {sig} is NaN or infinite at {_stretches(bad, raw['t'])}; the valve commands "
                                 "must be complete to replay the log (cut the log there)")
        lo, hi = float(v.min()), float(v.max())
        if lo < -1e-9 or hi > 10.0 + 1e-9:
            hint = ""
            if lo < 0 and hi <= 5.0 + 1e-9:
                hint = " (centred commands? identify needs 0–10 V with 5 V at centre)"
            elif hi > 10.0 and hi <= 100.0:
                hint = " (percent? identify needs volts)"
            elif hi > 100.0:
                hint = " (millivolts? declare the unit mV)"
            raise ParameterError(f"{p}: {sig} ranges {lo:.4g}…{hi:.4g} V; valve commands are 0–10 V{hint}")
        cmds[sig] = v[held]
    # optional inputs: used when logged, entirely NaN means not logged
    inputs = {}
    for sig in OPTIONAL_SIGNALS:
        v = raw.get(sig)
        if v is None or not np.any(np.isfinite(v)):
            inputs[sig] = None
            notes.append({"f_ext": "f_ext not logged: no external force assumed",
                          "p_supply": "p_supply not logged: the rig's supply pressure is used"}[sig])
            continue
        if not np.all(np.isfinite(v)):
            raise ParameterError(f"{p}: {sig} is NaN at {_stretches(~np.isfinite(v), raw['t'])}; an input must be "
                                 "complete or left out")
        inputs[sig] = v[held]
    fe = inputs["f_ext"]
    if fe is not None:  # the range of a constant load (mechanics.load_force) bounds a logged one too
        lo, hi = (MechanicsParams.__dataclass_fields__["load_force"].metadata[k] for k in ("lo", "hi"))
        if fe.min() < lo or fe.max() > hi:
            raise ParameterError(f"{p}: f_ext ranges {fe.min():.4g}…{fe.max():.4g} N; an external force on the rod "
                                 f"lies in [{lo:g}, {hi:g}] N (the range of mechanics.load_force; in N?)")
    ps = inputs["p_supply"]
    if ps is not None and (ps.min() < 1.5e5 or ps.max() > 2.0e6):
        raise ParameterError(f"{p}: p_supply ranges {ps.min():.4g}…{ps.max():.4g} Pa; an absolute supply pressure "
                             "is 150 kPa–2 MPa (in kPa or bar, or gauge?)")
    # measurements: NaN stretches excluded, values checked against their unit
    meas = {}
    p_top = max(supply_pressure, ps.max() if ps is not None else 0.0)
    for sig in ("x_meas", "p1_meas", "p2_meas"):
        infinite = np.isinf(raw[sig])
        if np.any(infinite):  # a NaN is a missing sample; an infinity is a reading gone wrong, not to be dropped
            raise ParameterError(f"{p}: {sig} is infinite at {_stretches(infinite, raw['t'])}; a measurement is a "
                                 "finite number, or NaN (empty in a CSV) where it is missing")
        v = np.full(n, np.nan)
        v[k] = raw[sig]
        bad_rows = ~np.isfinite(raw[sig])
        nan_fraction = np.count_nonzero(~np.isfinite(v)) / n
        if nan_fraction > _MAX_NAN_FRACTION:
            raise ParameterError(f"{p}: {sig} is NaN in {100 * nan_fraction:.0f} % of the samples; at most "
                                 f"{100 * _MAX_NAN_FRACTION:.0f} % can be excluded")
        if np.any(bad_rows):
            notes.append(f"{sig}: {np.count_nonzero(bad_rows)} NaN samples excluded from the fit "
                         f"({_stretches(bad_rows, raw['t'])})")
        lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
        if sig == "x_meas":
            if lo < -0.05 * position_range or hi > 1.05 * position_range:
                hint = " (in mm?)" if hi > 10 * position_range else ""
                raise ParameterError(f"{p}: x_meas ranges {lo:.4g}…{hi:.4g} m but the position sensor spans 0…"
                                     f"{position_range:g} m{hint}; positions are in m from fully retracted")
        else:
            if hi < 2.0e4:
                raise ParameterError(f"{p}: {sig} ranges {lo:.4g}…{hi:.4g} Pa; absolute chamber pressures are "
                                     "tens to hundreds of kPa (in kPa or bar? declare the unit)")
            if lo < 1.0e4:
                raise ParameterError(f"{p}: {sig} goes down to {lo:.4g} Pa; chamber pressures must be absolute "
                                     "(gauge? add the atmospheric pressure)")
            if hi > 2.0 * p_top:
                raise ParameterError(f"{p}: {sig} reaches {hi:.4g} Pa, more than twice the supply "
                                     f"({p_top:.4g} Pa): not in Pa?")
        meas[sig] = v
    x_span = _span(meas["x_meas"])
    if blocked is None:
        blocked = False
    if blocked and x_span > _MAX_CLAMPED_TRAVEL:
        raise ParameterError(f"{p}: the log is of a clamped rod but x_meas moves {1e3 * x_span:.2f} mm")
    spans = {sig: _span(cmds[sig]) for sig in ("u1", "u2")}
    if max(spans.values()) < _MIN_COMMAND_SPAN:
        raise ParameterError(f"{p}: neither u1 nor u2 ever changes (u1 {cmds['u1'].min():.3f}…{cmds['u1'].max():.3f} V, "
                             f"u2 {cmds['u2'].min():.3f}…{cmds['u2'].max():.3f} V): nothing to identify")
    if not blocked and x_span < _MIN_TRAVEL:
        moving = ", ".join(f"{s} {cmds[s].min():.3f}…{cmds[s].max():.3f} V" for s in ("u1", "u2"))
        raise ParameterError(f"{p}: the command channels never move the rod (x_meas spans {1e3 * x_span:.3f} mm; {moving}): "
                             "the commands stay inside the valves' deadband or the supply is off; if the rod was clamped, "
                             "mark the log blocked")
    for psig in ("p1_meas", "p2_meas"):
        # a rod that sweeps millimetres changes both chambers' volumes: a pressure reading that
        # does not follow is a stuck or disconnected sensor, which the fit would explain away
        if not blocked and x_span > _SWEEP and _span(meas[psig]) < _MIN_PRESSURE_SPAN:
            raise ParameterError(f"{p}: {psig} stays within {_span(meas[psig]) / 1e3:.3g} kPa while the rod moves "
                                 f"{1e3 * x_span:.1f} mm: a stuck or disconnected pressure sensor?")
    for sig, psig in (("u1", "p1_meas"), ("u2", "p2_meas")):
        if spans[sig] < _MIN_COMMAND_SPAN:
            notes.append(f"{sig} never changes ({cmds[sig].min():.3f} V)")
        elif _span(meas[psig]) < _MIN_PRESSURE_SPAN and (blocked or x_span < _MIN_TRAVEL):
            notes.append(f"{sig} never changes {psig[:2]} by more than {_MIN_PRESSURE_SPAN / 1e3:g} kPa")
    return MeasuredLog(
        name=label, source=str(p), period=period, t=t, u1=cmds["u1"], u2=cmds["u2"],
        f_ext=inputs["f_ext"] if inputs["f_ext"] is not None else np.zeros(n), p_supply=ps,
        x=meas["x_meas"], p1=meas["p1_meas"], p2=meas["p2_meas"], blocked=bool(blocked), notes=notes,
    )


def valve_exercised(log: MeasuredLog, valve: int) -> bool:
    """Whether valve 1 or 2 (``valve``) acted in ``log``: its command varied and its chamber's air moved.

    A chamber's air moved if its pressure changed by more than a few kPa or the rod moved.
    """
    u = log.u1 if valve == 1 else log.u2
    pressure = log.p1 if valve == 1 else log.p2
    if _span(u) < _MIN_COMMAND_SPAN:
        return False
    return _span(pressure) >= _MIN_PRESSURE_SPAN or (not log.blocked and _span(log.x) >= _MIN_TRAVEL)


def describe_commands(log: MeasuredLog, valve: int) -> str:
    """``"u2 4.999…5.001 V"``: the range of one command channel, for messages."""
    u = log.u1 if valve == 1 else log.u2
    return f"u{valve} {u.min():.3f}…{u.max():.3f} V"
