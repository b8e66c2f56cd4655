"""The complete adaptive pneumatic controller (paper §2, with DESIGN §4 corrections).

Kernel contract (docs/architecture.md)::

    apc_step(state, params, meas, ref, out) -> None

``state`` (float64[N_STATE], indices :class:`ST`) holds the adapted estimates
(``b0, d_n, d_p`` per valve, ``Θ``), the run-time flags (mode, adapt_b0, adapt_deadband,
adapt_theta), filter memories and diagnostics. ``params`` (float64[N_PARAM], indices
:class:`PA`) is packed from :class:`~pneuservo.plant.cylinder.CylinderParams`,
:class:`ApcGains` and :class:`ApcSettings` by :func:`pack_params`. ``meas`` uses
:class:`pneuservo.signals.M`, ``ref`` :class:`pneuservo.signals.R`; ``out`` receives the two
valve voltages (0-10 V, 5 V = centre).

One sample, all signals at ``t_k`` (forward Euler for every adaptation law):

1. validate the measurement (and the reference entries of the active mode); on failure
   write the safe command (both valves 5 V: spool centred, chambers hold their air),
   raise the fault flag, count it, and leave every adapted quantity untouched;
2. velocity: backward difference of ``x`` through a 2nd-order Butterworth (§3);
3. position mode: ``s, w`` (Eq. 3-4), ``F_d = YΘ − K s`` (Eq. 21), ``Ḟ_d`` by a filtered
   backward difference; force split (DESIGN §4.7) and caps;
4. force loop per chamber (Eq. 24), exact deadband inverse (Eq. 16), ``u = 5 V + u_model``
   saturated to [0, 10] V;
5. adaptation (Eq. 27/29), each paused while its conditions fail (see
   docs/controller.md §6): a valve's ``B`` while that valve saturates; ``Θ`` while either
   valve saturates or a desired chamber force is capped.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np

from ..constants import GAMMA_AIR, P_ATM, R_AIR
from ..params import ParameterError, spec, to_dict, validate
from ..plant.cylinder import CylinderParams
from ..signals import Meas, N_MEAS, N_REF, Ref
from . import adaptive_model as _am
from . import deadband as _db
from . import filters as _flt
from . import force_split as _fs

__all__ = [
    "ST",
    "PA",
    "LT",
    "MODE_POSITION",
    "MODE_NET_FORCE",
    "MODE_CHAMBER_FORCE",
    "DFD_MODEL",
    "DFD_DIFFERENCE",
    "FAULT_MEAS_NONFINITE",
    "FAULT_X_RANGE",
    "FAULT_P_RANGE",
    "FAULT_REF_NONFINITE",
    "FAULT_INTERNAL",
    "SAFE_COMMAND",
    "N_STATE",
    "N_PARAM",
    "N_TRUTH",
    "ApcGains",
    "ApcSettings",
    "pack_params",
    "init_state",
    "apc_step",
    "apc_lyapunov",
    "AdaptiveController",
]

#: Operating modes (state ``ST.MODE``).
MODE_POSITION = 0       #: R.X_D, R.V_D, R.A_D given; compliance via f0
MODE_NET_FORCE = 1      #: R.FN_D, R.DFN_D given; split with f0
MODE_CHAMBER_FORCE = 2  #: R.F1_D, R.F2_D, R.DF1_D, R.DF2_D given

#: Fault code bits (state ``ST.FAULT_CODE`` of the last faulty sample).
FAULT_MEAS_NONFINITE = 1
FAULT_X_RANGE = 2
FAULT_P_RANGE = 4
FAULT_REF_NONFINITE = 8
FAULT_INTERNAL = 16

#: Ways of obtaining Ḟ_d in position mode (``ApcSettings.dfd_method``).
DFD_MODEL = 0       #: analytic Θ̂·Ẏ − K ṡ with ẍ from the adapted model and measured forces
DFD_DIFFERENCE = 1  #: backward difference of F_d through the Butterworth biquad

#: Safe command, V: both spools centred (overlap closes both chambers; only leakage flows).
SAFE_COMMAND = 5.0


class ApcState(IntEnum):
    """Controller state vector indices."""

    # adapted estimates (the only quantities the update laws change)
    B0_1 = 0     #: leakage offset b0 of valve 1, V-equivalent
    DN_1 = 1     #: negative deadband boundary d_n of valve 1, V
    DP_1 = 2     #: positive deadband boundary d_p of valve 1, V
    B0_2 = 3     #: b0 of valve 2
    DN_2 = 4     #: d_n of valve 2
    DP_2 = 5     #: d_p of valve 2
    TH_M = 6     #: θ1 = m, kg
    TH_C = 7     #: θ2 = c, N·s/m
    TH_K = 8     #: θ3 = k, N/m
    TH_ETA = 9   #: θ4 = η (external load, without f_atm), N
    # run-time flags (0/1 or mode code)
    MODE = 10
    ADAPT_B0 = 11
    ADAPT_DB = 12
    ADAPT_THETA = 13
    # filter memories
    INIT = 14    #: 1 → next valid sample re-initialises the filters
    X_PREV = 15
    VF_Z1 = 16
    VF_Z2 = 17
    FD_PREV = 18
    DF_Z1 = 19
    DF_Z2 = 20
    # diagnostics of the last sample
    V_EST = 21   #: velocity estimate, m/s
    S = 22       #: sliding surface s, m/s
    XT = 23      #: position error x̃, m
    V_D = 24     #: desired velocity used, m/s
    FD = 25      #: desired net force F_d, N
    DFD = 26     #: Ḟ_d, N/s
    F1_D = 27
    F2_D = 28
    DF1_D = 29
    DF2_D = 30
    F1_ERR = 31  #: f̃1 = f1 − f1_d, N
    F2_ERR = 32
    MD1 = 33     #: desired flow valve 1, V-equivalent
    MD2 = 34
    U1_RAW = 35  #: 5 V + model inverse, before saturation, V
    U2_RAW = 36
    REGION1 = 37
    REGION2 = 38
    SAT1 = 39
    SAT2 = 40
    SAT1_COUNT = 41
    SAT2_COUNT = 42
    CAP1 = 43
    CAP2 = 44
    CAP1_COUNT = 45
    CAP2_COUNT = 46
    FAULT = 47
    FAULT_COUNT = 48
    FAULT_CODE = 49
    STEPS = 50
    T_LAST = 51


N_STATE = len(ApcState)


class ApcParam(IntEnum):
    """Controller parameter vector indices (packed by :func:`pack_params`)."""

    DT = 0
    A1 = 1
    A2 = 2
    L = 3
    V01 = 4
    V02 = 5
    F_ATM = 6
    GF = 7
    GV = 8
    GFD = 9
    GS = 10
    K = 11
    LAM = 12
    GPSI_B0 = 13
    GPSI_DN = 14
    GPSI_DP = 15
    GG_M = 16
    GG_C = 17
    GG_K = 18
    GG_ETA = 19
    POWER = 20
    REGRESSOR = 21
    D_MIN = 22
    D_MAX = 23
    B0_MAX = 24
    M_MIN = 25
    M_MAX = 26
    C_MAX = 27
    K_MAX = 28
    ETA_MAX = 29
    F0 = 30
    EPS = 31
    F1_MAX = 32
    F2_MAX = 33
    X_MARGIN = 34
    P_MIN = 35
    P_MAX = 36
    VF_B0 = 37
    VF_B1 = 38
    VF_B2 = 39
    VF_A1 = 40
    VF_A2 = 41
    DF_B0 = 42
    DF_B1 = 43
    DF_B2 = 44
    DF_A1 = 45
    DF_A2 = 46
    U_MIN = 47
    U_MAX = 48
    DFD_METHOD = 49
    DB_REG_AT = 50   #: 0: deadband regressor at the command (Eq. 29 literally); 1: at the feed-forward flow
    DB_DEADZONE = 51  #: no d_n, d_p adaptation while |f̃| is below this, N
    TH_REG = 52      #: Θ update regressor: 0 Y = [ẇ, ẋ, x, 1] (Eq. 27); 1 Y_d = [ẍ_d, ẋ_d, x_d, 1]
    TH_DEADZONE = 53  #: continuous dead zone on s in the Θ update, m/s
    TH_LEAK = 54     #: σ-modification leakage rate of m, c, k towards Θ0, 1/s
    TH0_M = 55       #: a-priori Θ0 (the initial values): m, kg
    TH0_C = 56
    TH0_K = 57
    TH0_ETA = 58
    TH_LEAK_ETA = 59  #: σ-modification leakage rate of η towards η0, 1/s
    LEAK_MODEL = 60  #: valve leakage b0: 0 constant (Eq. 9); 1 b0·ℓ(p) with the pressure shape ℓ (docs/controller.md §11)
    LEAK_B = 61      #: critical pressure ratio of the leakage shape ℓ(p), -
    P_SUPPLY = 62    #: supply pressure of the leakage shape, Pa absolute


N_PARAM = len(ApcParam)


class LyapunovTruth(IntEnum):
    """Indices of the ``truth`` vector for :func:`apc_lyapunov` (test and analysis use)."""

    M = 0       #: true mass, kg
    C = 1       #: true θ2
    K = 2       #: true θ3
    ETA = 3     #: true θ4
    B0_1 = 4
    DN_1 = 5
    DP_1 = 6
    B0_2 = 7
    DN_2 = 8
    DP_2 = 9
    V = 10      #: true velocity, m/s (NaN: use the controller's estimate)


N_TRUTH = len(LyapunovTruth)

# --------------------------------------------------------------------------- parameters

_GRT_DEFAULT = GAMMA_AIR * R_AIR * 293.15 * 0.003  # γ R T K_q, N·m/(s·V): defaults below


@dataclass(frozen=True)
class ApcGains:
    """Controller gains in SI units (paper Eq. 21-24, 27, 31; docs/controller.md §3).

    The force-loop gains absorb the valve flow gain ``K_q`` (kg/(s·V)) because the deadband
    model works in volt-equivalents: ideally ``G_fd = 1/(γ R T K_q)``, ``G_v = γ·G_fd``,
    ``G_f = g·G_fd`` (``g`` the force-error decay rate, 1/s) and ``G_s = G_fd/Ω``.
    Defaults: the result of :func:`pneuservo.control.tuning.tune_apc` (paper §2.8 order) on the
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


_REGRESSORS = {"sensitivity": _db.REG_SENSITIVITY, "paper": _db.REG_PAPER}
_DFD_METHODS = {"model": DFD_MODEL, "difference": DFD_DIFFERENCE}
_DB_REG_AT = {"command": 0, "feedforward": 1}
_THETA_REGRESSORS = {"actual": 0, "desired": 1}
_LEAKAGE_MODELS = {"constant": 0, "pressure": 1}


@dataclass(frozen=True)
class ApcSettings:
    """Non-gain settings: timing, deadband model, projection bounds, force split, safety limits."""

    dt: float = spec(1e-3, "s", 0.0, 1.0, "control period T", lo_open=True)
    spline_power: int = spec(5, "-", 3, 9, "odd spline power n of Eq. 9 (3, 5, 7, 9)")
    regressor: str = dataclasses.field(default="sensitivity", metadata={"doc": "deadband update regressor: 'sensitivity' or 'paper'"})
    regressor_at: str = dataclasses.field(default="command", metadata={"doc": "deadband regressor and region evaluated at the 'command' (default, Eq. 29) or at the 'feedforward' flow (no force-error feedback; docs/controller.md §5)"})
    deadband_deadzone: float = spec(3.0, "N", 0.0, 1e4, "no d_n, d_p adaptation while |f̃| is below this (robust dead zone; 0 = off)")
    theta_regressor: str = dataclasses.field(default="desired", metadata={"doc": "Θ update regressor: 'actual' Y = [ẇ, ẋ, x, 1] (Eq. 27) or 'desired' Y_d = [ẍ_d, ẋ_d, x_d, 1] (Sadegh–Horowitz; no velocity-error term, docs/controller.md §10); F_d always uses Y (Eq. 21)"})
    theta_deadzone: float = spec(0.0, "m/s", 0.0, 1e3, "continuous dead zone on s in the Θ update: s_Δ = s − s0·sat(s/s0) (0 = off)")
    theta_leakage: float = spec(0.2, "1/s", 0.0, 1e3, "σ-modification of m, c, k: θ̇ ⊃ −σ (θ − θ0), θ0 = m_init, c_init, k_init (0 = off)")
    theta_leakage_eta: float = spec(0.0, "1/s", 0.0, 1e3, "σ-modification of the load η: η̇ ⊃ −σ_η (η − eta_init) (0 = off)")
    leakage_model: str = dataclasses.field(default="pressure", metadata={"doc": "valve leakage term: 'pressure' (default) b0·ℓ(p1|p2; p_s, p_atm), the ISO 6358 shape of a centre leak through both paths (paper §2.5 text; keeps a leaky valve's learned deadband off the 2 V bound), or 'constant' b0 (Eq. 9 literally, the paper-literal option); docs/controller.md §11. b0 means a different thing in each, so a calibration is only applied under the model it was learned with"})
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
    dfd_method: str = dataclasses.field(default="model", metadata={"doc": "Ḟ_d in position mode: 'model' (analytic) or 'difference' (filtered)"})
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
        if self.spline_power not in _db.POWERS or isinstance(self.spline_power, bool):
            raise ParameterError(f"{cls}.spline_power = {self.spline_power!r}: must be one of {_db.POWERS}")
        if self.regressor not in _REGRESSORS:
            raise ParameterError(f"{cls}.regressor = {self.regressor!r}: allowed values are {', '.join(map(repr, _REGRESSORS))}")
        if self.regressor_at not in _DB_REG_AT:
            raise ParameterError(f"{cls}.regressor_at = {self.regressor_at!r}: allowed values are {', '.join(map(repr, _DB_REG_AT))}")
        if self.theta_regressor not in _THETA_REGRESSORS:
            raise ParameterError(f"{cls}.theta_regressor = {self.theta_regressor!r}: allowed values are {', '.join(map(repr, _THETA_REGRESSORS))}")
        if self.leakage_model not in _LEAKAGE_MODELS:
            raise ParameterError(f"{cls}.leakage_model = {self.leakage_model!r}: allowed values are {', '.join(map(repr, _LEAKAGE_MODELS))}")
        if self.dfd_method not in _DFD_METHODS:
            raise ParameterError(f"{cls}.dfd_method = {self.dfd_method!r}: allowed values are {', '.join(map(repr, _DFD_METHODS))}")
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
        for name, bound in (("c_init", "c_max"), ("k_init", "k_max"), ("eta_init", "eta_max")):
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
    p[ApcParam.F_ATM] = P_ATM * (a1 - a2)
    p[ApcParam.GF], p[ApcParam.GV], p[ApcParam.GFD], p[ApcParam.GS] = gains.g_f, gains.g_v, gains.g_fd, gains.g_s
    p[ApcParam.K], p[ApcParam.LAM] = gains.k, gains.lam
    p[ApcParam.GPSI_B0], p[ApcParam.GPSI_DN], p[ApcParam.GPSI_DP] = gains.gpsi_b0, gains.gpsi_dn, gains.gpsi_dp
    p[ApcParam.GG_M], p[ApcParam.GG_C], p[ApcParam.GG_K], p[ApcParam.GG_ETA] = gains.ggamma_m, gains.ggamma_c, gains.ggamma_k, gains.ggamma_eta
    p[ApcParam.POWER] = settings.spline_power
    p[ApcParam.REGRESSOR] = _REGRESSORS[settings.regressor]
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
    p[ApcParam.VF_B0:ApcParam.VF_A2 + 1] = _flt.butter_lowpass(settings.velocity_cutoff, settings.dt)
    p[ApcParam.DF_B0:ApcParam.DF_A2 + 1] = _flt.butter_lowpass(settings.dfd_cutoff, settings.dt)
    p[ApcParam.U_MIN], p[ApcParam.U_MAX] = 0.0, 10.0
    p[ApcParam.DFD_METHOD] = _DFD_METHODS[settings.dfd_method]
    p[ApcParam.DB_REG_AT] = _DB_REG_AT[settings.regressor_at]
    p[ApcParam.DB_DEADZONE] = settings.deadband_deadzone
    p[ApcParam.TH_REG] = _THETA_REGRESSORS[settings.theta_regressor]
    p[ApcParam.TH_DEADZONE] = settings.theta_deadzone
    p[ApcParam.TH_LEAK] = settings.theta_leakage
    p[ApcParam.TH_LEAK_ETA] = settings.theta_leakage_eta
    p[ApcParam.TH0_M], p[ApcParam.TH0_C] = settings.m_init, settings.c_init
    p[ApcParam.TH0_K], p[ApcParam.TH0_ETA] = settings.k_init, settings.eta_init
    p[ApcParam.LEAK_MODEL] = _LEAKAGE_MODELS[settings.leakage_model]
    p[ApcParam.LEAK_B] = settings.leakage_critical_ratio
    p[ApcParam.P_SUPPLY] = settings.supply_pressure
    return p


def init_state(settings: ApcSettings) -> np.ndarray:
    """Fresh controller state: initial estimates and flags from ``settings``, filters to re-initialise."""
    s = np.zeros(N_STATE)
    for b0, dn, dp in ((ApcState.B0_1, ApcState.DN_1, ApcState.DP_1), (ApcState.B0_2, ApcState.DN_2, ApcState.DP_2)):
        s[b0], s[dn], s[dp] = settings.b0_init, settings.d_n_init, settings.d_p_init
    s[ApcState.TH_M], s[ApcState.TH_C], s[ApcState.TH_K], s[ApcState.TH_ETA] = settings.m_init, settings.c_init, settings.k_init, settings.eta_init
    s[ApcState.MODE] = MODE_POSITION
    s[ApcState.ADAPT_B0] = float(settings.adapt_b0)
    s[ApcState.ADAPT_DB] = float(settings.adapt_deadband)
    s[ApcState.ADAPT_THETA] = float(settings.adapt_theta)
    s[ApcState.INIT] = 1.0
    s[ApcState.REGION1] = s[ApcState.REGION2] = -1.0
    return s


# --------------------------------------------------------------------------- kernels
# Compile options (docs/performance.md): the helpers here and in adaptive_model, deadband,
# filters and force_split are ``forceinline=True`` (LLVM alwaysinline; each typed and compiled
# once) and every kernel apc_step reaches is compiled with ``_nrt=False``: none allocates (scalars
# in, scalars or tuples of scalars out, writes only into the caller's arrays), and without it
# apc_step brackets its array uses and calls with NRT_incref/decref (≈ 80 ns of ≈ 170 ns per
# step). ``_nrt`` is a private Numba option, checked on numba 0.68.1: re-check on upgrades; a
# kernel that allocates (np.empty, array-returning) cannot take it. ``error_model="numpy"`` on
# apc_step only: its divisors (dt, a1, a2, chamber volumes V0i + ai·x, m̂ ≥ m_min) are validated
# positive; the helpers keep Python's zero-division checks (their public wrappers take raw floats).


@numba.njit(cache=True, forceinline=True, _nrt=False)
def _safe(state, out, code):
    """Safe command and fault bookkeeping; adapted estimates are not touched."""
    out[0] = SAFE_COMMAND
    out[1] = SAFE_COMMAND
    state[ApcState.FAULT] = 1.0
    state[ApcState.FAULT_COUNT] += 1.0
    state[ApcState.FAULT_CODE] = code
    state[ApcState.INIT] = 1.0  # filters restart from the next valid sample
    state[ApcState.SAT1] = 0.0
    state[ApcState.SAT2] = 0.0


@numba.njit(cache=True, forceinline=True, _nrt=False)
def _check(state, params, meas, ref):
    """Fault code (0 = valid) of this sample's measurement and active reference."""
    t = meas[Meas.T]
    x = meas[Meas.X]
    p1 = meas[Meas.P1]
    p2 = meas[Meas.P2]
    if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)):
        return FAULT_MEAS_NONFINITE
    code = 0
    mg = params[ApcParam.X_MARGIN]
    if x < -mg or x > params[ApcParam.L] + mg:
        code |= FAULT_X_RANGE
    if p1 < params[ApcParam.P_MIN] or p1 > params[ApcParam.P_MAX] or p2 < params[ApcParam.P_MIN] or p2 > params[ApcParam.P_MAX]:
        code |= FAULT_P_RANGE
    mode = int(state[ApcState.MODE])
    if mode == MODE_POSITION:
        ok = math.isfinite(ref[Ref.X_D]) and math.isfinite(ref[Ref.V_D]) and math.isfinite(ref[Ref.A_D])
    elif mode == MODE_NET_FORCE:
        ok = math.isfinite(ref[Ref.FN_D]) and math.isfinite(ref[Ref.DFN_D])
    else:
        ok = (math.isfinite(ref[Ref.F1_D]) and math.isfinite(ref[Ref.F2_D])
              and math.isfinite(ref[Ref.DF1_D]) and math.isfinite(ref[Ref.DF2_D]))
    if not ok:
        code |= FAULT_REF_NONFINITE
    return code


@numba.njit(cache=True, error_model="numpy", _nrt=False)
def apc_step(state, params, meas, ref, out):
    """One 1 kHz sample of the adaptive pneumatic controller (see module docstring).

    Parameters
    ----------
    state : float64[N_STATE]
        Controller state (indices :class:`ST`), updated in place.
    params : float64[N_PARAM]
        Packed parameters (indices :class:`PA`).
    meas : float64[4]
        ``M.T`` s, ``M.X`` m, ``M.P1``, ``M.P2`` Pa absolute.
    ref : float64[N_REF]
        Reference (indices :class:`pneuservo.signals.R`); entries of the active mode are used.
    out : float64[2]
        Receives the valve voltages u1, u2 in [0, 10] V.

    Notes
    -----
    Paper Eq. 1-4, 7, 16, 21, 24, 27, 29 with DESIGN §4 corrections; forward-Euler
    discretisation of the update laws with every signal taken at this sample.
    """
    state[ApcState.STEPS] += 1.0
    code = _check(state, params, meas, ref)
    if code != 0:
        _safe(state, out, code)
        return
    dt = params[ApcParam.DT]
    x = meas[Meas.X]
    a1 = params[ApcParam.A1]
    a2 = params[ApcParam.A2]
    f1 = meas[Meas.P1] * a1  # absolute chamber forces (DESIGN §3)
    f2 = meas[Meas.P2] * a2
    mode = int(state[ApcState.MODE])
    init = state[ApcState.INIT] != 0.0

    # velocity estimate: backward difference through the Butterworth biquad
    if init:
        state[ApcState.X_PREV] = x
        state[ApcState.VF_Z1] = 0.0
        state[ApcState.VF_Z2] = 0.0
    v, vz1, vz2 = _flt.biquad_step((x - state[ApcState.X_PREV]) / dt, params[ApcParam.VF_B0], params[ApcParam.VF_B1],
                                   params[ApcParam.VF_B2], params[ApcParam.VF_A1], params[ApcParam.VF_A2],
                                   state[ApcState.VF_Z1], state[ApcState.VF_Z2])

    # chamber volumes from the measured position (clipped to the stroke), volume rates from v
    L = params[ApcParam.L]
    xc = min(max(x, 0.0), L)
    v1 = params[ApcParam.V01] + a1 * xc
    v2 = params[ApcParam.V02] + a2 * (L - xc)

    s = 0.0
    xt = 0.0
    wdot = 0.0
    v_d = 0.0
    dfz1 = state[ApcState.DF_Z1]
    dfz2 = state[ApcState.DF_Z2]
    if mode == MODE_CHAMBER_FORCE:
        f1d = ref[Ref.F1_D]
        f2d = ref[Ref.F2_D]
        df1d = ref[Ref.DF1_D]
        df2d = ref[Ref.DF2_D]
        fd = f1d - f2d - params[ApcParam.F_ATM]
        dfd = df1d - df2d
    else:
        if mode == MODE_POSITION:
            v_d = ref[Ref.V_D]
            s, xt, w, wdot = _am._sliding(x, v, ref[Ref.X_D], v_d, ref[Ref.A_D], params[ApcParam.LAM])
            fd = _am._desired_force(wdot, v, x, state[ApcState.TH_M], state[ApcState.TH_C], state[ApcState.TH_K],
                                    state[ApcState.TH_ETA], params[ApcParam.K], s)
            if params[ApcParam.DFD_METHOD] == DFD_MODEL:
                # Ḟ_d = Θ̂·Ẏ − K ṡ with ẍ from the adapted model and the measured net force
                # (no double differentiation of x, no filter lag); Θ̂̇ and the jerk of x_d neglected
                acc = (f1 - f2 - params[ApcParam.F_ATM] - state[ApcState.TH_C] * v - state[ApcState.TH_K] * x
                       - state[ApcState.TH_ETA]) / state[ApcState.TH_M]
                dfd = _am._desired_force_rate(acc, v, ref[Ref.A_D], v_d, state[ApcState.TH_M], state[ApcState.TH_C],
                                              state[ApcState.TH_K], params[ApcParam.K], params[ApcParam.LAM])
            else:
                if init:
                    dfz1 = 0.0
                    dfz2 = 0.0
                    raw = 0.0
                else:
                    raw = (fd - state[ApcState.FD_PREV]) / dt
                dfd, dfz1, dfz2 = _flt.biquad_step(raw, params[ApcParam.DF_B0], params[ApcParam.DF_B1], params[ApcParam.DF_B2],
                                                   params[ApcParam.DF_A1], params[ApcParam.DF_A2], dfz1, dfz2)
        else:
            fd = ref[Ref.FN_D]
            dfd = ref[Ref.DFN_D]
        f1d, f2d, df1d, df2d = _fs._split(fd, dfd, params[ApcParam.F_ATM], params[ApcParam.F0], params[ApcParam.EPS])
    f1d, df1d, cap1 = _fs._cap(f1d, df1d, params[ApcParam.F1_MAX])
    f2d, df2d, cap2 = _fs._cap(f2d, df2d, params[ApcParam.F2_MAX])

    # force loop per chamber (Eq. 24): v̇1 = a1·v, v̇2 = −a2·v, rod side has +G_s·s
    e1 = f1 - f1d
    e2 = f2 - f2d
    gf = params[ApcParam.GF]
    gv = params[ApcParam.GV]
    gfd = params[ApcParam.GFD]
    gs = params[ApcParam.GS]
    md1 = (v1 / a1) * (-gf * e1 + gv * (a1 * v / v1) * f1 + gfd * df1d - gs * s)
    md2 = (v2 / a2) * (-gf * e2 + gv * (-a2 * v / v2) * f2 + gfd * df2d + gs * s)

    n = int(params[ApcParam.POWER])
    # leakage term: b0 (Eq. 9) or b0·ℓ(p) with the pressure shape of a centre leak (§2.5)
    l1 = 1.0
    l2 = 1.0
    if params[ApcParam.LEAK_MODEL] == 1.0:
        l1 = _db._leak_shape(meas[Meas.P1], params[ApcParam.P_SUPPLY], P_ATM, params[ApcParam.LEAK_B])
        l2 = _db._leak_shape(meas[Meas.P2], params[ApcParam.P_SUPPLY], P_ATM, params[ApcParam.LEAK_B])
    b01 = state[ApcState.B0_1] * l1
    b02 = state[ApcState.B0_2] * l2
    u1m, reg1 = _db._inverse(md1, b01, state[ApcState.DN_1], state[ApcState.DP_1], n)
    u2m, reg2 = _db._inverse(md2, b02, state[ApcState.DN_2], state[ApcState.DP_2], n)
    c1 = SAFE_COMMAND + u1m
    c2 = SAFE_COMMAND + u2m
    if not (math.isfinite(c1) and math.isfinite(c2)):
        _safe(state, out, FAULT_INTERNAL)
        return
    umin = params[ApcParam.U_MIN]
    umax = params[ApcParam.U_MAX]
    sat1 = c1 < umin or c1 > umax
    sat2 = c2 < umin or c2 > umax
    out[0] = min(max(c1, umin), umax)
    out[1] = min(max(c2, umin), umax)

    # adaptation (Eq. 27, 29), forward Euler; gains masked by the run-time flags
    mreg = int(params[ApcParam.REGRESSOR])
    fb0 = state[ApcState.ADAPT_B0]
    fdb = state[ApcState.ADAPT_DB]
    if fb0 != 0.0 or fdb != 0.0:
        gb0 = params[ApcParam.GPSI_B0] * fb0
        gdn = params[ApcParam.GPSI_DN] * fdb
        gdp = params[ApcParam.GPSI_DP] * fdb
        # where the regressor is evaluated: at the command (Eq. 29 literally) or at the
        # feed-forward part of the desired flow (no force-error feedback): a regressor that
        # depends on the noisy f̃ through the command correlates with f̃ and makes d drift
        # up in proportion to the variance of f̃ (docs/controller.md §5)
        ua1, ra1, ua2, ra2 = u1m, reg1, u2m, reg2
        if params[ApcParam.DB_REG_AT] == 1.0:
            mf1 = (v1 / a1) * (gv * (a1 * v / v1) * f1 + gfd * df1d)
            mf2 = (v2 / a2) * (gv * (-a2 * v / v2) * f2 + gfd * df2d)
            ua1, ra1 = _db._inverse(mf1, b01, state[ApcState.DN_1], state[ApcState.DP_1], n)
            ua2, ra2 = _db._inverse(mf2, b02, state[ApcState.DN_2], state[ApcState.DP_2], n)
        dz = params[ApcParam.DB_DEADZONE]
        if not sat1:
            g1 = 0.0 if abs(e1) < dz else 1.0
            state[ApcState.B0_1], state[ApcState.DN_1], state[ApcState.DP_1] = _db._update_shaped(
                state[ApcState.B0_1], state[ApcState.DN_1], state[ApcState.DP_1], ua1, ra1, e1, a1 / v1, gb0, gdn * g1, gdp * g1,
                dt, n, mreg, params[ApcParam.B0_MAX], params[ApcParam.D_MIN], params[ApcParam.D_MAX], l1)
        if not sat2:
            g2 = 0.0 if abs(e2) < dz else 1.0
            state[ApcState.B0_2], state[ApcState.DN_2], state[ApcState.DP_2] = _db._update_shaped(
                state[ApcState.B0_2], state[ApcState.DN_2], state[ApcState.DP_2], ua2, ra2, e2, a2 / v2, gb0, gdn * g2, gdp * g2,
                dt, n, mreg, params[ApcParam.B0_MAX], params[ApcParam.D_MIN], params[ApcParam.D_MAX], l2)
    if (mode == MODE_POSITION and state[ApcState.ADAPT_THETA] != 0.0
            and not (sat1 or sat2) and cap1 == 0 and cap2 == 0):
        cmax = params[ApcParam.C_MAX]
        kmax = params[ApcParam.K_MAX]
        # update regressor: Y = [ẇ, ẋ, x] (Eq. 27) or Y_d = [ẍ_d, ẋ_d, x_d] (no −Λ(ẋ − ẋ_d)·s term,
        # whose square drives m̂ up under any velocity error); robust dead zone on s; σ-leakage
        if params[ApcParam.TH_REG] == 1.0:
            y1, y2, y3 = ref[Ref.A_D], v_d, ref[Ref.X_D]
        else:
            y1, y2, y3 = wdot, v, x
        sa = _am._deadzone(s, params[ApcParam.TH_DEADZONE])
        state[ApcState.TH_M], state[ApcState.TH_C], state[ApcState.TH_K], state[ApcState.TH_ETA] = _am._theta_update_robust(
            state[ApcState.TH_M], state[ApcState.TH_C], state[ApcState.TH_K], state[ApcState.TH_ETA], y1, y2, y3, sa,
            params[ApcParam.GG_M], params[ApcParam.GG_C], params[ApcParam.GG_K], params[ApcParam.GG_ETA], dt,
            params[ApcParam.M_MIN], params[ApcParam.M_MAX], -cmax, cmax, -kmax, kmax, params[ApcParam.ETA_MAX],
            params[ApcParam.TH_LEAK], params[ApcParam.TH_LEAK_ETA], params[ApcParam.TH0_M], params[ApcParam.TH0_C], params[ApcParam.TH0_K], params[ApcParam.TH0_ETA])

    # memories and diagnostics
    state[ApcState.INIT] = 0.0
    state[ApcState.X_PREV] = x
    state[ApcState.VF_Z1] = vz1
    state[ApcState.VF_Z2] = vz2
    state[ApcState.FD_PREV] = fd
    state[ApcState.DF_Z1] = dfz1
    state[ApcState.DF_Z2] = dfz2
    state[ApcState.V_EST] = v
    state[ApcState.S] = s
    state[ApcState.XT] = xt
    state[ApcState.V_D] = v_d
    state[ApcState.FD] = fd
    state[ApcState.DFD] = dfd
    state[ApcState.F1_D] = f1d
    state[ApcState.F2_D] = f2d
    state[ApcState.DF1_D] = df1d
    state[ApcState.DF2_D] = df2d
    state[ApcState.F1_ERR] = e1
    state[ApcState.F2_ERR] = e2
    state[ApcState.MD1] = md1
    state[ApcState.MD2] = md2
    state[ApcState.U1_RAW] = c1
    state[ApcState.U2_RAW] = c2
    state[ApcState.REGION1] = reg1
    state[ApcState.REGION2] = reg2
    state[ApcState.SAT1] = 1.0 if sat1 else 0.0
    state[ApcState.SAT2] = 1.0 if sat2 else 0.0
    if sat1:
        state[ApcState.SAT1_COUNT] += 1.0
    if sat2:
        state[ApcState.SAT2_COUNT] += 1.0
    state[ApcState.CAP1] = cap1
    state[ApcState.CAP2] = cap2
    state[ApcState.CAP1_COUNT] += cap1
    state[ApcState.CAP2_COUNT] += cap2
    state[ApcState.FAULT] = 0.0
    state[ApcState.T_LAST] = meas[Meas.T]


@numba.njit(cache=True)
def apc_lyapunov(state, params, truth):
    """Lyapunov candidate V of Eq. 17 at the last valid sample, J-equivalent.

    ``V = ½ m s² + Λ K x̃² + ½ Θ̃ᵀΓΘ̃ + ½Ω(f̃1² + f̃2²) + ½ B̃1ᵀΨB̃1 + ½ B̃2ᵀΨB̃2``

    with the weights implied by the gains for an ideal plant (Eq. 23, 27):
    ``Ω = G_fd/G_s``, ``Γ = G_Γ⁻¹``, ``Ψ = (G_s G_Ψ)⁻¹`` entrywise (the flow in
    volt-equivalents absorbs ``K_q``, so ``1/G_s = Ω γ R T K_q``). Entries with a zero
    gain are omitted (their estimate is frozen). Requires ``G_s > 0``.

    Parameters
    ----------
    truth : float64[N_TRUTH]
        True plant values (indices :class:`LT`); ``truth[LT.V]`` the true velocity or NaN.
    """
    v = truth[LyapunovTruth.V]
    if not math.isfinite(v):
        v = state[ApcState.V_EST]
    lam = params[ApcParam.LAM]
    xt = state[ApcState.XT]
    s = (v - state[ApcState.V_D]) + lam * xt
    if int(state[ApcState.MODE]) != MODE_POSITION:
        s = 0.0
        xt = 0.0
    gs = params[ApcParam.GS]
    omega = params[ApcParam.GFD] / gs
    val = 0.5 * truth[LyapunovTruth.M] * s * s + lam * params[ApcParam.K] * xt * xt
    val += 0.5 * omega * (state[ApcState.F1_ERR] ** 2 + state[ApcState.F2_ERR] ** 2)
    for i in range(4):
        g = params[ApcParam.GG_M + i]
        if g > 0.0:
            d = state[ApcState.TH_M + i] - truth[LyapunovTruth.M + i]
            val += 0.5 * d * d / g
    for valve in range(2):
        for j in range(3):
            g = params[ApcParam.GPSI_B0 + j]
            if g > 0.0:
                d = state[ApcState.B0_1 + 3 * valve + j] - truth[LyapunovTruth.B0_1 + 3 * valve + j]
                val += 0.5 * d * d / (gs * g)
    return val


# --------------------------------------------------------------------------- Python API

# plain ints for the hot path (IntEnum attribute access costs ~50 ns each)
_I_T, _I_X, _I_P1, _I_P2 = int(Meas.T), int(Meas.X), int(Meas.P1), int(Meas.P2)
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


class AdaptiveController:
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
        self._meas = np.zeros(N_MEAS)
        self._ref = np.zeros(N_REF)
        self._out = np.full(2, SAFE_COMMAND)
        self._kernel = apc_step
        # compile (or load from cache) now, not on the first real-time sample
        self._kernel(init_state(self.settings), self.params, np.array([0.0, 0.5 * self.cylinder.stroke, 3e5, 3e5]),
                     np.zeros(N_REF), np.zeros(2))

    # ------------------------------------------------------------------ stepping
    def reset(self, keep_deadband: bool = False) -> None:
        """Re-initialise state, filters, flags and diagnostics from the settings.

        ``keep_deadband=True`` keeps the current deadband estimates (e.g. a loaded calibration).
        """
        db = self.state[ApcState.B0_1:ApcState.DP_2 + 1].copy()
        self.state[:] = init_state(self.settings)
        if keep_deadband:
            self.state[ApcState.B0_1:ApcState.DP_2 + 1] = db

    def _measure(self, t: float, x: float, p1: float, p2: float) -> np.ndarray:
        """Fill the preallocated measurement vector (layout :class:`M`)."""
        m = self._meas
        m[0] = t
        m[1] = x
        m[2] = p1
        m[3] = p2
        return m

    def step(self, t: float, x: float, p1: float, p2: float, x_d: float, v_d: float = 0.0,
             a_d: float = 0.0) -> tuple[float, float]:
        """Position mode: one sample → valve voltages ``(u1, u2)`` in V.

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
        m = self._measure(t, x, p1, p2)
        r = self._ref
        r[_I_XD] = x_d
        r[_I_VD] = v_d
        r[_I_AD] = a_d
        self.state[_I_MODE] = 0.0
        self._kernel(self.state, self.params, m, r, self._out)
        o = self._out
        return o[0], o[1]

    def step_force(self, t: float, x: float, p1: float, p2: float, f1_d: float, f2_d: float,
                   df1_d: float = 0.0, df2_d: float = 0.0) -> tuple[float, float]:
        """Chamber-force mode: desired absolute chamber forces (N) and rates (N/s) → ``(u1, u2)``."""
        m = self._measure(t, x, p1, p2)
        r = self._ref
        r[_I_F1] = f1_d
        r[_I_F2] = f2_d
        r[_I_DF1] = df1_d
        r[_I_DF2] = df2_d
        self.state[_I_MODE] = 2.0
        self._kernel(self.state, self.params, m, r, self._out)
        o = self._out
        return o[0], o[1]

    def step_net_force(self, t: float, x: float, p1: float, p2: float, fn_d: float,
                       dfn_d: float = 0.0) -> tuple[float, float]:
        """Net-force mode: desired net force F (Eq. 1, N) and rate (N/s), split with f0 → ``(u1, u2)``."""
        m = self._measure(t, x, p1, p2)
        r = self._ref
        r[_I_FN] = fn_d
        r[_I_DFN] = dfn_d
        self.state[_I_MODE] = 1.0
        self._kernel(self.state, self.params, m, r, self._out)
        o = self._out
        return o[0], o[1]

    def step_array(self, meas: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
        """The closed loop's Python-controller protocol (as the baselines): writes ``(u1, u2)`` V into ``out``."""
        self._kernel(self.state, self.params, meas, ref, out)

    def step_arrays(self, meas: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
        """Generic path: ``meas`` (float64[4], :class:`M`) and ``ref`` (float64[N_REF], :class:`R`) in the current :attr:`mode`."""
        self._kernel(self.state, self.params, meas, ref, self._out)
        o = self._out
        return o[0], o[1]

    # ------------------------------------------------------------------ modes and flags
    @property
    def mode(self) -> int:
        """Current mode code (``MODE_POSITION``, ``MODE_NET_FORCE``, ``MODE_CHAMBER_FORCE``)."""
        return int(self.state[ApcState.MODE])

    @mode.setter
    def mode(self, value: int) -> None:
        if value not in (MODE_POSITION, MODE_NET_FORCE, MODE_CHAMBER_FORCE):
            raise ValueError(f"mode = {value!r}: must be MODE_POSITION, MODE_NET_FORCE or MODE_CHAMBER_FORCE")
        self.state[ApcState.MODE] = float(value)

    def set_adaptation(self, *, b0: bool | None = None, deadband: bool | None = None,
                       theta: bool | None = None) -> None:
        """Switch adaptations on/off at run time (``None`` leaves a flag unchanged)."""
        for flag, idx in ((b0, ApcState.ADAPT_B0), (deadband, ApcState.ADAPT_DB), (theta, ApcState.ADAPT_THETA)):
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
        if valve not in (1, 2):
            raise ValueError(f"valve = {valve!r}: must be 1 (base side) or 2 (rod side)")
        return 3 * (valve - 1)

    def deadband(self, valve: int) -> tuple[float, float, float]:
        """Current deadband estimate of ``valve`` (1 or 2): ``(d_n, d_p, b0)`` in volts."""
        i = self._valve_index(valve)
        return float(self.state[ApcState.DN_1 + i]), float(self.state[ApcState.DP_1 + i]), float(self.state[ApcState.B0_1 + i])

    def set_deadband(self, valve: int, d_n: float, d_p: float, b0: float = 0.0) -> None:
        """Set the deadband estimate of ``valve``; values must lie inside the projection box."""
        st = self.settings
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
