"""Pieces the baselines share: the antisymmetric valve drive with a fixed deadband inverse, the
finiteness check of a sample, and the Python wrapper (:class:`BaselineController`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..._jit import inline_ir
from ...constants import SAFE_COMMAND
from ...layouts import Meas, Ref
from ...params import check_number, to_dict
from ..controller import CompiledController

__all__ = ["deadband_inverse", "BaselineController"]

#: Largest command relative to centre, V (0–10 V valves).
_U_HALF = 5.0


@inline_ir
def deadband_inverse(w, d_n, d_p, band):
    """Fixed deadband inverse of one valve: command relative to centre ``w`` (V) → V.

    ``w + d_p`` for ``w ≥ band``, ``w − d_n`` for ``w ≤ −band``; linear fade
    ``w + d·w/band`` inside the band (continuous, 0 at 0). ``band = 0``: ideal jump
    (``w = 0`` still gives 0: no demand keeps the spool centred).
    """
    if w == 0.0:
        return 0.0
    if w > 0.0:
        if w >= band:
            return w + d_p
        return w + d_p * w / band
    if w <= -band:
        return w - d_n
    return w + d_n * w / band


@inline_ir
def _clip(u):
    return min(max(u, -_U_HALF), _U_HALF)


@inline_ir
def _valves(u, d_n, d_p, band, out):
    """Antisymmetric drive with per-valve deadband inverse and [0, 10] V saturation.

    Returns the unsaturated valve-1 command (V from centre) and the clipped amount
    mapped back onto ``u`` (V; the mean of both valves' deficits), and whether any clipped.
    """
    c1 = deadband_inverse(u, d_n, d_p, band)
    c2 = deadband_inverse(-u, d_n, d_p, band)
    s1 = _clip(c1)
    s2 = _clip(c2)
    out[0] = SAFE_COMMAND + s1
    out[1] = SAFE_COMMAND + s2
    deficit = 0.5 * ((s1 - c1) - (s2 - c2))
    return c1, deficit, (s1 != c1) or (s2 != c2)


@inline_ir
def _finite_meas_ref(meas, ref):
    return (math.isfinite(meas[Meas.T]) and math.isfinite(meas[Meas.X]) and math.isfinite(meas[Meas.P1])
            and math.isfinite(meas[Meas.P2]) and math.isfinite(ref[Ref.X_D]) and math.isfinite(ref[Ref.V_D])
            and math.isfinite(ref[Ref.A_D]))



class BaselineController(CompiledController):
    """Python wrapper of a baseline kernel (subclasses: :class:`~pneuservo.control.baselines.pid.PIDController`,
    :class:`~pneuservo.control.baselines.smc.SMCController`)."""

    signals: tuple[tuple[str, str, int], ...] = ()
    _n_state: int
    _init_index: int

    def _fresh_state(self) -> np.ndarray:
        s = np.zeros(self._n_state)
        s[self._init_index] = 1.0
        return s

    def reset(self) -> None:
        """Zero the integrators, filters and diagnostics."""
        self.state[:] = self._fresh_state()

    def record_signals(self) -> tuple[tuple[str, str, int], ...]:
        """``(name, unit, state index)`` of the internal signals worth recording."""
        return self.signals

    def describe(self) -> dict[str, Any]:
        """Controller name, gains and period (run metadata)."""
        return {"controller": type(self).__name__, "gains_class": type(self.gains).__name__,  # type: ignore[attr-defined]
                "gains": to_dict(self.gains), "dt": self.dt}  # type: ignore[attr-defined]


def _check_dt(cls: str, dt: float) -> float:
    return check_number(f"{cls}: dt", dt, 0.0, 1.0, "s", lo_open=True)
