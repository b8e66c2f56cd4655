"""What every controller here shares: the velocity estimate, the safe command, the Python wrapper.

Every controller kernel has the signature ``step(state, params, meas, ref, out)``
(docs/architecture.md): ``meas`` laid out by :class:`~pneuservo.layouts.Meas`, ``ref`` by
:class:`~pneuservo.layouts.Ref`, ``out`` the two valve voltages (0–10 V). The kernels here
are the pieces all of them use:

* :func:`_velocity_estimate` — the paper's velocity estimate (§3): backward difference of
  the measured position through a 2nd-order low-pass (100 Hz Butterworth by default);
* :func:`_safe_command` — both valves to :data:`~pneuservo.constants.SAFE_COMMAND` (5 V:
  spools centred, the overlap holds the air) and the fault bookkeeping of a sample that
  cannot be trusted (non-finite or out-of-range measurement or reference).

:class:`CompiledController` is the Python wrapper of one such kernel: preallocated arrays,
one kernel call per sample, the closed loop's ``step_array(meas, ref, out)`` protocol.
"""

from __future__ import annotations

import copy
from typing import Any, Callable

import numpy as np

from .._jit import inline_ir
from ..constants import SAFE_COMMAND
from ..dsp import biquad_step
from ..layouts import N_MEAS, N_REF, Meas, Ref

__all__ = ["CompiledController"]

# plain ints for the per-sample Python path (an IntEnum attribute costs ~50 ns)
_T, _X, _P1, _P2 = int(Meas.T), int(Meas.X), int(Meas.P1), int(Meas.P2)
_XD, _VD, _AD = int(Ref.X_D), int(Ref.V_D), int(Ref.A_D)


@inline_ir
def _velocity_estimate(x, x_prev, z1, z2, init, dt, b0, b1, b2, a1, a2):
    """``(v, z1, z2)``: backward difference ``(x − x_prev)/dt`` (m/s) through the biquad ``b0…a2``
    with memories ``z1, z2`` (paper §3). ``init`` restarts it: difference 0, memories 0."""
    if init:
        x_prev = x
        z1 = 0.0
        z2 = 0.0
    return biquad_step((x - x_prev) / dt, b0, b1, b2, a1, a2, z1, z2)


@inline_ir
def _safe_command(state, out, i_fault, i_count, i_init):
    """Both valves to the safe command; raise the fault flag ``state[i_fault]``, count it in
    ``state[i_count]`` and make the filters restart (``state[i_init] = 1``) on the next valid sample."""
    out[0] = SAFE_COMMAND
    out[1] = SAFE_COMMAND
    state[i_fault] = 1.0
    state[i_count] += 1.0
    state[i_init] = 1.0


class CompiledController:
    """Python wrapper of a compiled controller kernel ``step(state, params, meas, ref, out)``.

    Subclasses set :attr:`state`, :attr:`params` and :attr:`_kernel`, then call
    :meth:`_setup`. Each call of a ``step*`` method fills the preallocated ``meas``/``ref``
    arrays and makes one kernel call; nothing is allocated but the returned tuple.
    """

    state: np.ndarray
    params: np.ndarray
    _kernel: Callable[..., None]

    def _setup(self, x_mid: float) -> None:
        """Allocate the per-sample arrays and compile (or load from the cache) the kernel now,
        on a scratch state, not on the first real-time sample; ``x_mid`` m is a valid position."""
        self._meas = np.zeros(N_MEAS)
        self._ref = np.zeros(N_REF)
        self._out = np.full(2, SAFE_COMMAND)
        self._kernel(self.state.copy(), self.params, np.array([0.0, x_mid, 3e5, 3e5]), np.zeros(N_REF), np.zeros(2))

    def _measure(self, t: float, x: float, p1: float, p2: float) -> np.ndarray:
        """Fill the preallocated measurement vector (layout :class:`~pneuservo.layouts.Meas`)."""
        m = self._meas
        m[_T] = t
        m[_X] = x
        m[_P1] = p1
        m[_P2] = p2
        return m

    def _call(self) -> tuple[float, float]:
        """One kernel call on the filled ``meas``/``ref``; the two valve voltages, V."""
        self._kernel(self.state, self.params, self._meas, self._ref, self._out)
        o = self._out
        return o[0], o[1]

    def step(self, t: float, x: float, p1: float, p2: float, x_d: float, v_d: float = 0.0,
             a_d: float = 0.0) -> tuple[float, float]:
        """Position tracking: one sample → valve voltages ``(u1, u2)`` in V.

        Parameters
        ----------
        t : float
            Sample time, s.
        x : float
            Rod position, m (0 = fully retracted).
        p1, p2 : float
            Base- and rod-chamber pressures, Pa absolute.
        x_d, v_d, a_d : float
            Desired position m, velocity m/s, acceleration m/s².
        """
        self._measure(t, x, p1, p2)
        r = self._ref
        r[_XD] = x_d
        r[_VD] = v_d
        r[_AD] = a_d
        return self._call()

    def clone(self, state: np.ndarray) -> "CompiledController":
        """A copy of this controller running on ``state`` (its own array, same layout) with its own
        per-sample arrays; the packed parameters (never written after construction) are shared.

        What a batch of runs of one controller uses instead of constructing (and setting up) it again.
        """
        if state.shape != self.state.shape or state.dtype != np.float64:
            raise ValueError(f"clone: state must be float64 of shape {self.state.shape}, got {state.dtype} {state.shape}")
        new = copy.copy(self)
        new.state = state
        new._meas = np.zeros(N_MEAS)
        new._ref = np.zeros(N_REF)
        new._out = np.full(2, SAFE_COMMAND)
        return new

    def step_array(self, meas: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
        """The closed loop's protocol: ``meas`` (:class:`~pneuservo.layouts.Meas`) and ``ref``
        (:class:`~pneuservo.layouts.Ref`) in, the two valve voltages (V) written into ``out``."""
        self._kernel(self.state, self.params, meas, ref, out)

    def describe(self) -> dict[str, Any]:  # pragma: no cover - every subclass has its own
        raise NotImplementedError
