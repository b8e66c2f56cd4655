"""Tracking metrics over sampled signals (numpy arrays, uniformly or not).

(About 540 lines: every metric with its dataclass and its checks, and the checked
internal forms :func:`~pneuservo.sim.metrics.scenario_metrics` calls once per run.)

Definitions (``e = y − y_ref``, actual minus desired; all windows half-open
``[start, end)`` in seconds):

* **RMS / max error** over a steady-state window, and the same normalised by the
  reference's peak-to-peak swing inside the window (dimensionless; multiply by 100
  for %).
* **Amplitude ratio and phase lag** at the reference frequency ``f``: over the largest
  whole number of periods that fits the window from ``start``, least-squares fits of
  ``c0 + b sin(2πft) + c cos(2πft)`` to ``y`` and to ``y_ref``; writing each fit as
  ``R sin(2πft + ψ)``, amplitude ratio ``R_y / R_ref`` and phase lag
  ``ψ_ref − ψ_y`` in degrees wrapped to (−180, 180] — positive when ``y`` lags.
  A delay ``τ`` gives ``lag = 360·f·τ``.
* **Recovery time** after a disturbance at ``t_d``: the trailing moving RMS of ``e``
  over one reference period ``T``, ``r(t) = sqrt(mean of e² over the samples in
  (t − T, t])``; the baseline ``r0`` is the RMS of ``e`` over the
  ``baseline_periods`` periods before ``t_d``; the threshold is
  ``max(factor·r0, floor)``. Recovery time is ``t_r − t_d`` with ``t_r`` the earliest
  sample time ``≥ t_d`` from which ``r`` stays at or below the threshold until the end
  of the data (``inf`` if ``r`` ends above it). ``t_r`` is the *end* of the first
  good window (causal, conservative by up to one period); "periods to recover" is
  ``(t_r − t_d) / T``.
* **Per-segment** RMS / max error of a frequency sequence, optionally skipping the
  first ``settle_periods`` periods of each segment; **per-period** RMS within each
  segment (for learning curves).
* **Deadband comparison**: estimate − true overlap per side (V) and relative to the
  true overlap.

Every result is a frozen dataclass with ``to_dict()`` and ``units()`` (name → unit).
Bad windows raise :class:`~pneuservo.params.ParameterError` naming the argument and
the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Iterable, Protocol

import numpy as np

from ..params import ParameterError
from .caches import CACHES

__all__ = [
    "TrackingMetrics",
    "FrequencyMetrics",
    "RecoveryMetrics",
    "SegmentMetrics",
    "DeadbandComparison",
    "tracking_error",
    "amplitude_phase",
    "moving_rms",
    "recovery_time",
    "segment_metrics",
    "per_period_rms",
    "deadband_comparison",
    "last_periods",
]

#: placeholder in field units replaced by the signal's unit
_SIG = "{signal}"


def _m(unit: str, doc: str) -> Any:
    return dataclasses.field(metadata={"unit": unit, "doc": doc})


class _Named:
    """Names and units of a metrics dataclass."""

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary name → value (JSON-ready floats, ints, bools, strings)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            out[f.name] = float(v) if isinstance(v, (np.floating,)) else v
        return out

    def units(self) -> dict[str, str]:
        """Name → unit of every field."""
        sig = getattr(self, "unit", "")
        return {
            f.name: f.metadata.get("unit", "").replace(_SIG, sig)
            for f in dataclasses.fields(self)  # type: ignore[arg-type]
        }


@dataclass(frozen=True)
class TrackingMetrics(_Named):
    """RMS and maximum tracking error over a window."""

    rms: float = _m(_SIG, "RMS of e = y − y_ref")
    max_abs: float = _m(_SIG, "max |e|")
    rms_norm: float = _m("-", "rms / peak-to-peak of y_ref in the window")
    max_norm: float = _m("-", "max_abs / peak-to-peak of y_ref in the window")
    peak_to_peak: float = _m(_SIG, "peak-to-peak of y_ref in the window")
    start: float = _m("s", "window start")
    end: float = _m("s", "window end (last sample time)")
    n_samples: int = _m("-", "samples in the window")
    unit: str = _m("", "unit of the signal")


@dataclass(frozen=True)
class FrequencyMetrics(_Named):
    """First-harmonic comparison of output and reference at one frequency."""

    frequency: float = _m("Hz", "analysis frequency")
    amplitude_ratio: float = _m("-", "first-harmonic amplitude of y / that of y_ref")
    phase_lag: float = _m("deg", "phase of y_ref − phase of y, in (−180, 180]; positive = y lags")
    amplitude: float = _m(_SIG, "first-harmonic amplitude of y")
    amplitude_ref: float = _m(_SIG, "first-harmonic amplitude of y_ref")
    n_periods: int = _m("-", "whole periods used")
    start: float = _m("s", "start of the periods used")
    end: float = _m("s", "end of the periods used")
    unit: str = _m("", "unit of the signal")


@dataclass(frozen=True)
class RecoveryMetrics(_Named):
    """Recovery of the moving-RMS error after a disturbance (module docstring)."""

    recovery_time: float = _m("s", "t_r − t_d (inf if never recovered)")
    periods_to_recover: float = _m("-", "recovery_time / period")
    recovered: bool = _m("-", "moving RMS ends at or below the threshold")
    baseline_rms: float = _m(_SIG, "RMS error over the baseline periods before t_d")
    threshold: float = _m(_SIG, "max(factor · baseline_rms, floor)")
    peak_rms: float = _m(_SIG, "largest moving RMS after t_d")
    t_disturbance: float = _m("s", "disturbance time t_d")
    period: float = _m("s", "moving-RMS window T")
    unit: str = _m("", "unit of the signal")


@dataclass(frozen=True)
class SegmentMetrics(_Named):
    """Tracking error of one segment of a frequency sequence."""

    index: int = _m("-", "segment index")
    frequency: float = _m("Hz", "segment frequency")
    start: float = _m("s", "start of the evaluated part (after settle_periods)")
    end: float = _m("s", "end of the evaluated part")
    rms: float = _m(_SIG, "RMS error")
    max_abs: float = _m(_SIG, "max |error|")
    rms_norm: float = _m("-", "rms / peak-to-peak of y_ref in the segment")
    unit: str = _m("", "unit of the signal")


@dataclass(frozen=True)
class DeadbandComparison(_Named):
    """Learned deadband boundaries against the simulated valve's true overlaps."""

    estimate_n: float = _m("V", "estimated negative boundary d_n (magnitude)")
    estimate_p: float = _m("V", "estimated positive boundary d_p")
    true_n: float = _m("V", "true negative (exhaust-side) overlap")
    true_p: float = _m("V", "true positive (supply-side) overlap")
    abs_error_n: float = _m("V", "estimate_n − true_n")
    abs_error_p: float = _m("V", "estimate_p − true_p")
    rel_error_n: float = _m("-", "abs_error_n / true_n")
    rel_error_p: float = _m("-", "abs_error_p / true_p")


class _SegmentLike(Protocol):
    index: int
    start: float
    end: float
    frequency: float


# --------------------------------------------------------------------------- helpers


def _times(t: Any) -> np.ndarray:
    """``t`` as float64 sample times, checked: 1-D, at least 2, finite, strictly increasing."""
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or tt.size < 2:
        raise ParameterError(f"t: expected a 1-D array of at least 2 sample times (s), got shape {tt.shape}")
    if not np.all(np.isfinite(tt)) or np.any(np.diff(tt) <= 0):
        raise ParameterError("t: sample times must be finite and strictly increasing")
    return tt


def _signal(tt: np.ndarray, name: str, s: Any) -> np.ndarray:
    """Signal ``name`` as float64, shaped as the sample times ``tt``."""
    a = np.asarray(s, dtype=np.float64)
    if a.shape != tt.shape:
        raise ParameterError(f"{name}: shape {a.shape} does not match t {tt.shape}")
    return a


def _arrays(t: Any, *signals: tuple[str, Any]) -> tuple[np.ndarray, ...]:
    tt = _times(t)
    return (tt, *(_signal(tt, name, s) for name, s in signals))


def _window(t: np.ndarray, start: float, end: float, min_samples: int = 2) -> np.ndarray:
    """Boolean mask of ``start <= t < end``; ``end = inf`` runs to the last sample, inclusive."""
    sel = _window_slice(t, start, end, min_samples)
    mask = np.zeros(t.shape, dtype=bool)
    mask[sel] = True
    return mask


def _window_slice(t: np.ndarray, start: float, end: float, min_samples: int = 2) -> slice:
    """The samples with ``start <= t < end`` of checked sample times ``t`` (:func:`_times`: strictly
    increasing, so a contiguous run of them), as a slice; ``end = inf`` runs to the last sample."""
    t0, t1 = float(t[0]), float(t[-1])
    t_after = t1 + float(t[-1] - t[-2])  # the last sample covers one more sample period
    if not (math.isfinite(start) and t0 <= start < t1):
        raise ParameterError(f"start = {start!r} s: allowed range is [{t0:g}, {t1:g}) (the data's time span)")
    if math.isnan(end) or end <= start or (math.isfinite(end) and end > t_after * (1 + 1e-12)):
        raise ParameterError(
            f"end = {end!r} s: allowed range is ({start:g}, {t_after:g}] s, or inf for the end of the data"
        )
    i0 = int(np.searchsorted(t, start, side="left"))
    i1 = int(np.searchsorted(t, end, side="left")) if math.isfinite(end) else t.size
    n = max(0, i1 - i0)
    if n < min_samples:
        raise ParameterError(f"window [{start:g}, {end:g}) s holds {n} samples; needs at least {min_samples}")
    return slice(i0, i1)


def _uniform_dt(t: np.ndarray) -> float:
    d = np.diff(t)
    dt = float(np.mean(d))
    if np.max(np.abs(d - dt)) > 1e-6 * dt:
        raise ParameterError("t: this metric needs uniformly spaced samples (a fixed control period)")
    return dt


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"{name} = {value!r}: must be a finite number > 0")


def last_periods(t_end: float, frequency: float, n_periods: float) -> tuple[float, float]:
    """The window ``(start, end)`` (s) of the last ``n_periods`` periods before ``t_end``."""
    _positive("frequency", frequency)
    _positive("n_periods", n_periods)
    return t_end - n_periods / frequency, math.inf


# --------------------------------------------------------------------------- metrics


def tracking_error(t: Any, y: Any, y_ref: Any, start: float, end: float = math.inf,
                   unit: str = "m") -> TrackingMetrics:
    """RMS and maximum of ``e = y − y_ref`` over ``[start, end)``.

    Parameters
    ----------
    t : array_like
        Sample times, s (strictly increasing).
    y, y_ref : array_like
        Actual and desired signal, same unit (``unit``), same shape as ``t``.
    start, end : float
        Window, s. ``end = inf`` runs to the last sample (inclusive).
    unit : str
        Unit of ``y``, for :meth:`TrackingMetrics.units`.

    Returns
    -------
    TrackingMetrics
        ``rms_norm`` and ``max_norm`` divide by the peak-to-peak of ``y_ref`` in the
        window (``nan`` when that is 0: a constant reference has no swing).
    """
    t, y, y_ref = _arrays(t, ("y", y), ("y_ref", y_ref))
    return _tracking(t, y, y_ref, _window_slice(t, start, end), unit)


def _tracking(t: np.ndarray, y: np.ndarray, y_ref: np.ndarray, sel: slice, unit: str) -> TrackingMetrics:
    """:func:`tracking_error` of checked arrays over the samples ``sel`` (:func:`_window_slice`)."""
    e = y[sel] - y_ref[sel]
    rms = float(np.sqrt(np.mean(e * e)))
    mx = float(np.max(np.abs(e)))
    ptp = float(np.ptp(y_ref[sel]))
    norm = ptp if ptp > 0 else math.nan
    return TrackingMetrics(rms, mx, rms / norm, mx / norm, ptp, float(t[sel.start]), float(t[sel.stop - 1]),
                           sel.stop - sel.start, unit)


def _phasor_basis(tw: np.ndarray, w: float) -> np.ndarray:
    return np.column_stack((np.ones_like(tw), np.sin(w * tw), np.cos(w * tw)))


def _fit_basis(basis: np.ndarray, yw: np.ndarray) -> tuple[float, float]:
    (_, b, c), *_ = np.linalg.lstsq(basis, yw, rcond=None)
    return math.hypot(b, c), math.atan2(c, b)


def _reference_fit(tw: np.ndarray, w: float, yw: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    basis = _phasor_basis(tw, w)
    return basis, _fit_basis(basis, yw)


def _fit_phasor(tw: np.ndarray, yw: np.ndarray, w: float) -> tuple[float, float]:
    """Least-squares ``c0 + b sin(wt) + c cos(wt)``; returns amplitude R and phase ψ (rad)."""
    return _fit_basis(_phasor_basis(tw, w), yw)


def amplitude_phase(t: Any, y: Any, y_ref: Any, frequency: float, start: float, end: float = math.inf,
                    unit: str = "m") -> FrequencyMetrics:
    """Amplitude ratio and phase lag of ``y`` against ``y_ref`` at ``frequency``.

    Parameters
    ----------
    t, y, y_ref : array_like
        Sample times (s) and signals.
    frequency : float
        Analysis frequency, Hz (the reference's).
    start, end : float
        Window, s; the largest whole number of periods from ``start`` is used.
    unit : str
        Unit of the signals.

    Returns
    -------
    FrequencyMetrics
        Phase lag in degrees, positive when ``y`` lags ``y_ref``.
    """
    _positive("frequency", frequency)
    t, y, y_ref = _arrays(t, ("y", y), ("y_ref", y_ref))
    return _amplitude_phase(t, y, y_ref, frequency, start, end, unit)


def _amplitude_phase(t: np.ndarray, y: np.ndarray, y_ref: np.ndarray, frequency: float, start: float, end: float,
                     unit: str) -> FrequencyMetrics:
    """:func:`amplitude_phase` of checked arrays (``frequency`` checked too). The basis and the
    reference's fit are memoised (``CACHES.reference_fits``, :class:`~pneuservo.sim.caches.ExactMemo`):
    the same numbers, computed once per batch."""
    sel = _window_slice(t, start, end)
    t_last = float(t[sel.stop - 1])
    dt_last = float(t[-1] - t[-2])
    span = t_last + dt_last - start  # the last sample represents one more sample period
    n_per = int(math.floor(span * frequency + 1e-9))
    if n_per < 1:
        raise ParameterError(
            f"window [{start:g}, {end:g}) s: shorter than one period of {frequency:g} Hz ({1 / frequency:g} s)"
        )
    stop = start + n_per / frequency
    use = slice(sel.start, min(sel.stop, int(np.searchsorted(t, stop - 1e-12 * max(1.0, abs(stop)), side="left"))))
    w = 2.0 * math.pi * frequency
    basis, (r_r, psi_r) = CACHES.reference_fits.get((t[use], w, np.ascontiguousarray(y_ref[use])), _reference_fit)
    r_y, psi_y = _fit_basis(basis, np.ascontiguousarray(y[use]))
    if r_r == 0.0:
        raise ParameterError(f"y_ref: no component at {frequency:g} Hz in the window; amplitude ratio undefined")
    lag = math.degrees(psi_r - psi_y)
    lag = lag - 360.0 * math.ceil((lag - 180.0) / 360.0)  # wrap to (−180, 180]
    return FrequencyMetrics(float(frequency), r_y / r_r, lag, r_y, r_r, n_per, start, stop, unit)


def moving_rms(t: Any, e: Any, period: float) -> np.ndarray:
    """Trailing moving RMS of ``e`` over one ``period`` (s), uniformly sampled ``t``.

    ``out[i]`` is the RMS of the ``n = round(period/dt)`` samples ending at ``i``;
    ``nan`` for the first ``n − 1`` samples (window not yet full).
    """
    t, e = _arrays(t, ("e", e))
    dt = _uniform_dt(t)
    _positive("period", period)
    n = int(round(period / dt))
    if n < 2 or n > t.size:
        raise ParameterError(
            f"period = {period!r} s: allowed range is [{2 * dt:g}, {t.size * dt:g}] s for this sampling"
        )
    c = np.concatenate(([0.0], np.cumsum(e * e)))
    out = np.full(t.size, np.nan)
    ms = (c[n:] - c[:-n]) / n
    out[n - 1:] = np.sqrt(np.maximum(ms, 0.0))  # cumsum round-off can go a hair negative
    return out


def recovery_time(t: Any, e: Any, t_disturbance: float, period: float, factor: float = 1.5,
                  baseline_periods: float = 2.0, floor: float = 0.0, unit: str = "m") -> RecoveryMetrics:
    """Time for the moving-RMS error to return to its pre-disturbance level.

    Parameters
    ----------
    t, e : array_like
        Uniformly spaced sample times (s) and tracking error (``unit``).
    t_disturbance : float
        Time the disturbance starts, s.
    period : float
        Moving-RMS window, s (the reference period).
    factor : float
        Threshold as a multiple of the baseline RMS, ≥ 1.
    baseline_periods : float
        Periods before ``t_disturbance`` for the baseline RMS, > 0.
    floor : float
        Absolute lower bound of the threshold (``unit``), ≥ 0; keeps a perfect
        baseline from making recovery impossible.
    unit : str
        Unit of ``e``.

    Returns
    -------
    RecoveryMetrics
        See the module docstring for the exact definition.
    """
    t, e = _arrays(t, ("e", e))
    if not (math.isfinite(factor) and factor >= 1.0):
        raise ParameterError(f"factor = {factor!r}: allowed range is [1, inf)")
    _positive("baseline_periods", baseline_periods)
    if not (math.isfinite(floor) and floor >= 0.0):
        raise ParameterError(f"floor = {floor!r} {unit}: allowed range is [0, inf)")
    r = moving_rms(t, e, period)
    b0 = t_disturbance - baseline_periods * period
    if not (math.isfinite(t_disturbance) and t[0] <= b0 and t_disturbance < t[-1]):
        raise ParameterError(
            f"t_disturbance = {t_disturbance!r} s: allowed range is [{t[0] + baseline_periods * period:g}, "
            f"{t[-1]:g}) s (needs baseline_periods = {baseline_periods:g} periods of data before it)"
        )
    base_mask = (t >= b0) & (t < t_disturbance)
    baseline = float(np.sqrt(np.mean(e[base_mask] ** 2)))
    thr = max(factor * baseline, floor)
    after = np.nonzero(t >= t_disturbance)[0]
    ra = r[after]
    above = np.nonzero(~(ra <= thr))[0]  # nan (window not full) counts as not recovered
    if above.size == 0:
        i_rec = after[0]
    elif above[-1] == ra.size - 1:
        i_rec = -1
    else:
        i_rec = after[above[-1] + 1]
    peak = float(np.nanmax(ra)) if np.any(np.isfinite(ra)) else math.nan
    if i_rec < 0:
        rt = math.inf
    else:
        rt = float(t[i_rec] - t_disturbance)
    return RecoveryMetrics(rt, rt / period, i_rec >= 0, baseline, thr, peak, float(t_disturbance), float(period), unit)


def segment_metrics(t: Any, y: Any, y_ref: Any, segments: Iterable[_SegmentLike], settle_periods: float = 0.0,
                    unit: str = "N") -> tuple[SegmentMetrics, ...]:
    """RMS and max error of each segment of a frequency sequence.

    Parameters
    ----------
    t, y, y_ref : array_like
        Sample times (s), actual and desired signal.
    segments : iterable of Segment
        From :meth:`pneuservo.sim.references.SequenceRef.segments`; each needs
        ``index``, ``start``, ``end`` (s) and ``frequency`` (Hz). A segment running past
        the data is cut at the last sample.
    settle_periods : float
        Periods skipped at the start of each segment (transient after the change).
    """
    if not (math.isfinite(settle_periods) and settle_periods >= 0):
        raise ParameterError(f"settle_periods = {settle_periods!r}: allowed range is [0, inf)")
    t, y, y_ref = _arrays(t, ("y", y), ("y_ref", y_ref))
    out = []
    for i, seg in enumerate(segments):
        a = seg.start + settle_periods / seg.frequency
        if a >= seg.end:
            raise ParameterError(
                f"settle_periods = {settle_periods!r}: segments[{i}] has only {(seg.end - seg.start) * seg.frequency:g} periods"
            )
        if a < t[0] or a >= t[-1]:
            raise ParameterError(
                f"segments[{i}] starts (after settling) at {a:g} s, outside the data [{t[0]:g}, {t[-1]:g}] s"
            )
        end = seg.end if seg.end < t[-1] else math.inf
        m = tracking_error(t, y, y_ref, a, end, unit)
        out.append(SegmentMetrics(int(seg.index), float(seg.frequency), a, m.end, m.rms, m.max_abs, m.rms_norm, unit))
    return tuple(out)


def per_period_rms(t: Any, e: Any, segments: Iterable[_SegmentLike]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RMS error of every whole period of every segment (learning curves, Fig. 4).

    Returns
    -------
    t_mid : ndarray
        Centre time of each period, s.
    rms : ndarray
        RMS of ``e`` over the period (unit of ``e``).
    segment : ndarray
        Index of the segment each period belongs to.
    """
    t, e = _arrays(t, ("e", e))
    mids, vals, idx = [], [], []
    for seg in segments:
        p = 1.0 / seg.frequency
        n = int(math.floor((min(seg.end, t[-1] + (t[-1] - t[-2])) - seg.start) / p + 1e-9))
        for k in range(n):
            a, b = seg.start + k * p, seg.start + (k + 1) * p
            m = (t >= a - 1e-12) & (t < b - 1e-12)
            if m.sum() < 2:
                continue
            mids.append(0.5 * (a + b))
            vals.append(math.sqrt(float(np.mean(e[m] ** 2))))
            idx.append(int(seg.index))
    return np.array(mids), np.array(vals), np.array(idx, dtype=np.int64)


def deadband_comparison(estimate_n: float, estimate_p: float, true_n: float, true_p: float) -> DeadbandComparison:
    """Compare learned deadband boundaries with the valve's true overlaps (all V, magnitudes).

    Errors are signed, estimate minus truth; relative errors divide by the truth,
    which must therefore be > 0.
    """
    for name, v in (("estimate_n", estimate_n), ("estimate_p", estimate_p)):
        if not math.isfinite(v):
            raise ParameterError(f"{name} = {v!r} V: must be a finite number")
    _positive("true_n", true_n)
    _positive("true_p", true_p)
    en, ep = estimate_n - true_n, estimate_p - true_p
    return DeadbandComparison(float(estimate_n), float(estimate_p), float(true_n), float(true_p),
                              en, ep, en / true_n, ep / true_p)
