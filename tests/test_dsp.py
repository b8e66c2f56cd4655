"""dsp: the closed-form Butterworth design equals scipy.signal.butter bit for bit; the biquad is one."""

import numpy as np
import pytest
from scipy import signal

from pneuservo.dsp import BiquadFilter, biquad_step, butter2_lowpass
from pneuservo.plant.sensors import SensorParams


@pytest.mark.parametrize("fs", [1.0e3, 5.0e3, 1.0e4, 2.0e4, 1.0e5])
def test_butter2_matches_scipy(fs):
    for cutoff in [*np.linspace(1.0, 0.495 * fs, 150), 50.0, 100.0, 284.0]:
        ref = signal.butter(2, cutoff, btype="low", fs=fs, output="sos")[0]
        np.testing.assert_array_equal(butter2_lowpass(float(cutoff), fs), ref[[0, 1, 2, 4, 5]])


def test_filter_sos_orders():
    for order in (1, 2):
        sp = SensorParams(filter_order=order)
        ref = signal.butter(order, sp.filter_cutoff, btype="low", fs=1.0e4, output="sos")[0]
        np.testing.assert_array_equal(sp.filter_sos(1.0e-4), ref)


def test_biquad_matches_scipy_sosfilt():
    rng = np.random.default_rng(3)
    x = rng.standard_normal(500)
    c = butter2_lowpass(100.0, 1e3)
    ref = signal.sosfilt(np.r_[c[:3], 1.0, c[3:]][None, :], x)
    f = BiquadFilter(c)
    np.testing.assert_allclose([f(v) for v in x], ref, rtol=1e-12, atol=1e-14)
    y, z1, z2 = biquad_step(1.0, *c, 0.0, 0.0)
    assert y == c[0] and z1 == c[1] - c[3] * c[0] and z2 == c[2] - c[4] * c[0]


@pytest.mark.parametrize("cutoff", [-1.0, 500.0, 600.0, float("nan"), float("inf")])
def test_butter2_refuses_cutoffs_outside_zero_to_nyquist(cutoff):
    with pytest.raises(ValueError, match="cutoff"):
        butter2_lowpass(cutoff, 1e3)
