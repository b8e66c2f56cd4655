"""Discrete filters run inside the compiled controller step (DESIGN §4.9).

Velocity estimate (paper §3): backward difference of the measured position,
``(x_k − x_{k−1})/T``, through a 2nd-order low-pass Butterworth (100 Hz by default),
designed once with :func:`scipy.signal.butter` and run as a transposed direct-form-II
biquad. The same biquad filters the backward difference of ``F_d`` used as ``Ḟ_d``.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["butter_lowpass", "biquad_step", "BiquadFilter"]


def butter_lowpass(cutoff_hz: float, dt: float) -> np.ndarray:
    """2nd-order low-pass Butterworth coefficients ``[b0, b1, b2, a1, a2]`` (a0 = 1).

    ``cutoff_hz = 0`` means "no filter" and returns the identity ``[1, 0, 0, 0, 0]``.

    Parameters
    ----------
    cutoff_hz : float
        −3 dB frequency, Hz; must be below the Nyquist frequency ``1/(2 dt)``.
    dt : float
        Sample period, s.
    """
    if cutoff_hz == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    # scipy.signal.butter's own steps without importing scipy.signal (~0.6 s at start-up);
    # tests check it equals scipy.signal.butter(2, ...) bit for bit
    from ..plant.sensors import _butter2_lowpass_sos

    fs = 1.0 / dt
    if not 0.0 < cutoff_hz < 0.5 * fs:
        raise ValueError(f"cutoff {cutoff_hz!r} Hz must be in (0, {0.5 * fs:g}) Hz for dt = {dt!r} s")
    sos = _butter2_lowpass_sos(cutoff_hz, fs)
    return np.array([sos[0], sos[1], sos[2], sos[4], sos[5]])


# Kernels: forceinline=True, _nrt=False (no allocation; ``_nrt`` is a private Numba option,
# checked on numba 0.68.1): see the note above the kernels in apc.py.
@numba.njit(cache=True, forceinline=True, _nrt=False)
def biquad_step(x, b0, b1, b2, a1, a2, z1, z2):
    """One sample of a transposed direct-form-II biquad; returns (y, z1, z2)."""
    y = b0 * x + z1
    z1n = b1 * x - a1 * y + z2
    z2n = b2 * x - a2 * y
    return y, z1n, z2n


class BiquadFilter:
    """Small Python wrapper around :func:`biquad_step` (tests, offline use)."""

    def __init__(self, coeffs: np.ndarray):
        self.c = np.asarray(coeffs, dtype=float)
        self.z1 = 0.0
        self.z2 = 0.0

    def __call__(self, x: float) -> float:
        y, self.z1, self.z2 = biquad_step(float(x), *self.c, self.z1, self.z2)
        return y
