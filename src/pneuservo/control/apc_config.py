"""Configuration of the paper's controller: gains, settings, and their packing for the kernel.

:class:`ApcGains` (paper Eq. 21–24, 27, 31 in SI units) and :class:`ApcSettings` (timing,
deadband model, projection bounds, force split, safety limits; choices as ``str`` Enums)
are frozen, validated dataclasses (:mod:`pneuservo.params`). :func:`pack_params` writes the
``params`` array of :func:`~pneuservo.control.apc_kernel.apc_step` (layout
:class:`~pneuservo.control.apc_layout.ApcParam`); :func:`init_state` makes a fresh ``state``
(layout :class:`~pneuservo.control.apc_layout.ApcState`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

import numpy as np

from ..constants import GAMMA_AIR, P_ATM, R_AIR
from ..dsp import butter2_lowpass
from ..params import ParameterError, spec, validate
from ..plant.cylinder import CylinderParams, atmospheric_force
from ..plant.flow import flow_constants
from . import deadband as _db
from .apc_layout import (
    DFD_DIFFERENCE,
    DFD_MODEL,
    LEAK_CONSTANT,
    LEAK_PRESSURE,
    MODE_POSITION,
    N_PARAM,
    N_STATE,
    REG_AT_COMMAND,
    REG_AT_FEEDFORWARD,
    THETA_REG_ACTUAL,
    THETA_REG_DESIRED,
    ApcParam,
    ApcState,
)

__all__ = ["ApcGains", "ApcSettings", "DeadbandRegressor", "RegressorPoint", "ThetaRegressor", "LeakageModel",
           "ForceRateMethod", "pack_params", "init_state"]


class DeadbandRegressor(str, Enum):
    """Regressor of the deadband update law (docs/controller.md §5)."""

    SENSITIVITY = "sensitivity"  #: the model's sensitivity ∂ṁ/∂B (Lyapunov-consistent; default)
    PAPER = "paper"              #: Eq. 15/29 literally (opposite sign inside the deadband)


class RegressorPoint(str, Enum):
    """Where the deadband regressor and region are evaluated (docs/controller.md §5)."""

    COMMAND = "command"          #: at the command (Eq. 29 literally; default)
    FEEDFORWARD = "feedforward"  #: at the feed-forward flow (no force-error feedback)


class ThetaRegressor(str, Enum):
    """Regressor of the Θ update (docs/controller.md §10)."""

    ACTUAL = "actual"    #: Y = [ẇ, ẋ, x, 1] (Eq. 27)
    DESIRED = "desired"  #: Y_d = [ẍ_d, ẋ_d, x_d, 1] (Sadegh–Horowitz; default)


class LeakageModel(str, Enum):
    """Valve leakage term of the deadband model (docs/controller.md §11)."""

    CONSTANT = "constant"  #: b0 (Eq. 9 literally)
    PRESSURE = "pressure"  #: b0·ℓ(p), the ISO 6358 shape of a centre leak (paper §2.5 text; default)


class ForceRateMethod(str, Enum):
    """How Ḟ_d is obtained in position mode."""

    MODEL = "model"            #: analytic Θ̂·Ẏ − K ṡ (default)
    DIFFERENCE = "difference"  #: filtered backward difference of F_d


#: kernel codes of the Enum options
_CODES = {
    DeadbandRegressor.SENSITIVITY: _db.REG_SENSITIVITY, DeadbandRegressor.PAPER: _db.REG_PAPER,
    RegressorPoint.COMMAND: REG_AT_COMMAND, RegressorPoint.FEEDFORWARD: REG_AT_FEEDFORWARD,
    ThetaRegressor.ACTUAL: THETA_REG_ACTUAL, ThetaRegressor.DESIRED: THETA_REG_DESIRED,
    LeakageModel.CONSTANT: LEAK_CONSTANT, LeakageModel.PRESSURE: LEAK_PRESSURE,
    ForceRateMethod.MODEL: DFD_MODEL, ForceRateMethod.DIFFERENCE: DFD_DIFFERENCE,
}


@dataclass(frozen=True)
class ApcGains:
    """Controller gains in SI units (paper Eq. 21-24, 27, 31; docs/controller.md §3).

    The force-loop gains absorb the valve flow gain ``K_q`` (kg/(s·V)) because the deadband
    model works in volt-equivalents: ideally ``G_fd = 1/(γ R T K_q)``, ``G_v = γ·G_fd``,
    ``G_f = g·G_fd`` (``g`` the force-error decay rate, 1/s) and ``G_s = G_fd/Ω``.
    Defaults: the result of :func:`pneuservo.tuning.procedure.tune_apc` (paper §2.8 order) on the
    simulated default rig, started from :meth:`from_physical` (``K_q = 0.003`` kg/(s·V),
    ``T = 293.15`` K, ``g = 150`` /s, ``1/Ω = 1400`` N/m); see docs/tuning.md. The G_Γ defaults
    belong to the robust Θ law shipped in :class:`ApcSettings` (``theta_regressor="desired"``,
    ``theta_leakage=0.2``; docs/controller.md §10); with the paper's plain Eq. 27 they drift.
    """

    g_f: float = spec(0.15, "V/(N·m)", 0.0, 1e3, "force-error gain G_f (Eq. 23-24)")
    g_v: float = spec(5.14e-3, "V·s/(N·m)", 0.0, 1e3, "volume-rate gain G_v (Eq. 23-24)")
    g_fd: float = spec(4.76e-3, "V·s/(N·m)", 0.0, 1e3, "desired-force-rate gain G_fd (Eq. 23-24)")
    g_s: float = spec(22.4, "V·s/m²", 0.0, 1e6, "sliding-surface gain G_s (Eq. 23-24)")
    k: float = spec(3.24, "N·s/m", 0.0, 1e6, "position-loop gain K (Eq. 21)", lo_open=True)
    lam: float = spec(200.0, "1/s", 0.0, 1e5, "sliding-surface gain Λ (Eq. 3-4)", lo_open=True)
    gpsi_b0: float = spec(5.95e-3, "V·m/(N·s)", 0.0, 1e3, "G_Ψ[1,1], leakage b0 rate (Eq. 27)")
    gpsi_dn: float = spec(4.24e-3, "V·m/(N·s)", 0.0, 1e3, "G_Ψ[2,2], d_n rate (Eq. 27)")
    gpsi_dp: float = spec(3.0e-3, "V·m/(N·s)", 0.0, 1e3, "G_Ψ[3,3], d_p rate (Eq. 27)")
    ggamma_m: float = spec(4.0, "kg·s²/m²", 0.0, 1e9, "G_Γ[0,0], mass rate (Eq. 27)")
    ggamma_c: float = spec(25.0, "kg/m²", 0.0, 1e9, "G_Γ[1,1], damping rate (Eq. 27)")
    ggamma_k: float = spec(1.0e3, "N/m³", 0.0, 1e12, "G_Γ[2,2], stiffness rate (Eq. 27)")
    ggamma_eta: float = spec(300.0, "N/m", 0.0, 1e9, "G_Γ[3,3], load rate (Eq. 27)")
    ggamma_fc: float = spec(0.0, "N/m", 0.0, 1e9, "G_Γ[4,4], Coulomb-friction rate (the Coulomb row added to Eq. 27; 0 = F_c stays at fc_init: the paper's controller)")

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_physical(
        cls,
        k_q: float = 0.003,
        temperature: float = 293.15,
        force_rate: float = 150.0,
        inv_omega: float = 1400.0,
        gv_fraction: float = 1.0,
        gfd_fraction: float = 1.0,
        **others: float,
    ) -> "ApcGains":
        """Force-loop gains from the physics (the ideal values of Eq. 23 in SI).

        Parameters
        ----------
        k_q : float
            Valve flow gain in the linear region, kg/(s·V).
        temperature : float
            Air temperature T, K.
        force_rate : float
            Desired force-error decay rate g, 1/s.
        inv_omega : float
            1/Ω of Eq. 17, N/m (couples the sliding surface into the force loop).
        gv_fraction, gfd_fraction : float
            Fractions of the theoretical G_v and G_fd (the paper's §2.8 tunes both below theory).
        **others
            Any other :class:`ApcGains` field (K, Λ, G_Ψ, G_Γ entries).
        """
        if not (k_q > 0 and temperature > 0 and force_rate >= 0 and inv_omega >= 0):
            raise ParameterError("ApcGains.from_physical: k_q, temperature > 0 and force_rate, inv_omega >= 0")
        g_fd = 1.0 / (GAMMA_AIR * R_AIR * temperature * k_q)
        return cls(g_f=force_rate * g_fd, g_v=gv_fraction * GAMMA_AIR * g_fd, g_fd=gfd_fraction * g_fd,
                   g_s=inv_omega * g_fd, **others)


@dataclass(frozen=True)
class ApcSettings:
    """Non-gain settings: timing, deadband model, projection bounds, force split, safety limits."""

    dt: float = spec(1e-3, "s", 0.0, 1.0, "control period T", lo_open=True)
    spline_power: int = spec(5, "-", 3, 9, "odd spline power n of Eq. 9 (3, 5, 7, 9)")
    regressor: DeadbandRegressor = dataclasses.field(default=DeadbandRegressor.SENSITIVITY, metadata={"doc": "deadband update regressor: 'sensitivity' or 'paper'"})
    regressor_at: RegressorPoint = dataclasses.field(default=RegressorPoint.COMMAND, metadata={"doc": "deadband regressor and region evaluated at the 'command' (default, Eq. 29) or at the 'feedforward' flow (no force-error feedback; docs/controller.md §5)"})
    deadband_deadzone: float = spec(3.0, "N", 0.0, 1e4, "no d_n, d_p adaptation while |f̃| is below this (robust dead zone; 0 = off)")
    theta_regressor: ThetaRegressor = dataclasses.field(default=ThetaRegressor.DESIRED, metadata={"doc": "Θ update regressor: 'actual' Y = [ẇ, ẋ, x, 1] (Eq. 27) or 'desired' Y_d = [ẍ_d, ẋ_d, x_d, 1] (Sadegh–Horowitz; no velocity-error term, docs/controller.md §10); F_d always uses Y (Eq. 21)"})
    theta_deadzone: float = spec(0.0, "m/s", 0.0, 1e3, "continuous dead zone on s in the Θ update: s_Δ = s − s0·sat(s/s0) (0 = off)")
    theta_leakage: float = spec(0.2, "1/s", 0.0, 1e3, "σ-modification of m, c, k: θ̇ ⊃ −σ (θ − θ0), θ0 = m_init, c_init, k_init (0 = off)")
    theta_leakage_eta: float = spec(0.0, "1/s", 0.0, 1e3, "σ-modification of the load η: η̇ ⊃ −σ_η (η − eta_init) (0 = off)")
    leakage_model: LeakageModel = dataclasses.field(default=LeakageModel.PRESSURE, metadata={"doc": "valve leakage term: 'pressure' (default) b0·ℓ(p1|p2; p_s, p_atm), the ISO 6358 shape of a centre leak through both paths (paper §2.5 text; keeps a leaky valve's learned deadband off the 2 V bound), or 'constant' b0 (Eq. 9 literally, the paper-literal option); docs/controller.md §11. b0 means a different thing in each, so a calibration is only applied under the model it was learned with"})
    leakage_critical_ratio: float = spec(0.35, "-", 0.0, 1.0, "critical pressure ratio b of the leakage shape ℓ(p) (valve datasheet)", lo_open=True, hi_open=True)
    d_n_init: float = spec(0.45, "V", 0.0, 5.0, "initial d_n (both valves)", lo_open=True)
    d_p_init: float = spec(0.45, "V", 0.0, 5.0, "initial d_p (both valves)", lo_open=True)
    b0_init: float = spec(0.0, "V", -5.0, 5.0, "initial b0 (both valves)")
    d_min: float = spec(0.05, "V", 0.0, 5.0, "projection: lower bound of d_n, d_p", lo_open=True)
    d_max: float = spec(2.0, "V", 0.0, 5.0, "projection: upper bound of d_n, d_p", lo_open=True)
    b0_max: float = spec(1.0, "V", 0.0, 5.0, "projection: |b0| bound")
    m_init: float = spec(0.1, "kg", 0.0, 1e4, "initial θ1 = m", lo_open=True)
    c_init: float = spec(0.0, "N·s/m", -1e6, 1e6, "initial θ2 = c")
    k_init: float = spec(0.0, "N/m", -1e8, 1e8, "initial θ3 = k")
    eta_init: float = spec(0.0, "N", -1e6, 1e6, "initial θ4 = η")
    fc_init: float = spec(0.0, "N", 0.0, 1e6, "initial θ5 = F_c, the Coulomb-friction weight of Y5 = tanh(v/v_c) (0 with ggamma_fc = 0: the paper's controller)")
    fc_velocity_scale: float = spec(5e-3, "m/s", 0.0, 10.0, "velocity scale v_c of the Coulomb regressor Y5 = tanh(v/v_c)", lo_open=True)
    fc_velocity: ThetaRegressor = dataclasses.field(default=ThetaRegressor.DESIRED, metadata={"doc": "velocity of the Coulomb regressor Y5 = tanh(v/v_c) in F_d and in its update: 'desired' ẋ_d (default; no velocity-noise chatter) or 'actual' (the estimated ẋ)"})
    fc_max: float = spec(200.0, "N", 0.0, 1e6, "projection: 0 ≤ F_c ≤ fc_max", lo_open=True)
    m_min: float = spec(0.01, "kg", 0.0, 1e4, "projection: m ≥ m_min > 0", lo_open=True)
    m_max: float = spec(20.0, "kg", 0.0, 1e4, "projection: m ≤ m_max", lo_open=True)
    c_max: float = spec(1000.0, "N·s/m", 0.0, 1e6, "projection: |c| bound")
    k_max: float = spec(1e5, "N/m", 0.0, 1e8, "projection: |k| bound")
    eta_max: float = spec(500.0, "N", 0.0, 1e6, "projection: |η| bound")
    f0: float = spec(110.0, "N", 0.0, 1e5, "minimum chamber force f0 (sets compliance)")
    split_eps: float = spec(20.0, "N", 0.0, 1e5, "smoothing width ε of the force split", lo_open=True)
    supply_pressure: float = spec(620e3, "Pa", 0.0, 5e6, "supply pressure p_s (absolute)", lo_open=True)
    cap_margin: float = spec(20e3, "Pa", 0.0, 5e6, "desired chamber force capped at a_i·(p_s − margin)")
    velocity_cutoff: float = spec(100.0, "Hz", 0.0, 1e6, "Butterworth cut-off of the velocity estimate (0: unfiltered)")
    dfd_method: ForceRateMethod = dataclasses.field(default=ForceRateMethod.MODEL, metadata={"doc": "Ḟ_d in position mode: 'model' (analytic) or 'difference' (filtered)"})
    dfd_cutoff: float = spec(100.0, "Hz", 0.0, 1e6, "Butterworth cut-off of the 'difference' Ḟ_d (0: unfiltered)")
    x_margin: float = spec(5e-3, "m", 0.0, 1.0, "valid x is [−margin, L + margin]")
    p_min: float = spec(0.0, "Pa", 0.0, 1e7, "valid pressure lower bound (absolute)")
    p_max: float = spec(1e6, "Pa", 0.0, 1e7, "valid pressure upper bound (absolute)", lo_open=True)
    adapt_b0: bool = dataclasses.field(default=True, metadata={"doc": "initial flag: adapt b0"})
    adapt_deadband: bool = dataclasses.field(default=True, metadata={"doc": "initial flag: adapt d_n, d_p"})
    adapt_theta: bool = dataclasses.field(default=True, metadata={"doc": "initial flag: adapt Θ"})

    def __post_init__(self) -> None:
        validate(self)
        cls = type(self).__name__
        if isinstance(self.spline_power, bool) or self.spline_power not in _db.POWERS:
            raise ParameterError(f"{cls}.spline_power = {self.spline_power!r}: must be one of {_db.POWERS}")
        if self.d_min >= self.d_max:
            raise ParameterError(f"{cls}.d_min = {self.d_min!r} V: must be below d_max = {self.d_max!r} V")
        for name in ("d_n_init", "d_p_init"):
            v = getattr(self, name)
            if not self.d_min <= v <= self.d_max:
                raise ParameterError(f"{cls}.{name} = {v!r} V: must lie in [d_min, d_max] = [{self.d_min}, {self.d_max}]")
        if abs(self.b0_init) > self.b0_max:
            raise ParameterError(f"{cls}.b0_init = {self.b0_init!r} V: |b0_init| must not exceed b0_max = {self.b0_max!r}")
        if not self.m_min <= self.m_init <= self.m_max:
            raise ParameterError(f"{cls}.m_init = {self.m_init!r} kg: must lie in [m_min, m_max] = [{self.m_min}, {self.m_max}]")
        for name, bound in (("c_init", "c_max"), ("k_init", "k_max"), ("eta_init", "eta_max"), ("fc_init", "fc_max")):
            if abs(getattr(self, name)) > getattr(self, bound):
                raise ParameterError(f"{cls}.{name} = {getattr(self, name)!r}: |{name}| must not exceed {bound} = {getattr(self, bound)!r}")
        if self.cap_margin >= self.supply_pressure:
            raise ParameterError(f"{cls}.cap_margin = {self.cap_margin!r} Pa: must be below supply_pressure")
        if self.p_min >= self.p_max:
            raise ParameterError(f"{cls}.p_min = {self.p_min!r} Pa: must be below p_max = {self.p_max!r} Pa")
        nyq = 0.5 / self.dt
        for name in ("velocity_cutoff", "dfd_cutoff"):
            v = getattr(self, name)
            if v != 0.0 and not v < nyq:
                raise ParameterError(f"{cls}.{name} = {v!r} Hz: must be 0 (off) or below the Nyquist frequency {nyq:g} Hz")


def pack_params(cylinder: CylinderParams, gains: ApcGains, settings: ApcSettings) -> np.ndarray:
    """Pack geometry, gains and settings into the float64 ``params`` array (indices :class:`PA`).

    Raises
    ------
    ParameterError
        If ``f0`` is not below the force cap of either chamber.
    """
    p = np.zeros(N_PARAM)
    a1, a2 = cylinder.area_base, cylinder.area_rod
    p[ApcParam.DT] = settings.dt
    p[ApcParam.A1], p[ApcParam.A2], p[ApcParam.L] = a1, a2, cylinder.stroke
    p[ApcParam.V01], p[ApcParam.V02] = cylinder.dead_volume_base, cylinder.dead_volume_rod
    p[ApcParam.F_ATM] = atmospheric_force(a1, a2, P_ATM)
    p[ApcParam.GF], p[ApcParam.GV], p[ApcParam.GFD], p[ApcParam.GS] = gains.g_f, gains.g_v, gains.g_fd, gains.g_s
    p[ApcParam.K], p[ApcParam.LAM] = gains.k, gains.lam
    p[ApcParam.GPSI_B0], p[ApcParam.GPSI_DN], p[ApcParam.GPSI_DP] = gains.gpsi_b0, gains.gpsi_dn, gains.gpsi_dp
    p[ApcParam.GG_M], p[ApcParam.GG_C], p[ApcParam.GG_K], p[ApcParam.GG_ETA] = gains.ggamma_m, gains.ggamma_c, gains.ggamma_k, gains.ggamma_eta
    p[ApcParam.POWER] = settings.spline_power
    p[ApcParam.REGRESSOR] = _CODES[settings.regressor]
    p[ApcParam.D_MIN], p[ApcParam.D_MAX], p[ApcParam.B0_MAX] = settings.d_min, settings.d_max, settings.b0_max
    p[ApcParam.M_MIN], p[ApcParam.M_MAX] = settings.m_min, settings.m_max
    p[ApcParam.C_MAX], p[ApcParam.K_MAX], p[ApcParam.ETA_MAX] = settings.c_max, settings.k_max, settings.eta_max
    p[ApcParam.F0], p[ApcParam.EPS] = settings.f0, settings.split_eps
    p_cap = settings.supply_pressure - settings.cap_margin
    p[ApcParam.F1_MAX], p[ApcParam.F2_MAX] = a1 * p_cap, a2 * p_cap
    if settings.f0 >= min(p[ApcParam.F1_MAX], p[ApcParam.F2_MAX]):
        raise ParameterError(
            f"ApcSettings.f0 = {settings.f0!r} N: must be below the chamber force caps "
            f"({p[ApcParam.F1_MAX]:.1f} N, {p[ApcParam.F2_MAX]:.1f} N) set by supply_pressure − cap_margin"
        )
    p[ApcParam.X_MARGIN], p[ApcParam.P_MIN], p[ApcParam.P_MAX] = settings.x_margin, settings.p_min, settings.p_max
    p[ApcParam.VF_B0:ApcParam.VF_A2 + 1] = butter2_lowpass(settings.velocity_cutoff, 1.0 / settings.dt)
    p[ApcParam.DF_B0:ApcParam.DF_A2 + 1] = butter2_lowpass(settings.dfd_cutoff, 1.0 / settings.dt)
    p[ApcParam.U_MIN], p[ApcParam.U_MAX] = 0.0, 10.0
    p[ApcParam.DFD_METHOD] = _CODES[settings.dfd_method]
    p[ApcParam.DB_REG_AT] = _CODES[settings.regressor_at]
    p[ApcParam.DB_DEADZONE] = settings.deadband_deadzone
    p[ApcParam.TH_REG] = _CODES[settings.theta_regressor]
    p[ApcParam.TH_DEADZONE] = settings.theta_deadzone
    p[ApcParam.TH_LEAK] = settings.theta_leakage
    p[ApcParam.TH_LEAK_ETA] = settings.theta_leakage_eta
    p[ApcParam.TH0_M], p[ApcParam.TH0_C] = settings.m_init, settings.c_init
    p[ApcParam.TH0_K], p[ApcParam.TH0_ETA] = settings.k_init, settings.eta_init
    p[ApcParam.LEAK_MODEL] = _CODES[settings.leakage_model]
    p[ApcParam.LEAK_B] = settings.leakage_critical_ratio
    p[ApcParam.LEAK_PR_LAM], p[ApcParam.LEAK_INV_1MB], _, p[ApcParam.LEAK_LAM_SLOPE] = flow_constants(
        settings.leakage_critical_ratio, 0.5)
    p[ApcParam.P_SUPPLY] = settings.supply_pressure
    p[ApcParam.GG_FC] = gains.ggamma_fc
    p[ApcParam.FC_VC] = settings.fc_velocity_scale
    p[ApcParam.FC_MAX] = settings.fc_max
    p[ApcParam.FC_REG] = _CODES[settings.fc_velocity]
    return p


def init_state(settings: ApcSettings) -> np.ndarray:
    """Fresh controller state: initial estimates and flags from ``settings``, filters to re-initialise."""
    s = np.zeros(N_STATE)
    for b0, dn, dp in ((ApcState.B0_1, ApcState.DN_1, ApcState.DP_1), (ApcState.B0_2, ApcState.DN_2, ApcState.DP_2)):
        s[b0], s[dn], s[dp] = settings.b0_init, settings.d_n_init, settings.d_p_init
    s[ApcState.TH_M], s[ApcState.TH_C], s[ApcState.TH_K], s[ApcState.TH_ETA] = settings.m_init, settings.c_init, settings.k_init, settings.eta_init
    s[ApcState.TH_FC] = settings.fc_init
    s[ApcState.MODE] = MODE_POSITION
    s[ApcState.ADAPT_B0] = float(settings.adapt_b0)
    s[ApcState.ADAPT_DB] = float(settings.adapt_deadband)
    s[ApcState.ADAPT_THETA] = float(settings.adapt_theta)
    s[ApcState.INIT] = 1.0
    s[ApcState.REGION1] = s[ApcState.REGION2] = -1.0
    return s
