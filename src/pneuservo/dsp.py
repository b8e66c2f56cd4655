"""Discrete filters shared by the sensors (anti-alias) and the controllers (velocity, Ḟ_d): a leaf module.

* :func:`butter2_lowpass` — the 2nd-order low-pass Butterworth of :func:`scipy.signal.butter`
  (bilinear transform, pre-warped at the cut-off) as ``[b0, b1, b2, a1, a2]`` (a0 = 1),
  computed without importing SciPy (importing ``scipy.signal`` costs ~0.6 s of every fresh
  process); tests/plant/test_sensors_butter.py checks it against SciPy bit for bit;
* :func:`biquad_step` — one sample of that section in transposed direct form II, the one
  biquad of the package (paper §3: the 284 Hz anti-alias filter and the 100 Hz velocity filter);
* :class:`BiquadFilter` — a small Python wrapper of it (offline use, tests).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ._jit import inline

__all__ = ["butter2_lowpass", "biquad_step", "BiquadFilter", "IDENTITY"]

#: ``[b0, b1, b2, a1, a2]`` of the identity section ("no filter")
IDENTITY = (1.0, 0.0, 0.0, 0.0, 0.0)


def butter2_lowpass(cutoff: float, fs: float) -> np.ndarray:
    """2nd-order low-pass Butterworth ``[b0, b1, b2, a1, a2]`` (a0 = 1) for sample rate ``fs``.

    Parameters
    ----------
    cutoff : float
        −3 dB frequency, Hz; 0 means "no filter" (the identity section).
    fs : float
        Sample rate, Hz; the cut-off must lie below the Nyquist frequency ``fs/2``.

    Raises
    ------
    ValueError
        A cut-off that is negative, not finite or not below ``fs/2``.
    """
    cutoff, fs = float(cutoff), float(fs)
    if not (math.isfinite(fs) and fs > 0.0):
        raise ValueError(f"sample rate fs = {fs!r} Hz: must be a finite number > 0")
    if cutoff == 0.0:
        return np.array(IDENTITY)
    if not (math.isfinite(cutoff) and 0.0 < cutoff < 0.5 * fs):
        raise ValueError(f"cutoff = {cutoff!r} Hz: must be 0 (no filter) or in (0, {0.5 * fs:g}) Hz for fs = {fs:g} Hz")
    b0, b1, b2, _, a1, a2 = _butter2_design(cutoff, fs)
    return np.array([b0, b1, b2, a1, a2])


@functools.lru_cache(maxsize=64)
def _butter2_design(cutoff: float, fs: float) -> tuple[float, ...]:
    """``scipy.signal.butter(2, cutoff, btype="low", fs=fs, output="sos")[0]`` without SciPy.

    The same steps as SciPy (analog prototype poles, pre-warping, ``lp2lp_zpk``,
    ``bilinear_zpk``, ``zpk2sos``) in the same operation order, so the coefficients are
    bit-identical.
    """
    fs_n = 2.0  # scipy normalises the cut-off to half-cycles per sample and designs at fs = 2
    wn = 2.0 * cutoff / fs
    warped = 2 * fs_n * np.tan(np.pi * np.asarray(wn, dtype=np.float64) / fs_n)
    poles = warped * -np.exp(1j * np.pi * np.arange(-1, 2, 2) / 4)  # buttap(2), lp2lp_zpk
    gain = 1.0 * warped**2
    fs2 = 2.0 * fs_n
    poles_z = (fs2 + poles) / (fs2 - poles)  # bilinear_zpk; both zeros at z = -1
    gain_z = gain * np.real(1.0 / np.prod(fs2 - poles))
    a = np.poly(poles_z).real
    b = gain_z * np.array([1.0, 2.0, 1.0])
    return (float(b[0]), float(b[1]), float(b[2]), float(a[0]), float(a[1]), float(a[2]))


@inline
def biquad_step(x, b0, b1, b2, a1, a2, z1, z2):
    """One sample of a transposed direct-form-II biquad; returns ``(y, z1, z2)``.

    ``y = b0 x + z1``, ``z1' = b1 x − a1 y + z2``, ``z2' = b2 x − a2 y`` (units of ``x``).
    """
    y = b0 * x + z1
    z1n = b1 * x - a1 * y + z2
    z2n = b2 * x - a2 * y
    return y, z1n, z2n


class BiquadFilter:
    """A biquad with its memory, for offline use: ``BiquadFilter(butter2_lowpass(100, 1000))(x)``."""

    def __init__(self, coeffs: np.ndarray):
        c = np.asarray(coeffs, dtype=float)
        if c.shape != (5,) or not np.all(np.isfinite(c)):
            raise ValueError(f"BiquadFilter: expected 5 finite coefficients [b0, b1, b2, a1, a2], got {coeffs!r}")
        self.c = c
        self.z1 = 0.0
        self.z2 = 0.0

    def __call__(self, x: float) -> float:
        y, self.z1, self.z2 = biquad_step(float(x), *self.c, self.z1, self.z2)
        return y
