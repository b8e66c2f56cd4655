"""Metrics on synthetic signals with known answers, and their argument errors."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pneuservo.params import ParameterError
from pneuservo.sim.references import SequenceRef
from pneuservo.sim.signal_metrics import (
    amplitude_phase,
    deadband_comparison,
    last_periods,
    moving_rms,
    per_period_rms,
    recovery_time,
    segment_metrics,
    tracking_error,
)

DT = 1e-3


def _t(duration):
    return np.arange(0.0, duration, DT)


def test_tracking_error_of_a_known_sine_error():
    t = _t(4.0)
    ref = 0.019 * np.sin(2 * math.pi * t) + 0.0254
    y = ref + 0.002 * np.sin(2 * math.pi * 3 * t)  # error amplitude 2 mm
    m = tracking_error(t, y, ref, start=1.0)
    assert m.rms == pytest.approx(0.002 / math.sqrt(2), rel=1e-3)
    assert m.max_abs == pytest.approx(0.002, rel=1e-4)
    assert m.peak_to_peak == pytest.approx(0.038, rel=1e-4)
    assert m.rms_norm == pytest.approx(0.002 / math.sqrt(2) / 0.038, rel=1e-3)
    assert m.max_norm == pytest.approx(0.002 / 0.038, rel=1e-3)
    assert m.n_samples == 3000 and m.start == 1.0
    assert m.units()["rms"] == "m" and m.units()["rms_norm"] == "-"
    assert set(m.to_dict()) >= {"rms", "max_abs", "rms_norm", "max_norm"}
    # the window matters: only the error inside it counts
    y2 = y.copy()
    y2[t < 1.0] += 1.0
    assert tracking_error(t, y2, ref, start=1.0).rms == pytest.approx(m.rms)
    assert tracking_error(t, y2, ref, start=0.5, end=1.5).max_abs > 0.9


def test_constant_reference_normalisation_is_nan():
    t = _t(1.0)
    m = tracking_error(t, np.full_like(t, 1.0), np.zeros_like(t), start=0.0, unit="N")
    assert m.rms == 1.0 and math.isnan(m.rms_norm) and m.units()["rms"] == "N"


@pytest.mark.parametrize("delay, gain", [(0.02, 1.0), (0.05, 0.7), (0.0, 1.3), (-0.01, 1.0)])
def test_delayed_sine_gives_known_phase_lag(delay, gain):
    f = 2.0
    t = _t(5.0)
    ref = 0.5 + np.sin(2 * math.pi * f * t + 0.3)
    y = 0.2 + gain * np.sin(2 * math.pi * f * (t - delay) + 0.3)
    m = amplitude_phase(t, y, ref, f, start=1.0)
    assert m.phase_lag == pytest.approx(360 * f * delay, abs=1e-6)
    assert m.amplitude_ratio == pytest.approx(gain, rel=1e-9)
    assert m.n_periods == 8 and m.end == pytest.approx(5.0)


def test_phase_ignores_harmonics_over_whole_periods_and_wraps():
    f = 1.0
    t = _t(3.37)  # not a whole number of periods: the fit uses 3 periods from start
    ref = np.sin(2 * math.pi * f * t)
    y = 0.8 * np.sin(2 * math.pi * f * t - math.radians(200)) + 0.3 * np.sin(2 * math.pi * 3 * f * t)
    m = amplitude_phase(t, y, ref, f, start=0.0)
    assert m.n_periods == 3
    assert m.amplitude_ratio == pytest.approx(0.8, rel=1e-9)
    assert m.phase_lag == pytest.approx(-160.0, abs=1e-6)  # 200° lag wraps to −160°


def test_moving_rms_definition():
    t = _t(2.0)
    e = np.where(t >= 1.0, 2.0, 0.0)
    r = moving_rms(t, e, period=0.5)
    assert np.isnan(r[:499]).all() and r[499] == 0.0
    i = np.searchsorted(t, 1.25 - 1e-9)  # window (0.75, 1.25] is half 0, half 2
    assert r[i] == pytest.approx(math.sqrt(2.0), rel=1e-2)
    assert r[-1] == pytest.approx(2.0)


def test_recovery_time_of_an_exponential_decay():
    # e = c before t_d and c·(1 + K exp(−(t − t_d)/τ)) after; the moving RMS over T is
    # known in closed form, so the crossing of factor·c can be solved independently.
    c, K, tau, T, td, factor = 1e-3, 8.0, 0.4, 1.0, 3.0, 1.5
    t = _t(12.0)
    e = np.where(t < td, c, c * (1 + K * np.exp(-(t - td) / tau)))

    def rms_exact(tt):  # window (tt − T, tt], tt ≥ td + T
        a, b = tt - T - td, tt - td
        integ = T + 2 * K * tau * (math.exp(-a / tau) - math.exp(-b / tau)) + \
            K * K * tau / 2 * (math.exp(-2 * a / tau) - math.exp(-2 * b / tau))
        return c * math.sqrt(integ / T)

    t_r = brentq(lambda tt: rms_exact(tt) - factor * c, td + T, 11.0)
    m = recovery_time(t, e, t_disturbance=td, period=T, factor=factor)
    assert m.recovered
    assert m.baseline_rms == pytest.approx(c)
    assert m.threshold == pytest.approx(factor * c)
    assert m.recovery_time == pytest.approx(t_r - td, abs=3 * DT)
    assert m.periods_to_recover == pytest.approx((t_r - td) / T, abs=3 * DT)
    assert m.peak_rms > 2 * c


def test_recovery_never_and_immediately():
    t = _t(10.0)
    e = np.where(t < 4.0, 1.0, 5.0)
    m = recovery_time(t, e, t_disturbance=4.0, period=1.0)
    assert not m.recovered and m.recovery_time == math.inf
    m = recovery_time(t, np.ones_like(t), t_disturbance=4.0, period=1.0)
    assert m.recovered and m.recovery_time == 0.0
    # a transient that returns: the *last* exceedance counts, not the first dip
    e = np.ones_like(t)
    e[(t >= 4.0) & (t < 4.3)] = 4.0
    e[(t >= 6.0) & (t < 6.1)] = 4.0
    m = recovery_time(t, e, t_disturbance=4.0, period=1.0, factor=1.5)
    assert 6.1 < 4.0 + m.recovery_time < 7.2


def test_recovery_floor_allows_perfect_baseline():
    t = _t(6.0)
    e = np.where((t > 3.0) & (t < 3.2), 1e-3, 0.0)
    assert not recovery_time(t, e, 3.0, 1.0).recovered or recovery_time(t, e, 3.0, 1.0).recovery_time > 1.0
    m = recovery_time(t, e, 3.0, 1.0, floor=1e-5)
    assert m.recovered and m.recovery_time == pytest.approx(1.2, abs=2 * DT)


def test_segment_and_period_rms_follow_the_sequence():
    ref = SequenceRef(frequencies=(1.0, 2.0, 4.0), lengths=(2.0,), amplitude=10.0, offset=0.0)
    segs = ref.segments()
    t = _t(ref.duration)
    yr = ref.sample(t)[0]
    err_level = np.array([3.0, 2.0, 1.0])
    seg_of_t = np.searchsorted([s.end for s in segs], t, side="right").clip(0, 2)
    y = yr + err_level[seg_of_t] * np.sign(np.sin(2 * math.pi * 7 * t + 0.1))
    out = segment_metrics(t, y, yr, segs, settle_periods=0.5)
    assert [m.index for m in out] == [0, 1, 2]
    np.testing.assert_allclose([m.rms for m in out], err_level, rtol=1e-9)
    assert out[1].start == pytest.approx(segs[1].start + 0.25)
    np.testing.assert_allclose([m.rms_norm for m in out], err_level / 20.0, rtol=1e-3)
    mids, rms, idx = per_period_rms(t, y - yr, segs)
    np.testing.assert_array_equal(np.bincount(idx), [2, 2, 2])
    np.testing.assert_allclose(rms, np.repeat(err_level, 2), rtol=1e-9)
    assert mids[0] == pytest.approx(0.5) and mids[-1] == pytest.approx(segs[2].start + 0.375)


def test_deadband_comparison():
    d = deadband_comparison(0.40, 0.30, true_n=0.50, true_p=0.36)
    assert d.abs_error_n == pytest.approx(-0.10) and d.abs_error_p == pytest.approx(-0.06)
    assert d.rel_error_n == pytest.approx(-0.2) and d.rel_error_p == pytest.approx(-1 / 6)
    assert d.units()["abs_error_n"] == "V"
    with pytest.raises(ParameterError, match="true_p = 0.0"):
        deadband_comparison(0.4, 0.3, 0.5, 0.0)


def test_last_periods_window():
    assert last_periods(10.0, 2.0, 3) == (8.5, math.inf)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda t, y: tracking_error(t, y, y, start=-1.0), r"start = -1\.0 s: allowed range is \[0, 1\.999\)"),
        (lambda t, y: tracking_error(t, y, y, start=1.0, end=0.5), r"end = 0\.5 s: allowed range is \(1, 2\]"),
        (lambda t, y: tracking_error(t, y, y, start=0.0, end=7.0), r"end = 7\.0 s"),
        (lambda t, y: tracking_error(t, y, y, start=1.0, end=1.0005), "holds 1 samples"),
        (lambda t, y: tracking_error(t, y[:-1], y, start=0.0), "y: shape"),
        (lambda t, y: tracking_error(t[::-1], y, y, start=0.0), "strictly increasing"),
        (lambda t, y: amplitude_phase(t, y, y, 1.0, start=1.5), "shorter than one period"),
        (lambda t, y: amplitude_phase(t, y, y, 0.0, start=0.0), "frequency = 0.0"),
        (lambda t, y: amplitude_phase(t, y, np.zeros_like(y), 1.0, start=0.0), "y_ref: no component"),
        (lambda t, y: recovery_time(t, y, 0.5, 1.0), r"t_disturbance = 0\.5 s: allowed range is \[2"),
        (lambda t, y: recovery_time(t, y, 1.5, 0.5, factor=0.5), r"factor = 0\.5: allowed range is \[1"),
        (lambda t, y: moving_rms(t, y, 5.0), r"period = 5\.0 s: allowed range"),
        (lambda t, y: moving_rms(np.sort(np.random.default_rng(0).uniform(0, 2, 2000)), y, 0.5), "uniformly"),
    ],
)
def test_bad_arguments_name_the_argument_and_range(call, match):
    t = _t(2.0)
    y = np.sin(2 * math.pi * t)
    with pytest.raises(ParameterError, match=match):
        call(t, y)
