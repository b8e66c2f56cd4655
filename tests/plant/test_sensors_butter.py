"""The closed-form anti-alias Butterworth equals scipy.signal.butter bit for bit."""

import numpy as np
import pytest
from scipy import signal

from pneuservo.plant.sensors import SensorParams, _butter2_lowpass_sos


@pytest.mark.parametrize("fs", [1.0e3, 5.0e3, 1.0e4, 2.0e4, 1.0e5])
def test_butter2_matches_scipy(fs):
    for cutoff in [*np.linspace(1.0, 0.495 * fs, 150), 50.0, 100.0, 284.0]:
        ref = signal.butter(2, cutoff, btype="low", fs=fs, output="sos")[0]
        np.testing.assert_array_equal(_butter2_lowpass_sos(float(cutoff), fs), ref)


def test_filter_sos_orders():
    for order in (1, 2):
        sp = SensorParams(filter_order=order)
        ref = signal.butter(order, sp.filter_cutoff, btype="low", fs=1.0e4, output="sos")[0]
        np.testing.assert_array_equal(sp.filter_sos(1.0e-4), ref)
