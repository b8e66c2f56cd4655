"""The paper's adaptive pneumatic controller as a Python object: :class:`AdaptiveController`.

One compiled :func:`~pneuservo.control.apc_kernel.apc_step` per sample, with the gains and
settings of :mod:`~pneuservo.control.apc_config`, the state layout of
:mod:`~pneuservo.control.apc_layout`, adaptation switches, calibration load and save, and
diagnostics. docs/controller.md documents notation, units and every design decision.
"""

from __future__ import annotations

import math

import numpy as np

from ..layouts import Ref
from ..params import ParameterError, to_dict
from ..plant.cylinder import CylinderParams
from .apc_config import ApcGains, ApcSettings, init_state, pack_params
from .apc_kernel import apc_lyapunov, apc_step
from .apc_layout import MODE_CHAMBER_FORCE, MODE_NET_FORCE, MODES, N_ADAPTED, ApcState
from .controller import CompiledController

__all__ = ["AdaptiveController"]

# plain ints for the hot path (IntEnum attribute access costs ~50 ns each)
_I_XD, _I_VD, _I_AD = int(Ref.X_D), int(Ref.V_D), int(Ref.A_D)
_I_F1, _I_F2, _I_DF1, _I_DF2 = int(Ref.F1_D), int(Ref.F2_D), int(Ref.DF1_D), int(Ref.DF2_D)
_I_FN, _I_DFN = int(Ref.FN_D), int(Ref.DFN_D)
_I_MODE = int(ApcState.MODE)

_DIAG_KEYS = (
    ("v_est", ApcState.V_EST), ("s", ApcState.S), ("x_err", ApcState.XT), ("f_d", ApcState.FD), ("df_d", ApcState.DFD),
    ("f1_d", ApcState.F1_D), ("f2_d", ApcState.F2_D), ("df1_d", ApcState.DF1_D), ("df2_d", ApcState.DF2_D),
    ("f1_err", ApcState.F1_ERR), ("f2_err", ApcState.F2_ERR), ("mdot1_d", ApcState.MD1), ("mdot2_d", ApcState.MD2),
    ("u1_raw", ApcState.U1_RAW), ("u2_raw", ApcState.U2_RAW),
)


class AdaptiveController(CompiledController):
    """The paper's adaptive pneumatic controller for one cylinder and two valves.

    Parameters
    ----------
    cylinder : CylinderParams
        Rig geometry (areas, stroke, dead volumes).
    gains : ApcGains
        Gains in SI units.
    settings : ApcSettings
        Timing, deadband model, bounds, force split and safety limits.

    Notes
    -----
    Each ``step*`` call fills preallocated ``meas``/``ref`` arrays and makes one call of the
    compiled :func:`apc_step`; no allocation besides the returned tuple. ``state`` and
    ``params`` are the arrays the closed-loop kernel passes to :func:`apc_step` directly.
    ``state`` is one block in two views (:mod:`~pneuservo.control.apc_layout`):
    :attr:`adapted_state` (what the next sample depends on) and :attr:`diagnostic_state` (the
    last sample's diagnostics, read through :attr:`diagnostics`); :meth:`snapshot`,
    :meth:`restore` and :meth:`reset` touch the adapted view only.
    """

    def __init__(self, cylinder: CylinderParams | None = None, gains: ApcGains | None = None,
                 settings: ApcSettings | None = None):
        self.cylinder = CylinderParams() if cylinder is None else cylinder
        self.gains = ApcGains() if gains is None else gains
        self.settings = ApcSettings() if settings is None else settings
        for name, obj, cls in (("cylinder", self.cylinder, CylinderParams), ("gains", self.gains, ApcGains),
                               ("settings", self.settings, ApcSettings)):
            if not isinstance(obj, cls):
                raise TypeError(f"AdaptiveController: {name} must be a {cls.__name__}, got {type(obj).__name__}")
        self.params = pack_params(self.cylinder, self.gains, self.settings)
        self.state = init_state(self.settings)
        self._kernel = apc_step
        self._setup(0.5 * self.cylinder.stroke)

    # ------------------------------------------------------------------ state
    @property
    def adapted_state(self) -> np.ndarray:
        """View of ``state[:N_ADAPTED]``: adapted estimates, run-time flags and filter memories
        (layout :class:`~pneuservo.control.apc_layout.ApcState`, SI units and volts)."""
        return self.state[:N_ADAPTED]

    @property
    def diagnostic_state(self) -> np.ndarray:
        """View of ``state[N_ADAPTED:]``: the last sample's diagnostics and the counts since
        construction (as a dictionary: :attr:`diagnostics`)."""
        return self.state[N_ADAPTED:]

    def snapshot(self) -> np.ndarray:
        """A copy of :attr:`adapted_state`: all the controller needs to continue from here
        (:meth:`restore`)."""
        return self.adapted_state.copy()

    def restore(self, snapshot: np.ndarray) -> None:
        """Continue from ``snapshot`` (of :meth:`snapshot`): the same commands for the same
        samples as after the snapshot was taken; the diagnostics are left as they are."""
        snap = np.asarray(snapshot)
        if snap.shape != (N_ADAPTED,) or snap.dtype != np.float64:
            raise ValueError(f"restore: snapshot must be float64 of shape ({N_ADAPTED},), got {snap.dtype} {snap.shape}")
        self.adapted_state[:] = snap

    def reset(self, keep_deadband: bool = False) -> None:
        """Re-initialise estimates, filters and flags from the settings (the adapted state; the
        diagnostics keep describing the last sample, and their counts go on).

        ``keep_deadband=True`` keeps the current deadband estimates (e.g. a loaded calibration).
        """
        db = self.state[ApcState.B0_1:ApcState.DP_2 + 1].copy()
        self.adapted_state[:] = init_state(self.settings)[:N_ADAPTED]
        if keep_deadband:
            self.state[ApcState.B0_1:ApcState.DP_2 + 1] = db

    # ------------------------------------------------------------------ stepping

    def step(self, t: float, x: float, p1: float, p2: float, x_d: float, v_d: float = 0.0,
             a_d: float = 0.0) -> tuple[float, float]:
        """Position mode: :meth:`CompiledController.step <pneuservo.control.controller.CompiledController.step>`
        (its arguments and units), with the mode set and the kernel called inline (the per-sample hot path)."""
        self._measure(t, x, p1, p2)
        r = self._ref
        r[_I_XD] = x_d
        r[_I_VD] = v_d
        r[_I_AD] = a_d
        self.state[_I_MODE] = 0.0
        self._kernel(self.state, self.params, self._meas, self._ref, self._out)  # inline: the per-sample hot path
        o = self._out
        return o[0], o[1]

    def step_force(self, t: float, x: float, p1: float, p2: float, f1_d: float, f2_d: float,
                   df1_d: float = 0.0, df2_d: float = 0.0) -> tuple[float, float]:
        """Chamber-force mode: desired absolute chamber forces (N) and rates (N/s) → ``(u1, u2)``."""
        self._measure(t, x, p1, p2)
        r = self._ref
        r[_I_F1] = f1_d
        r[_I_F2] = f2_d
        r[_I_DF1] = df1_d
        r[_I_DF2] = df2_d
        self.state[_I_MODE] = float(MODE_CHAMBER_FORCE)
        self._kernel(self.state, self.params, self._meas, self._ref, self._out)  # inline: the per-sample hot path
        o = self._out
        return o[0], o[1]

    def step_net_force(self, t: float, x: float, p1: float, p2: float, fn_d: float,
                       dfn_d: float = 0.0) -> tuple[float, float]:
        """Net-force mode: desired net force F (Eq. 1, N) and rate (N/s), split with f0 → ``(u1, u2)``."""
        self._measure(t, x, p1, p2)
        r = self._ref
        r[_I_FN] = fn_d
        r[_I_DFN] = dfn_d
        self.state[_I_MODE] = float(MODE_NET_FORCE)
        self._kernel(self.state, self.params, self._meas, self._ref, self._out)  # inline: the per-sample hot path
        o = self._out
        return o[0], o[1]

    # ------------------------------------------------------------------ modes and flags
    @property
    def mode(self) -> int:
        """Current mode code (``MODE_POSITION``, ``MODE_NET_FORCE``, ``MODE_CHAMBER_FORCE``)."""
        return int(self.state[ApcState.MODE])

    @mode.setter
    def mode(self, value: int) -> None:
        if isinstance(value, bool) or value not in MODES:
            raise ValueError(f"mode = {value!r}: must be MODE_POSITION, MODE_NET_FORCE or MODE_CHAMBER_FORCE")
        self.state[ApcState.MODE] = float(value)

    def set_adaptation(self, *, b0: bool | None = None, deadband: bool | None = None,
                       theta: bool | None = None) -> None:
        """Switch adaptations on/off at run time (``None`` leaves a flag unchanged)."""
        flags = (("b0", b0, ApcState.ADAPT_B0), ("deadband", deadband, ApcState.ADAPT_DB),
                 ("theta", theta, ApcState.ADAPT_THETA))
        for name, flag, _ in flags:
            if flag is not None and not isinstance(flag, bool):  # a truthy "no" would switch it on
                raise ParameterError(f"set_adaptation: {name} = {flag!r}; expected True, False or None")
        for _, flag, idx in flags:
            if flag is not None:
                self.state[idx] = 1.0 if flag else 0.0

    @property
    def adaptation(self) -> dict[str, bool]:
        """Current adaptation flags ``{'b0', 'deadband', 'theta'}``."""
        return {"b0": bool(self.state[ApcState.ADAPT_B0]), "deadband": bool(self.state[ApcState.ADAPT_DB]),
                "theta": bool(self.state[ApcState.ADAPT_THETA])}

    def freeze_deadband(self) -> None:
        """Stop adapting ``d_n``, ``d_p`` of both valves (``b0`` keeps its own flag)."""
        self.set_adaptation(deadband=False)

    def unfreeze_deadband(self) -> None:
        """Resume adapting ``d_n``, ``d_p``."""
        self.set_adaptation(deadband=True)

    # ------------------------------------------------------------------ estimates
    @staticmethod
    def _valve_index(valve: int) -> int:
        if isinstance(valve, bool) or valve not in (1, 2):  # True == 1: not a valve number
            raise ParameterError(f"valve = {valve!r}: must be 1 (base side) or 2 (rod side)")
        return 3 * (valve - 1)

    def deadband(self, valve: int) -> tuple[float, float, float]:
        """Current deadband estimate of ``valve`` (1 or 2): ``(d_n, d_p, b0)`` in volts."""
        i = self._valve_index(valve)
        return float(self.state[ApcState.DN_1 + i]), float(self.state[ApcState.DP_1 + i]), float(self.state[ApcState.B0_1 + i])

    def set_deadband(self, valve: int, d_n: float, d_p: float, b0: float = 0.0) -> None:
        """Set the deadband estimate of ``valve``; values must lie inside the projection box."""
        st = self.settings
        for name, val in (("d_n", d_n), ("d_p", d_p), ("b0", b0)):
            if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)):
                raise ParameterError(f"deadband {name} = {val!r}: expected a number of volts")
        for name, val in (("d_n", d_n), ("d_p", d_p)):
            if not (math.isfinite(val) and st.d_min <= val <= st.d_max):
                raise ParameterError(f"deadband {name} = {val!r} V: must lie in [d_min, d_max] = [{st.d_min}, {st.d_max}]")
        if not (math.isfinite(b0) and abs(b0) <= st.b0_max):
            raise ParameterError(f"deadband b0 = {b0!r} V: |b0| must not exceed b0_max = {st.b0_max}")
        i = self._valve_index(valve)
        self.state[ApcState.DN_1 + i], self.state[ApcState.DP_1 + i], self.state[ApcState.B0_1 + i] = d_n, d_p, b0

    @property
    def theta(self) -> np.ndarray:
        """Copy of ``Θ = [m kg, c N·s/m, k N/m, η N]``."""
        return self.state[ApcState.TH_M:ApcState.TH_ETA + 1].copy()

    @theta.setter
    def theta(self, value) -> None:
        v = np.asarray(value, dtype=float)
        st = self.settings
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ParameterError(f"theta = {value!r}: expected 4 finite numbers (m, c, k, η)")
        if not (st.m_min <= v[0] <= st.m_max and abs(v[1]) <= st.c_max and abs(v[2]) <= st.k_max
                and abs(v[3]) <= st.eta_max):
            raise ParameterError(f"theta = {value!r}: outside the projection box of the settings")
        self.state[ApcState.TH_M:ApcState.TH_ETA + 1] = v

    @property
    def coulomb_friction(self) -> float:
        """The Coulomb-friction weight ``θ5 = F_c`` of ``Y5 = tanh(v/v_c)``, N (docs/controller.md §10;
        stays at ``fc_init`` while ``ggamma_fc = 0``)."""
        return float(self.state[ApcState.TH_FC])

    @property
    def diagnostics(self) -> dict:
        """Diagnostics of the last sample: signals, regions, saturation/cap/fault flags and counts."""
        s = self.state
        d = {k: float(s[i]) for k, i in _DIAG_KEYS}
        d.update(
            region1="ABCD"[int(s[ApcState.REGION1])] if s[ApcState.REGION1] >= 0 else "",
            region2="ABCD"[int(s[ApcState.REGION2])] if s[ApcState.REGION2] >= 0 else "",
            saturated1=bool(s[ApcState.SAT1]), saturated2=bool(s[ApcState.SAT2]),
            saturation_count1=int(s[ApcState.SAT1_COUNT]), saturation_count2=int(s[ApcState.SAT2_COUNT]),
            capped1=bool(s[ApcState.CAP1]), capped2=bool(s[ApcState.CAP2]),
            cap_count1=int(s[ApcState.CAP1_COUNT]), cap_count2=int(s[ApcState.CAP2_COUNT]),
            fault=bool(s[ApcState.FAULT]), fault_count=int(s[ApcState.FAULT_COUNT]), fault_code=int(s[ApcState.FAULT_CODE]),
            steps=int(s[ApcState.STEPS]), t_last=float(s[ApcState.T_LAST]), mode=int(s[ApcState.MODE]),
        )
        return d

    def lyapunov(self, truth: np.ndarray) -> float:
        """V of Eq. 17 for the given true plant values (see :func:`apc_lyapunov`)."""
        return float(apc_lyapunov(self.state, self.params, np.asarray(truth, dtype=float)))

    # ------------------------------------------------------------------ calibration
    def calibration(self, note: str = ""):
        """The current deadband estimates as a :class:`~pneuservo.control.calibration.DeadbandCalibration`."""
        from .calibration import calibration_from_controller

        return calibration_from_controller(self, note=note)

    def apply_calibration(self, cal) -> None:
        """Load a calibration's deadband into both valves (checks rig, leakage model and spline power)."""
        from .calibration import apply_calibration

        apply_calibration(self, cal)

    def describe(self) -> dict:
        """Plain dictionary of cylinder, gains and settings (metadata for results)."""
        return {"cylinder": to_dict(self.cylinder), "gains": to_dict(self.gains), "settings": to_dict(self.settings)}
