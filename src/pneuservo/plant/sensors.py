"""Sensors and converters: potentiometer, pressure sensors, anti-alias filter, ADC, DAC.

Signal chain per channel (paper §3): physical value → sensor (the potentiometer with an
optional linearity error) → anti-alias low-pass (284 Hz Butterworth, run at the plant
substep rate) → + additive noise sample → 12-bit ADC over the sensor range (saturating)
→ back to SI. The DAC quantises the two valve commands to 12 bits over 0–10 V.

Kernels: :func:`sensors_init`, :func:`sensors_update` (per plant substep),
:func:`sensors_sample` (per control sample), :func:`dac_quantise`. Noise samples come
from a :class:`numpy.random.Generator` outside the kernel (:func:`draw_sensor_noise`),
so a seed reproduces a run exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .._jit import inline_ir, kernel
from ..dsp import biquad_step, butter2_lowpass
from ..layouts import Meas, RigState
from ..params import ParameterError, spec, validate

__all__ = [
    "SensorParams",
    "SensorParam",
    "SensorState",
    "N_SENSOR_PARAM",
    "N_SENSOR_STATE",
    "sensors_init",
    "sensors_update",
    "sensors_sample",
    "dac_quantise",
    "draw_sensor_noise",
    "check_noise_table",
    "new_sensor_state",
]

#: Plant substep the filter is designed for unless told otherwise, s (1 ms / 10).
DEFAULT_SUBSTEP = 1.0e-4


class SensorParam(IntEnum):
    """Packed sensor parameter indices."""

    X_RANGE = 0      #: potentiometer / position ADC full scale, m
    LIN_ERR = 1      #: potentiometer linearity error amplitude, m
    P_MIN = 2        #: pressure ADC range low end, Pa abs
    P_MAX = 3        #: pressure ADC range high end, Pa abs
    ADC_MAX = 4      #: largest ADC code, 2**bits − 1
    DAC_MAX = 5      #: largest DAC code, 2**bits − 1
    DAC_RANGE = 6    #: DAC full scale, V
    B0 = 7           #: anti-alias biquad numerator b0 (discrete, designed at H)
    B1 = 8
    B2 = 9
    A1 = 10          #: anti-alias biquad denominator a1 (a0 = 1)
    A2 = 11
    H = 12           #: substep the filter was designed for, s


N_SENSOR_PARAM = len(SensorParam)


class SensorState(IntEnum):
    """Sensor state indices (filter memories, latest filtered values, time, diagnostics)."""

    X_W1 = 0    #: position filter memory 1 (transposed direct form II)
    X_W2 = 1
    P1_W1 = 2
    P1_W2 = 3
    P2_W1 = 4
    P2_W2 = 5
    X_Y = 6     #: latest filtered position, m
    P1_Y = 7    #: latest filtered p1, Pa
    P2_Y = 8    #: latest filtered p2, Pa
    T = 9       #: time of the latest filtered values, s
    SAT_X = 10  #: number of saturated position samples
    SAT_P = 11  #: number of saturated pressure samples (both channels)


N_SENSOR_STATE = len(SensorState)


@dataclass(frozen=True)
class SensorParams:
    """Position and pressure sensors, anti-alias filter, ADC and DAC (paper §3).

    Notes
    -----
    * Potentiometer: Bimba LMP, linearity ±1 % of stroke. The error is modelled as a
      bow ``e(x) = ε·R·sin(π x / R)`` (zero at both calibrated ends, peak ε·R at
      mid-stroke). Off by default (ε = 0) so that simulated tracking errors are not
      mixed with a static calibration error; set 0.01 for the datasheet bound.
    * Pressure: Honeywell ASCX100AN, 0–690 kPa absolute; the ADC spans the sensor range.
    * Anti-alias: "passive RC, 284 Hz Butterworth" (paper); modelled as a 2nd-order
      Butterworth (order a parameter, 0 = none), discretised by the bilinear transform
      with pre-warping at the plant substep rate.
    * ADC / DAC: Measurement Computing DAS1200, 12-bit; DAC 0–10 V.
    * Noise standard deviations are assumptions (about half an ADC step).
    """

    position_range: float = spec(0.0508, "m", 0.0, 5.0, "potentiometer full scale (= stroke); ADC span", lo_open=True)
    pot_linearity_error: float = spec(0.0, "-", 0.0, 0.05, "potentiometer bow amplitude, fraction of full scale (datasheet ±0.01)")
    pressure_min: float = spec(0.0, "Pa", 0.0, 1.0e6, "pressure sensor / ADC range low end (absolute)")
    pressure_max: float = spec(690.0e3, "Pa", 0.0, 1.0e7, "pressure sensor / ADC range high end (absolute)", lo_open=True)
    adc_bits: int = spec(12, "bit", 1, 24, "ADC resolution")
    dac_bits: int = spec(12, "bit", 1, 24, "DAC resolution")
    dac_range: float = spec(10.0, "V", 0.0, 100.0, "DAC full scale (valve command 0–10 V)", lo_open=True)
    filter_cutoff: float = spec(284.0, "Hz", 0.0, 1.0e5, "anti-alias low-pass cut-off", lo_open=True)
    filter_order: int = spec(2, "-", 0, 2, "anti-alias Butterworth order (0 = no filter)")
    noise_position: float = spec(6.0e-6, "m", 0.0, 1.0, "standard deviation of additive position noise")
    noise_pressure: float = spec(100.0, "Pa", 0.0, 1.0e5, "standard deviation of additive pressure noise")

    def __post_init__(self) -> None:
        validate(self)
        if self.pressure_max <= self.pressure_min:
            raise ParameterError(
                f"SensorParams.pressure_max = {self.pressure_max!r} Pa: must be above pressure_min = {self.pressure_min!r} Pa"
            )

    @property
    def position_lsb(self) -> float:
        """Position ADC step, m."""
        return self.position_range / (2**self.adc_bits - 1)

    @property
    def pressure_lsb(self) -> float:
        """Pressure ADC step, Pa."""
        return (self.pressure_max - self.pressure_min) / (2**self.adc_bits - 1)

    def filter_sos(self, substep: float = DEFAULT_SUBSTEP) -> np.ndarray:
        """Anti-alias filter as one second-order section ``[b0, b1, b2, 1, a1, a2]``.

        The coefficients of :func:`scipy.signal.butter` (bilinear transform, pre-warped at
        the cut-off) for the sample rate 1/``substep``: the 2nd order by
        :func:`pneuservo.dsp.butter2_lowpass` (no SciPy import), the 1st by SciPy; an
        order-0 filter is the identity.
        """
        if self.filter_order == 0:
            return np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
        fs = 1.0 / substep
        if self.filter_cutoff >= fs / 2:
            raise ParameterError(
                f"SensorParams.filter_cutoff = {self.filter_cutoff!r} Hz: must be below the plant Nyquist "
                f"frequency {fs / 2:g} Hz"
            )
        if self.filter_order == 2:
            b0, b1, b2, a1, a2 = butter2_lowpass(self.filter_cutoff, fs)
            return np.array([b0, b1, b2, 1.0, a1, a2])
        from scipy import signal  # first order only (importing scipy.signal costs ~0.6 s)

        sos = signal.butter(self.filter_order, self.filter_cutoff, btype="low", fs=fs, output="sos")
        return np.asarray(sos[0], dtype=np.float64)

    def pack(self, substep: float = DEFAULT_SUBSTEP) -> np.ndarray:
        """Sensor parameters as float64[N_SENSOR_PARAM] (layout :class:`SP`).

        Parameters
        ----------
        substep : float
            Plant substep h, s, at which :func:`sensors_update` will run; the discrete
            filter is only valid for that step (the kernel checks).
        """
        out = np.zeros(N_SENSOR_PARAM)
        out[SensorParam.X_RANGE] = self.position_range
        out[SensorParam.LIN_ERR] = self.pot_linearity_error * self.position_range
        out[SensorParam.P_MIN] = self.pressure_min
        out[SensorParam.P_MAX] = self.pressure_max
        out[SensorParam.ADC_MAX] = 2.0**self.adc_bits - 1.0
        out[SensorParam.DAC_MAX] = 2.0**self.dac_bits - 1.0
        out[SensorParam.DAC_RANGE] = self.dac_range
        sos = self.filter_sos(substep)
        out[SensorParam.B0], out[SensorParam.B1], out[SensorParam.B2] = sos[0], sos[1], sos[2]
        out[SensorParam.A1], out[SensorParam.A2] = sos[4], sos[5]
        out[SensorParam.H] = substep
        return out

    def noise_std(self) -> np.ndarray:
        """Noise standard deviations ``[position m, p1 Pa, p2 Pa]``."""
        return np.array([self.noise_position, self.noise_pressure, self.noise_pressure])


def new_sensor_state() -> np.ndarray:
    """Zeroed sensor state float64[N_SENSOR_STATE]; initialise with :func:`sensors_init`."""
    return np.zeros(N_SENSOR_STATE)


def check_noise_table(out: np.ndarray, n_samples: int) -> None:
    """Raise ValueError unless ``out`` can hold the noise of ``n_samples`` control samples: a
    C-contiguous float64 array of shape ``(n_samples, 3)``."""
    if out.shape != (n_samples, 3) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"draw_sensor_noise: out must be a C-contiguous float64 array of shape ({n_samples}, 3)")


def draw_sensor_noise(rng: np.random.Generator, sensors: SensorParams, n_samples: int,
                      out: np.ndarray | None = None) -> np.ndarray:
    """Gaussian noise samples for ``n_samples`` control samples, float64[n, 3] (m, Pa, Pa).

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness (``numpy.random.default_rng(seed)``).
    sensors : SensorParams
        Supplies the standard deviations.
    n_samples : int
        Number of control samples.
    out : ndarray, optional
        A C-contiguous float64 array of shape ``(n_samples, 3)`` to fill (a batch's block
        memory) instead of a new one; the same numbers either way.
    """
    if out is None:
        noise = rng.standard_normal((n_samples, 3))
    else:
        check_noise_table(out, n_samples)
        noise = rng.standard_normal(out=out)
    noise *= sensors.noise_std()  # in place: one 24 B-per-sample array, not two
    return noise


# --------------------------------------------------------------------------- kernels
# plain ints: the rig state may arrive as a tuple (the RK4 step keeps it in one), and
# Numba indexes tuples with ints only
_X, _P1, _P2 = int(RigState.X), int(RigState.P1), int(RigState.P2)


@inline_ir
def _pot_reading(x, sp):
    """Potentiometer output in metres, including the linearity bow."""
    eps = sp[SensorParam.LIN_ERR]
    if eps == 0.0:
        # no bow (the default): skip a sine per substep, ~40 % of the filter cost
        return x
    r = sp[SensorParam.X_RANGE]
    return x + eps * math.sin(math.pi * x / r)


@kernel
def sensors_init(x, sp, t0, sstate):
    """Set the filters to steady state at the rig state ``x`` and time ``t0`` (s)."""
    vals = (_pot_reading(x[_X], sp), x[_P1], x[_P2])
    for k in range(3):
        u = vals[k]
        # DC gain 1: y = u, w1 = (1 − b0) u, w2 = (b2 − a2) u
        sstate[2 * k] = (1.0 - sp[SensorParam.B0]) * u
        sstate[2 * k + 1] = (sp[SensorParam.B2] - sp[SensorParam.A2]) * u
        sstate[SensorState.X_Y + k] = u
    sstate[SensorState.T] = t0
    sstate[SensorState.SAT_X] = 0.0
    sstate[SensorState.SAT_P] = 0.0


@kernel
def sensors_update(x, sp, h, sstate):
    """Advance the anti-alias filters by one plant substep ``h`` (s) with rig state ``x``."""
    if abs(h - sp[SensorParam.H]) > 1e-9 * sp[SensorParam.H]:
        raise ValueError("sensors_update: h differs from the substep the filter was designed for")
    _filters_step(x, sp, h, sstate)


@inline_ir
def _filters_next(x, sp, f):
    """The anti-alias filters one substep on, at rig state ``x``: ``f`` and the result are the
    filters' memories and outputs, ``sstate[X_W1 … P2_Y]`` as a 9-tuple (the RK4 sample keeps
    them in registers across its substeps, :func:`pneuservo.plant.rig.rig_advance_sample`)."""
    b0, b1, b2 = sp[SensorParam.B0], sp[SensorParam.B1], sp[SensorParam.B2]
    a1, a2 = sp[SensorParam.A1], sp[SensorParam.A2]
    y_x, w1_x, w2_x = biquad_step(_pot_reading(x[_X], sp), b0, b1, b2, a1, a2, f[0], f[1])
    y_1, w1_1, w2_1 = biquad_step(x[_P1], b0, b1, b2, a1, a2, f[2], f[3])
    y_2, w1_2, w2_2 = biquad_step(x[_P2], b0, b1, b2, a1, a2, f[4], f[5])
    return (w1_x, w2_x, w1_1, w2_1, w1_2, w2_2, y_x, y_1, y_2)


@inline_ir
def _filters_load(sstate):
    """``sstate[X_W1 … P2_Y]`` as the 9-tuple of :func:`_filters_next`."""
    return (sstate[0], sstate[1], sstate[2], sstate[3], sstate[4], sstate[5], sstate[6], sstate[7], sstate[8])


@inline_ir
def _filters_store(f, sstate):
    """Write the 9-tuple of :func:`_filters_next` back to ``sstate[X_W1 … P2_Y]``."""
    sstate[0], sstate[1], sstate[2], sstate[3], sstate[4], sstate[5], sstate[6], sstate[7], sstate[8] = f


assert (SensorState.X_W1, SensorState.X_W2, SensorState.P1_W1, SensorState.P1_W2, SensorState.P2_W1,
        SensorState.P2_W2, SensorState.X_Y, SensorState.P1_Y, SensorState.P2_Y) == tuple(range(9))


@inline_ir
def _filters_step(x, sp, h, sstate):
    """The filter update of :func:`sensors_update` without the step check (for inlining)."""
    _filters_store(_filters_next(x, sp, _filters_load(sstate)), sstate)
    sstate[SensorState.T] += h


@kernel
def _adc(value, lo, hi, n_max):
    """Quantise to the nearest of n_max + 1 codes over [lo, hi]; returns (value, saturated)."""
    code = np.floor((value - lo) / (hi - lo) * n_max + 0.5)
    sat = 0.0
    if code < 0.0:
        code = 0.0
        sat = 1.0
    elif code > n_max:
        code = n_max
        sat = 1.0
    return lo + code * (hi - lo) / n_max, sat


@kernel
def sensors_sample(sstate, sp, noise3, meas4):
    """Read the sensors at a control sample: filtered value + noise → 12-bit ADC → SI.

    Writes ``meas4`` (layout :class:`pneuservo.layouts.M`) and counts saturated readings
    in ``sstate[SS.SAT_X]`` / ``sstate[SS.SAT_P]``.
    """
    n_max = sp[SensorParam.ADC_MAX]
    meas4[Meas.T] = sstate[SensorState.T]
    v, s = _adc(sstate[SensorState.X_Y] + noise3[0], 0.0, sp[SensorParam.X_RANGE], n_max)
    meas4[Meas.X] = v
    sstate[SensorState.SAT_X] += s
    v, s = _adc(sstate[SensorState.P1_Y] + noise3[1], sp[SensorParam.P_MIN], sp[SensorParam.P_MAX], n_max)
    meas4[Meas.P1] = v
    sstate[SensorState.SAT_P] += s
    v, s = _adc(sstate[SensorState.P2_Y] + noise3[2], sp[SensorParam.P_MIN], sp[SensorParam.P_MAX], n_max)
    meas4[Meas.P2] = v
    sstate[SensorState.SAT_P] += s


@kernel
def dac_quantise(u, sp):
    """Valve command as the DAC outputs it: nearest 12-bit level in [0, 10] V.

    Note that 5 V (centre) is not a DAC level: it comes out as 5.0012 V.
    """
    n_max = sp[SensorParam.DAC_MAX]
    full = sp[SensorParam.DAC_RANGE]
    code = np.floor(u / full * n_max + 0.5)
    code = min(max(code, 0.0), n_max)
    return code * full / n_max
