"""Force split (docs/controller.md §12.7) and the velocity filter (paper §3)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import lfilter

from pneuservo import dsp
from pneuservo.control import force_split as fs


@settings(deadline=None, max_examples=150)
@given(fd=st.floats(-2000, 2000), dfd=st.floats(-1e5, 1e5), f0=st.floats(0, 300), eps=st.floats(0.1, 100))
def test_split_is_consistent_and_above_f0(fd, dfd, f0, eps):
    fatm = 5.0
    f1, f2, df1, df2 = fs.split(fd, dfd, fatm, f0, eps)
    assert f1 - f2 - fatm == pytest.approx(fd, abs=1e-9 * max(1.0, abs(fd)))
    assert f1 > f0 - 1e-12 and f2 > f0 - 1e-12
    assert df1 - df2 == pytest.approx(dfd, abs=1e-9 * max(1.0, abs(dfd)))


@settings(deadline=None, max_examples=150)
@given(fd=st.floats(-500, 500), eps=st.floats(1.0, 50))
def test_split_derivative_is_chain_rule(fd, eps):
    h = 1e-4
    f1p, f2p, _, _ = fs.split(fd + h, 0.0, 5.0, 110.0, eps)
    f1m, f2m, _, _ = fs.split(fd - h, 0.0, 5.0, 110.0, eps)
    _, _, df1, df2 = fs.split(fd, 1.0, 5.0, 110.0, eps)
    assert df1 == pytest.approx((f1p - f1m) / (2 * h), abs=1e-6)
    assert df2 == pytest.approx((f2p - f2m) / (2 * h), abs=1e-6)


def test_cap():
    assert fs.cap(400.0, 50.0, 340.0) == (340.0, 0.0, 1)
    assert fs.cap(300.0, 50.0, 340.0) == (300.0, 50.0, 0)


def test_biquad_matches_scipy_lfilter():
    c = dsp.butter2_lowpass(100.0, 1e3)
    rng = np.random.default_rng(0)
    x = rng.standard_normal(500)
    f = dsp.BiquadFilter(c)
    y = np.array([f(v) for v in x])
    ref = lfilter(c[:3], np.r_[1.0, c[3:]], x)
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12)


def test_velocity_estimate_of_a_ramp_settles_on_the_slope():
    c = dsp.butter2_lowpass(100.0, 1e3)
    f = dsp.BiquadFilter(c)
    dt, slope = 1e-3, 0.2
    xs = slope * dt * np.arange(200)
    v = [f((xs[k] - xs[k - 1]) / dt) for k in range(1, 200)]
    assert v[-1] == pytest.approx(slope, rel=1e-6)
    # unity DC gain and -3 dB at the cut-off
    b, a = c[:3], np.r_[1.0, c[3:]]
    assert b.sum() / a.sum() == pytest.approx(1.0)
    z = np.exp(1j * 2 * np.pi * 100.0 * dt)
    H = (b[0] + b[1] / z + b[2] / z**2) / (a[0] + a[1] / z + a[2] / z**2)
    assert abs(H) == pytest.approx(2**-0.5, rel=1e-6)


def test_cutoff_zero_is_identity_and_bad_cutoff_rejected():
    assert list(dsp.butter2_lowpass(0.0, 1e3)) == [1.0, 0, 0, 0, 0]
    with pytest.raises(ValueError):
        dsp.butter2_lowpass(600.0, 1e3)


def test_butter_lowpass_equals_scipy_bit_for_bit():
    # the controller's filters are designed without importing scipy.signal (start-up time);
    # scipy stays the reference
    import numpy as np
    from scipy.signal import butter

    from pneuservo.dsp import butter2_lowpass

    for dt in (1e-3, 1e-4, 2e-3):
        fs = 1.0 / dt
        for cutoff in np.geomspace(0.5, 0.49 * fs, 200):
            b, a = butter(2, cutoff, btype="low", fs=fs)
            expected = np.array([b[0] / a[0], b[1] / a[0], b[2] / a[0], a[1] / a[0], a[2] / a[0]])
            np.testing.assert_array_equal(butter2_lowpass(cutoff, fs), expected)
