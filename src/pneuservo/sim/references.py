"""Reference generators for the closed loop: sine, square, sawtooth, sequences, arrays.

(One file on purpose: every kind shares the waveform kernels and the edge smoothing, and a
kind is one small dataclass; the table the kernels read is built from them in
:mod:`pneuservo.sim.reference_table`.)

Every reference is a frozen, validated dataclass with ``.sample(t) -> (value, d1, d2)``
(the value and its first and second time derivatives at the times ``t``, s). Units
follow the use: metres for a position reference, newtons for a force reference.
:func:`pneuservo.sim.reference_table.build_reference_table` fills from them the float64
table of shape ``(N, N_REF)`` laid out by :class:`pneuservo.layouts.R` that the closed
loop reads one row per control sample.

Conventions shared by the periodic waveforms (``A`` amplitude, ``f`` frequency, ``φ``
phase, cycle count ``u(t) = f t + φ / 2π``):

* sine: ``offset + A sin(2π u)``;
* square: ``offset + A sign(sin(2π u))`` — it jumps up at whole cycles and down at
  half cycles, so its fundamental is in phase with the sine of the same phase;
* sawtooth: rises with slope ``2 A f`` through ``offset`` at whole cycles and drops
  from ``+A`` to ``-A`` at half cycles (fundamental again in phase with the sine).

Derivatives are analytic. The square and sawtooth jumps have no finite derivative:
with ``edge_time = 0`` (ideal jumps) the derivatives are those of the pieces between
jumps — 0 for the square, ``2 A f`` and 0 for the sawtooth — and the jump itself
contributes nothing (the Dirac part of the distributional derivative is dropped). With
``edge_time = w > 0`` each jump is replaced by a quintic smooth step
``S(τ) = 6τ⁵ − 15τ⁴ + 10τ³`` lasting ``w`` seconds and centred on the ideal jump time;
value, first and second derivative are then continuous and exact.

Frequency sequences (:class:`SequenceRef`) keep the phase continuous across segment
boundaries by accumulating cycles; :meth:`SequenceRef.segments` gives the start and
end time and frequency of each segment, which the metrics use.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import ClassVar, Union

import numpy as np

from .._jit import allocating
from ..params import ParameterError, check_number, spec, validate

__all__ = [
    "Waveform",
    "SegmentUnit",
    "ConstantRef",
    "SineRef",
    "SquareRef",
    "SawtoothRef",
    "SequenceRef",
    "ArrayRef",
    "Reference",
    "Segment",
]

_TWO_PI = 2.0 * math.pi
#: an array reference's sample times lie within ± this, s (ten times the longest run, 36000 s)
ARRAY_TIME_MAX = 3.6e5
#: ... and this far apart at least, s (far below any control period)
ARRAY_SPACING_MIN = 1e-6


class Waveform(str, Enum):
    """Shape of a periodic reference (TOML value in quotes)."""

    SINE = "sine"
    SQUARE = "square"
    SAWTOOTH = "sawtooth"


class _W(IntEnum):
    """Waveform codes of the kernels."""

    SINE = 0
    SQUARE = 1
    SAWTOOTH = 2


_WAVE_CODE = {Waveform.SINE: _W.SINE, Waveform.SQUARE: _W.SQUARE, Waveform.SAWTOOTH: _W.SAWTOOTH}


class SegmentUnit(str, Enum):
    """How the lengths of a sequence's segments are given."""

    PERIODS = "periods"  #: number of periods of the segment's frequency
    SECONDS = "seconds"  #: duration, s


# --------------------------------------------------------------------------- kernels


@allocating
def _smoothstep(tau):
    """Quintic smooth step S(τ) on [0, 1] and its first two derivatives dS/dτ, d²S/dτ²."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    om = 1.0 - tau
    ds = 30.0 * t2 * om * om
    dds = 60.0 * tau * om * (1.0 - 2.0 * tau)
    return s, ds, dds


@allocating
def _step(dt, edge):
    """Unit step at dt = 0 (dt = time since the jump, s), ramped over ``edge`` seconds.

    Returns H, dH/dt, d²H/dt². With ``edge = 0`` the step is ideal and right-continuous
    and its derivatives are 0 (the Dirac part is dropped, module docstring).
    """
    if edge <= 0.0:
        return (1.0 if dt >= 0.0 else 0.0), 0.0, 0.0
    s, ds, dds = _smoothstep(dt / edge + 0.5)
    return s, ds / edge, dds / (edge * edge)


@allocating
def _wave(kind, cycles, freq, amp, offset, edge):
    """One waveform sample at cycle count ``cycles`` (phase included) and frequency ``freq``.

    ``freq`` (Hz) is the local rate d(cycles)/dt; the jumps' ramps are in seconds, so a
    jump that falls on a frequency change of a sequence stays smooth.
    Returns value, first and second time derivative.
    """
    if kind == 0:  # sine
        w = _TWO_PI * freq
        th = _TWO_PI * cycles
        sn = math.sin(th)
        cs = math.cos(th)
        return offset + amp * sn, amp * w * cs, -amp * w * w * sn
    if kind == 1:  # square: jumps at half-cycles q = 2 u integer; even → up, odd → down
        q = 2.0 * cycles
        n = math.floor(q + 0.5)                 # nearest jump
        dt = (q - n) / (2.0 * freq)             # time since it, s (negative: before)
        after = amp if (n - 2.0 * math.floor(n / 2.0)) == 0.0 else -amp
        h, dh, ddh = _step(dt, edge)
        # level goes from -after to +after through the jump
        return offset + after * (2.0 * h - 1.0), 2.0 * after * dh, 2.0 * after * ddh
    # sawtooth: v = u + 1/2 has its drops at integers
    v = cycles + 0.5
    n = math.floor(v + 0.5)
    dt = (v - n) / freq
    h, dh, ddh = _step(dt, edge)
    # before the drop the ramp is A(2(v - n) + 1); the drop removes 2A
    value = offset + amp * (2.0 * (v - n) + 1.0) - 2.0 * amp * h
    return value, 2.0 * amp * freq - 2.0 * amp * dh, -2.0 * amp * ddh


@allocating
def _periodic_fill(kind, t, amp, offset, freq, phase, edge, val, d1, d2):
    """Fill ``val``, ``d1``, ``d2`` with a fixed-frequency waveform at times ``t``."""
    c0 = phase / _TWO_PI
    for i in range(t.shape[0]):
        val[i], d1[i], d2[i] = _wave(kind, freq * t[i] + c0, freq, amp, offset, edge)


@allocating
def _sequence_fill(kind, t, amp, offset, phase, edge, seg_start, seg_cycles, seg_freq, val, d1, d2):
    """Fill a phase-continuous frequency sequence.

    Segment ``j`` covers ``[seg_start[j], seg_start[j+1])`` at ``seg_freq[j]`` and begins
    with ``seg_cycles[j]`` accumulated cycles; times before the first segment use the
    first one, times after the last continue the last one.
    """
    n_seg = seg_start.shape[0]
    c0 = phase / _TWO_PI
    for i in range(t.shape[0]):
        ti = t[i]
        j = np.searchsorted(seg_start, ti, side="right") - 1
        if j < 0:
            j = 0
        elif j >= n_seg:
            j = n_seg - 1
        f = seg_freq[j]
        cyc = seg_cycles[j] + f * (ti - seg_start[j]) + c0
        val[i], d1[i], d2[i] = _wave(kind, cyc, f, amp, offset, edge)


# --------------------------------------------------------------------------- public API


def _as_times(t: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ParameterError(f"t: expected a 1-D array of times in s, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError("t: times must be finite numbers (s)")
    return arr


def _fill_periodic(kind: int, t: np.ndarray, amp: float, offset: float, freq: float, phase: float,
                   edge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tt = _as_times(t)
    val, d1, d2 = np.empty_like(tt), np.empty_like(tt), np.empty_like(tt)
    _periodic_fill(kind, tt, amp, offset, freq, phase, edge, val, d1, d2)
    return val, d1, d2


def _choice(cls: str, name: str, enum: type[Enum], value: object) -> Enum:
    """``value`` as a member of ``enum``, or a ParameterError naming the field and the allowed values."""
    try:
        return enum(value)
    except (ValueError, TypeError):
        allowed = ", ".join(repr(m.value) for m in enum)
        raise ParameterError(f"{cls}.{name} = {value!r}: allowed values are {allowed}") from None


def _samples(cls: str, name: str, values: object) -> np.ndarray:
    """A flat float64 copy of a list or array of numbers; a ParameterError names the first entry that is not one."""
    if isinstance(values, np.ndarray):
        if values.dtype.kind not in "iuf":
            raise ParameterError(f"{cls}.{name}: expected numbers, got an array of {values.dtype}")
        return np.array(values, dtype=np.float64).ravel()
    if not isinstance(values, (list, tuple)):
        raise ParameterError(f"{cls}.{name} = {values!r}: expected a list of numbers")
    return np.array([check_number(f"{cls}.{name}[{i}]", v, -math.inf, math.inf) for i, v in enumerate(values)],
                    dtype=np.float64)


def _check_edge(obj: object, edge: float, freq: float, limit: float, what: str) -> None:
    # a ramp as long as the plateau (square) or the period (sawtooth) is no longer a jump
    if edge * freq >= limit:
        raise ParameterError(
            f"{type(obj).__name__}.edge_time = {edge!r} s: must be shorter than {what} "
            f"({limit / freq:g} s at {freq:g} Hz)"
        )


@dataclass(frozen=True)
class ConstantRef:
    """A constant reference (value in m or N); derivatives 0."""

    kind: ClassVar[str] = "constant"
    value: float = spec(0.0, "m or N", doc="the constant value")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def peak_to_peak(self) -> float:
        """Peak-to-peak swing (0), same unit as the value."""
        return 0.0

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at times ``t`` (s)."""
        tt = _as_times(t)
        return np.full_like(tt, self.value), np.zeros_like(tt), np.zeros_like(tt)


@dataclass(frozen=True)
class SineRef:
    """``offset + amplitude·sin(2π·frequency·t + phase)``.

    The paper's position reference (Fig. 10–13) is 3.8 cm peak-to-peak about mid-stroke:
    ``SineRef(amplitude=0.019, offset=0.0254, frequency=1.0)``.
    """

    kind: ClassVar[str] = "sine"
    amplitude: float = spec(0.019, "m or N", 0.0, 1e6, "half the peak-to-peak swing")
    offset: float = spec(0.0254, "m or N", -1e6, 1e6, "mean value")
    frequency: float = spec(1.0, "Hz", 0.0, 500.0, "frequency", lo_open=True)
    phase: float = spec(0.0, "rad", -100.0, 100.0, "phase at t = 0")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def peak_to_peak(self) -> float:
        """Peak-to-peak swing, same unit as the value."""
        return 2.0 * self.amplitude

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at times ``t`` (s); analytic."""
        return _fill_periodic(_W.SINE, t, self.amplitude, self.offset, self.frequency, self.phase, 0.0)


@dataclass(frozen=True)
class SquareRef:
    """``offset + amplitude·sign(sin(2π·frequency·t + phase))``, optionally with ramped edges.

    ``edge_time = 0``: ideal jumps, derivatives 0 everywhere (module docstring).
    ``edge_time > 0``: each jump is a quintic smooth step lasting ``edge_time`` seconds
    centred on the ideal jump time, with exact derivatives.
    """

    kind: ClassVar[str] = "square"
    amplitude: float = spec(0.019, "m or N", 0.0, 1e6, "half the peak-to-peak swing")
    offset: float = spec(0.0254, "m or N", -1e6, 1e6, "mean value")
    frequency: float = spec(1.0, "Hz", 0.0, 500.0, "frequency", lo_open=True)
    phase: float = spec(0.0, "rad", -100.0, 100.0, "phase at t = 0")
    edge_time: float = spec(0.0, "s", 0.0, 10.0, "duration of each smoothed jump (0 = ideal jump)")

    def __post_init__(self) -> None:
        validate(self)
        _check_edge(self, self.edge_time, self.frequency, 0.5, "half a period")

    @property
    def peak_to_peak(self) -> float:
        """Peak-to-peak swing, same unit as the value."""
        return 2.0 * self.amplitude

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at times ``t`` (s)."""
        return _fill_periodic(_W.SQUARE, t, self.amplitude, self.offset, self.frequency, self.phase,
                              self.edge_time)


@dataclass(frozen=True)
class SawtoothRef:
    """Rising sawtooth through ``offset`` at whole cycles, dropping at half cycles.

    Slope ``2·amplitude·frequency`` between drops. ``edge_time`` as for
    :class:`SquareRef` (ramped drops, exact derivatives).
    """

    kind: ClassVar[str] = "sawtooth"
    amplitude: float = spec(0.019, "m or N", 0.0, 1e6, "half the peak-to-peak swing")
    offset: float = spec(0.0254, "m or N", -1e6, 1e6, "mean value")
    frequency: float = spec(1.0, "Hz", 0.0, 500.0, "frequency", lo_open=True)
    phase: float = spec(0.0, "rad", -100.0, 100.0, "phase at t = 0")
    edge_time: float = spec(0.0, "s", 0.0, 10.0, "duration of each smoothed drop (0 = ideal jump)")

    def __post_init__(self) -> None:
        validate(self)
        _check_edge(self, self.edge_time, self.frequency, 1.0, "one period")

    @property
    def peak_to_peak(self) -> float:
        """Peak-to-peak swing, same unit as the value."""
        return 2.0 * self.amplitude

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at times ``t`` (s)."""
        return _fill_periodic(_W.SAWTOOTH, t, self.amplitude, self.offset, self.frequency, self.phase,
                              self.edge_time)


@dataclass(frozen=True)
class Segment:
    """One constant-frequency segment of a :class:`SequenceRef`."""

    index: int        #: position in the sequence, from 0
    start: float      #: start time, s
    end: float        #: end time, s
    frequency: float  #: frequency, Hz

    @property
    def duration(self) -> float:
        """Length, s."""
        return self.end - self.start

    @property
    def periods(self) -> float:
        """Number of periods in the segment."""
        return self.duration * self.frequency


@dataclass(frozen=True)
class SequenceRef:
    """A periodic waveform whose frequency steps through ``frequencies``, phase-continuous.

    The paper's deadband-learning reference (Fig. 4) is a sine stepping
    1 → 2 → 3 → 4 → 5 → 1 Hz. Each segment lasts ``lengths[j]`` periods or seconds
    (``unit``); one number applies to every segment. The phase is continuous at each
    boundary (cycles accumulate), so with whole periods every segment starts at the
    phase ``phase``. Times after the last segment continue it; times before 0 extend
    the first.
    """

    kind: ClassVar[str] = "sequence"
    waveform: Waveform = Waveform.SINE
    frequencies: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0, 1.0)
    lengths: tuple[float, ...] = (10.0,)
    unit: SegmentUnit = SegmentUnit.PERIODS
    amplitude: float = spec(67.5, "m or N", 0.0, 1e6, "half the peak-to-peak swing")
    offset: float = spec(245.0, "m or N", -1e6, 1e6, "mean value")
    phase: float = spec(0.0, "rad", -100.0, 100.0, "phase at t = 0")
    edge_time: float = spec(0.0, "s", 0.0, 10.0, "duration of each smoothed jump (square, sawtooth)")

    def __post_init__(self) -> None:
        validate(self)
        cls = type(self).__name__
        object.__setattr__(self, "waveform", _choice(cls, "waveform", Waveform, self.waveform))
        object.__setattr__(self, "unit", _choice(cls, "unit", SegmentUnit, self.unit))
        freqs = tuple(self.frequencies)
        lengths = tuple(self.lengths)
        if not freqs:
            raise ParameterError(f"{cls}.frequencies: needs at least one frequency (Hz)")
        freqs = tuple(check_number(f"{cls}.frequencies[{i}]", f, 0.0, 500.0, "Hz", lo_open=True)
                      for i, f in enumerate(freqs))
        if len(lengths) not in (1, len(freqs)):
            raise ParameterError(
                f"{cls}.lengths: {len(lengths)} values for {len(freqs)} frequencies; give one or {len(freqs)}"
            )
        lengths = tuple(check_number(f"{cls}.lengths[{i}]", n, 0.0, math.inf, self.unit.value, lo_open=True)
                        for i, n in enumerate(lengths))
        object.__setattr__(self, "frequencies", freqs)
        object.__setattr__(self, "lengths", lengths)
        if self.waveform is Waveform.SQUARE:
            _check_edge(self, self.edge_time, max(freqs), 0.5, "half the shortest period")
        elif self.waveform is Waveform.SAWTOOTH:
            _check_edge(self, self.edge_time, max(freqs), 1.0, "the shortest period")

    def _tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Segment start times, end times, cycles at each start, frequencies (float64 arrays)."""
        freqs = np.array(self.frequencies)
        lengths = np.broadcast_to(np.array(self.lengths), freqs.shape)
        durations = lengths / freqs if self.unit is SegmentUnit.PERIODS else lengths.astype(np.float64)
        ends = np.cumsum(durations)
        starts = np.concatenate(([0.0], ends[:-1]))  # exactly the previous end
        cycles = np.concatenate(([0.0], np.cumsum(durations * freqs)[:-1]))
        return starts, ends, cycles, freqs

    def segments(self) -> tuple[Segment, ...]:
        """Start and end time (s) and frequency (Hz) of each segment."""
        starts, ends, _, freqs = self._tables()
        return tuple(Segment(i, float(a), float(b), float(f)) for i, (a, b, f) in enumerate(zip(starts, ends, freqs)))

    @property
    def duration(self) -> float:
        """Total length of all segments, s."""
        return float(self._tables()[1][-1])

    @property
    def peak_to_peak(self) -> float:
        """Peak-to-peak swing, same unit as the value."""
        return 2.0 * self.amplitude

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at times ``t`` (s).

        At a boundary the derivatives are those of the segment that starts there (the
        first derivative of a sine jumps with the frequency; the value does not).
        """
        tt = _as_times(t)
        starts, _, cycles, freqs = self._tables()
        val, d1, d2 = np.empty_like(tt), np.empty_like(tt), np.empty_like(tt)
        _sequence_fill(_WAVE_CODE[self.waveform], tt, self.amplitude, self.offset, self.phase, self.edge_time,
                       starts, cycles, freqs, val, d1, d2)
        return val, d1, d2


@dataclass(frozen=True, eq=False)
class ArrayRef:
    """A user-supplied reference: samples ``(time, value)`` through a cubic spline.

    ``cutoff = 0``: an interpolating cubic spline with natural end conditions (passes
    through every sample). ``cutoff > 0``: a penalised smoothing spline
    (:func:`scipy.interpolate.make_smoothing_spline`) whose penalty
    ``λ = 1 / (Δt·(2π·cutoff)⁴)`` (``Δt`` the mean sample spacing) makes it act like
    a low-pass filter with half-amplitude frequency ``cutoff`` on evenly spaced data:
    the spline minimises ``Σ(y_i − s(t_i))² + λ∫s''²``, which for dense samples is
    ``(1/Δt)∫(y − s)² + λ∫s''²``, whose frequency response is
    ``1 / (1 + λ·Δt·(2πf)⁴)``. Use it for measured or noisy trajectories, whose
    derivatives would otherwise amplify the noise.

    Derivatives are those of the spline (continuous first and second derivative).
    Outside ``[time[0], time[-1]]`` the end value is held and the derivatives are 0.
    The arrays are stored read-only; equality is identity (arrays are not hashable).
    """

    kind: ClassVar[str] = "array"
    time: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 1.0, 2.0, 3.0]))
    value: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(4))
    cutoff: float = spec(0.0, "Hz", 0.0, 1e4, "smoothing cutoff; 0 = interpolate exactly")

    def __post_init__(self) -> None:
        validate(self)
        cls = type(self).__name__
        t = _samples(cls, "time", self.time)
        y = _samples(cls, "value", self.value)
        if t.shape != y.shape:
            raise ParameterError(f"{cls}.value: {y.size} samples for {t.size} times; they must match")
        if t.size < 4:
            raise ParameterError(f"{cls}.time: needs at least 4 samples, got {t.size}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
            raise ParameterError(f"{cls}.time/value: samples must be finite numbers")
        close = np.diff(t) < ARRAY_SPACING_MIN  # closer samples make the spline's equations singular
        if np.any(close):
            i = int(np.argmax(close))
            rule = ("times must be strictly increasing" if t[i + 1] <= t[i] else
                    f"at least {ARRAY_SPACING_MIN:g} s after time[{i}] = {float(t[i]):g} s")
            raise ParameterError(f"{cls}.time[{i + 1}] = {float(t[i + 1]):g} s: {rule}")
        if np.any(np.abs(t) > ARRAY_TIME_MAX):
            i = int(np.argmax(np.abs(t) > ARRAY_TIME_MAX))
            raise ParameterError(f"{cls}.time[{i}] = {float(t[i]):g} s: must lie in [{-ARRAY_TIME_MAX:g}, "
                                 f"{ARRAY_TIME_MAX:g}] s")
        if self.cutoff > 0.0 and t.size < 5:  # scipy's smoothing spline needs five
            raise ParameterError(f"{cls}.time: a smoothing cutoff > 0 needs at least 5 samples, got {t.size} "
                                 "(or cutoff = 0: interpolate 4)")
        t.setflags(write=False)
        y.setflags(write=False)
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "value", y)
        try:
            spline = self._make_spline()
        except (ValueError, np.linalg.LinAlgError) as exc:  # what scipy still refuses: one line, naming the array
            raise ParameterError(f"{cls}.time/value: no spline through these samples ({exc})") from None
        object.__setattr__(self, "_spline", spline)

    def _make_spline(self):  # scipy objects: built once, evaluated in compiled scipy code
        from scipy.interpolate import make_interp_spline, make_smoothing_spline

        if self.cutoff == 0.0:
            spl = make_interp_spline(self.time, self.value, k=3, bc_type="natural")
        else:
            dt = (self.time[-1] - self.time[0]) / (self.time.size - 1)
            lam = 1.0 / (dt * (_TWO_PI * self.cutoff) ** 4)
            spl = make_smoothing_spline(self.time, self.value, lam=lam)
        return spl, spl.derivative(1), spl.derivative(2)

    @property
    def peak_to_peak(self) -> float:
        """Peak-to-peak swing of the samples, same unit as the value."""
        return float(np.ptp(self.value))

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at times ``t`` (s)."""
        tt = _as_times(t)
        spl, d1s, d2s = self._spline  # type: ignore[attr-defined]
        inside = (tt >= self.time[0]) & (tt <= self.time[-1])
        tc = np.clip(tt, self.time[0], self.time[-1])
        val = spl(tc)
        d1 = np.where(inside, d1s(tc), 0.0)
        d2 = np.where(inside, d2s(tc), 0.0)
        return val, d1, d2


Reference = Union[ConstantRef, SineRef, SquareRef, SawtoothRef, SequenceRef, ArrayRef]
