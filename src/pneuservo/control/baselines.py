"""Baseline position controllers that engineers use instead of the paper's controller.

All share the controller kernel contract of docs/architecture.md::

    step(state, params, meas, ref, out) -> None

and drive the two valves **antisymmetrically** from one signed command ``u`` (V):
valve 1 (base chamber) gets ``5 V + u``, valve 2 (rod chamber) ``5 V − u``, so ``u > 0``
fills chamber 1 and exhausts chamber 2 (extends the rod). Each valve's command is
saturated to [0, 10] V. The velocity estimate is the paper's (§3, DESIGN §4.9):
backward difference of the measured position through the 2nd-order Butterworth of
:mod:`pneuservo.control.filters` (100 Hz by default). A non-finite measurement or
reference gives the safe command (5 V on both valves: spools centred, the overlap holds
the air), counts a fault and restarts the filters on the next valid sample; integrators
are left as they were.

1. **PID** (:func:`pid_step`, :class:`PIDGains`): ``u = Kp e + I − Kd v̂`` with
   ``e = x_d − x`` — derivative on the measurement (no derivative kick from the
   reference), no feed-forward, no deadband compensation. Anti-windup by
   **back-calculation** (Åström & Hägglund, *Advanced PID Control*, 2006, §3.5):
   ``İ = Ki e + (u_sat − u_cmd)/T_t``, forward Euler at the control period, where
   ``u_sat − u_cmd`` is the part of the command the valves could not take. Under a
   sustained saturation the integrator settles at a bounded value instead of growing.
2. **PID + fixed deadband inverse** (same kernel, :class:`PIDDeadbandGains`): the usual
   industrial fix. Each valve's command relative to centre ``w`` (``+u`` for valve 1,
   ``−u`` for valve 2) gets a fixed jump of the *nominal* overlap in its direction —
   ``+d_p`` for ``w ≥ ε``, ``−d_n`` for ``w ≤ −ε`` — and in the small band ``|w| < ε``
   the jump is faded in linearly (``w + d·w/ε``) so that sensor noise around zero does
   not chatter the spool between the two overlaps. The nominal 0.45 V each side is a
   datasheet-style value, deliberately *not* the simulated valve's true overlap.
3. **Sliding mode** (:func:`smc_step`, :class:`SMCGains`), in the style of the
   model-based pneumatic SMCs the literature compares against (Bone & Ning 2007,
   IEEE/ASME T-Mech 12(5); Smaoui, Brun & Thomasset 2005): the valve voltage sets the
   rate of the net force, so the surface is third order in the position error,
   ``s = ë + 3λė + 3λ²e + λ³∫e`` (``(d/dt + λ)³ ∫e``; without integral action
   ``s = ë + 2λė + λ²e``), with ``e = x − x_d`` and the acceleration estimated from
   the measured pressures through the nominal force balance
   ``â = (p1 a1 − p2 a2 − p_atm(a1 − a2) − c v̂ − F_c tanh(v̂/v_c))/m``. With the
   chamber model of Eq. 2 (adiabatic) and a nominal linear valve flow gain ``K_q``
   (kg/s per V beyond the overlap, ``ṁ1 = K_q u = −ṁ2``):
   ``m x''' = b u − k_p ẋ − c ẍ``, ``b = γRT K_q (a1/V1 + a2/V2)``,
   ``k_p = γ(p1 a1²/V1 + p2 a2²/V2)``; the control is
   ``u = u_eq − K sat(s/φ)``, ``u_eq = [m(x_d''' − k2 ë − k1 ė − k0 e) + k_p v̂ + c â]/b``
   (``x_d'''`` by a backward difference of ``a_d``), followed by the same fixed nominal
   deadband inverse as (2) (set the overlaps to 0 to remove it). Inside the boundary
   layer ``|s| < φ`` the law is linear and continuous; the ideal closed loop has
   poles at ``−λ`` (triple) and ``−β = −bK/(mφ)``. The integral is clamped to
   ``±integral_limit`` and frozen while a valve saturates.

The paper's controller without model adaptation (the 4th baseline of issue 4) is
:class:`pneuservo.control.apc.AdaptiveController` with ``adapt_theta`` off.

Gains
-----
The shipped defaults are the result of the equal-budget closed-loop tuning in
:mod:`pneuservo.control.tuning` (:func:`~pneuservo.control.tuning.baseline_stage`: PID
``Kp, Ki, Kd``; SMC ``λ, K, φ``; same cost and scenarios as the paper's controller's position
stage). The values, the procedure and the measured table are in docs/tuning.md. The start
points of that search (``BASELINE_PARAMS`` in ``tuning.py``) came from a linearisation of the
default rig at mid-stroke (``x/u ≈ K_v/(s(s²/ω_n² + 2ζs/ω_n + 1))``, ``K_v ≈ 1.4 m/s per V``,
``ω_n ≈ 417 rad/s``, ``ζ ≈ 0.12``): PID ``Kp = 40 V/m``, ``Ki = 400 V/(m·s)``,
``Kd = 0.01 V·s/m``; SMC ``λ = 130 rad/s``, ``K = 3 V``, ``φ = 800 m/s²``. ``K_q = 3.2e-3
kg/(s·V)`` is the SMC's nominal flow estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numba
import numpy as np

from ..constants import GAMMA_AIR, P_ATM, R_AIR, T_ANR
from ..params import ParameterError, from_dict, spec, to_dict, validate
from ..plant.cylinder import CylinderParams
from ..signals import Meas, N_MEAS, N_REF, Ref
from . import filters as _flt

__all__ = [
    "SAFE_COMMAND",
    "PP",
    "PS",
    "SP",
    "SS",
    "N_PID_PARAM",
    "N_PID_STATE",
    "N_SMC_PARAM",
    "N_SMC_STATE",
    "PID_SIGNALS",
    "SMC_SIGNALS",
    "PIDGains",
    "PIDDeadbandGains",
    "SMCGains",
    "pack_pid",
    "pack_smc",
    "deadband_inverse",
    "pid_step",
    "smc_step",
    "PIDController",
    "SMCController",
    "BASELINE_GAINS",
    "build_baseline",
]

#: Safe command, V: both spools centred.
SAFE_COMMAND = 5.0
#: Largest command relative to centre, V (0–10 V valves).
_U_HALF = 5.0


class PidParam(IntEnum):
    """PID parameter vector indices."""

    DT = 0         #: control period, s
    KP = 1         #: proportional gain, V/m
    KI = 2         #: integral gain, V/(m·s)
    KD = 3         #: derivative gain (on measured velocity), V·s/m
    T_TRACK = 4    #: back-calculation tracking time constant T_t, s
    DB_N = 5       #: nominal negative overlap (jump for w < 0), V
    DB_P = 6       #: nominal positive overlap (jump for w > 0), V
    DB_BAND = 7    #: smoothing band ε of the deadband inverse, V
    VF_B0 = 8      #: velocity-filter biquad coefficients
    VF_B1 = 9
    VF_B2 = 10
    VF_A1 = 11
    VF_A2 = 12


N_PID_PARAM = len(PidParam)


class PidState(IntEnum):
    """PID state vector indices."""

    INIT = 0         #: 1 = (re)initialise the velocity filter on the next sample
    X_PREV = 1       #: previous measured position, m
    VF_Z1 = 2        #: velocity-filter memories
    VF_Z2 = 3
    V_EST = 4        #: velocity estimate, m/s
    ERR = 5          #: position error x_d − x, m
    INTEG = 6        #: integrator I, V
    U_PID = 7        #: PID output before the deadband inverse, V
    U_CMD = 8        #: command before saturation (valve 1 side), V
    SAT = 9          #: 1 when a valve command was clipped this sample
    FAULT = 10       #: 1 when the last sample was refused (safe command)
    FAULT_COUNT = 11  #: number of refused samples
    STEPS = 12       #: samples processed


N_PID_STATE = len(PidState)


class SmcParam(IntEnum):
    """Sliding-mode parameter vector indices."""

    DT = 0          #: control period, s
    K2 = 1          #: coefficient of ė in s, 1/s
    K1 = 2          #: coefficient of e in s, 1/s²
    K0 = 3          #: coefficient of ∫e in s, 1/s³ (0 = no integral action)
    K_SW = 4        #: switching gain K, V
    PHI = 5         #: boundary layer φ, m/s²
    INT_LIM = 6     #: clamp of ∫e, m·s
    MASS = 7        #: nominal moving mass, kg
    VISC = 8        #: nominal viscous friction, N·s/m
    COUL = 9        #: nominal Coulomb friction, N
    V_COUL = 10     #: velocity scale of tanh in the Coulomb term, m/s
    KQ = 11         #: nominal valve flow gain, kg/(s·V)
    A1 = 12         #: base-side piston area, m²
    A2 = 13         #: rod-side annular area, m²
    V01 = 14        #: dead volume chamber 1, m³
    V02 = 15        #: dead volume chamber 2, m³
    L = 16          #: stroke, m
    P_ATM = 17      #: atmospheric pressure, Pa
    GAMMA = 18      #: ratio of specific heats, -
    RT = 19         #: R·T of the air, J/kg
    DB_N = 20       #: nominal negative overlap, V
    DB_P = 21       #: nominal positive overlap, V
    DB_BAND = 22    #: deadband-inverse smoothing band, V
    VF_B0 = 23      #: velocity-filter biquad coefficients
    VF_B1 = 24
    VF_B2 = 25
    VF_A1 = 26
    VF_A2 = 27


N_SMC_PARAM = len(SmcParam)


class SmcState(IntEnum):
    """Sliding-mode state vector indices."""

    INIT = 0        #: 1 = (re)initialise filters and differences on the next sample
    X_PREV = 1      #: previous measured position, m
    VF_Z1 = 2       #: velocity-filter memories
    VF_Z2 = 3
    V_EST = 4       #: velocity estimate, m/s
    A_EST = 5       #: acceleration estimate from the pressures, m/s²
    AD_PREV = 6     #: previous desired acceleration, m/s²
    ERR = 7         #: position error x − x_d, m
    INTEG = 8       #: ∫e, m·s
    S = 9           #: sliding variable s, m/s²
    U_EQ = 10       #: equivalent control, V
    U = 11          #: command before the deadband inverse, V
    SAT = 12        #: 1 when a valve command was clipped this sample
    FAULT = 13      #: 1 when the last sample was refused
    FAULT_COUNT = 14  #: number of refused samples
    STEPS = 15      #: samples processed


N_SMC_STATE = len(SmcState)

#: (name, unit, state index) of the PID signals worth recording.
PID_SIGNALS: tuple[tuple[str, str, int], ...] = (
    ("v_est", "m/s", PidState.V_EST), ("x_err", "m", PidState.ERR), ("integral", "V", PidState.INTEG),
    ("u_pid", "V", PidState.U_PID), ("saturated", "-", PidState.SAT), ("fault", "-", PidState.FAULT),
)
#: (name, unit, state index) of the SMC signals worth recording.
SMC_SIGNALS: tuple[tuple[str, str, int], ...] = (
    ("v_est", "m/s", SmcState.V_EST), ("a_est", "m/s²", SmcState.A_EST), ("x_err", "m", SmcState.ERR),
    ("s", "m/s²", SmcState.S), ("u_eq", "V", SmcState.U_EQ), ("u_smc", "V", SmcState.U), ("saturated", "-", SmcState.SAT),
    ("fault", "-", SmcState.FAULT),
)


# --------------------------------------------------------------------------- gains


@dataclass(frozen=True)
class PIDGains:
    """PID position controller gains (no deadband compensation by default).

    Defaults: tuned in closed loop (docs/tuning.md).
    """

    kp: float = spec(160.0, "V/m", 0.0, 1e5, "proportional gain (tuned, docs/tuning.md)")
    ki: float = spec(2.11e4, "V/(m·s)", 0.0, 1e7, "integral gain (tuned)")
    kd: float = spec(0.185, "V·s/m", 0.0, 1e3, "derivative gain on the measured velocity (tuned)")
    tracking_time: float = spec(0.03, "s", 0.0, 100.0, "back-calculation anti-windup time constant T_t (≈ √(Ti·Td)·3)", lo_open=True)
    velocity_cutoff: float = spec(100.0, "Hz", 0.0, 499.0, "velocity-estimate Butterworth cut-off (paper §3); 0 = unfiltered")
    deadband_negative: float = spec(0.0, "V", 0.0, 4.5, "fixed jump for commands below centre (0 = none)")
    deadband_positive: float = spec(0.0, "V", 0.0, 4.5, "fixed jump for commands above centre (0 = none)")
    deadband_band: float = spec(0.05, "V", 0.0, 1.0, "band |w| < ε in which the jump is faded in linearly")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class PIDDeadbandGains(PIDGains):
    """PID with the fixed nominal deadband inverse (the usual industrial fix).

    The 0.45 V per side is a datasheet-style nominal overlap, not the simulated
    valve's true one; gains tuned in closed loop with that inverse (docs/tuning.md).
    """

    kp: float = spec(139.5, "V/m", 0.0, 1e5, "proportional gain (tuned with the 0.45 V inverse, docs/tuning.md)")
    ki: float = spec(1.66e4, "V/(m·s)", 0.0, 1e7, "integral gain (tuned)")
    kd: float = spec(1.4e-4, "V·s/m", 0.0, 1e3, "derivative gain (tuned: the search drove it to its lower bound)")
    deadband_negative: float = spec(0.45, "V", 0.0, 4.5, "nominal negative overlap: jump for commands below centre")
    deadband_positive: float = spec(0.45, "V", 0.0, 4.5, "nominal positive overlap: jump for commands above centre")


@dataclass(frozen=True)
class SMCGains:
    """Sliding-mode position controller gains and nominal model (module docstring)."""

    lam: float = spec(367.7, "1/s", 0.0, 1e4, "bandwidth λ of the sliding surface", lo_open=True)
    switching_gain: float = spec(1.5, "V", 0.0, 5.0, "switching gain K of −K·sat(s/φ)")
    boundary_layer: float = spec(1131.0, "m/s²", 0.0, 1e7, "boundary-layer width φ", lo_open=True)
    integral_action: bool = spec(True, "-", doc="add λ³∫e to s (removes the bias of load and friction)")
    integral_limit: float = spec(0.01, "m·s", 0.0, 10.0, "clamp of ∫e")
    mass: float = spec(0.1, "kg", 0.0, 1e3, "nominal moving mass", lo_open=True)
    viscous_friction: float = spec(10.0, "N·s/m", 0.0, 1e5, "nominal viscous friction")
    coulomb_friction: float = spec(1.0, "N", 0.0, 1e4, "nominal Coulomb friction")
    coulomb_velocity: float = spec(1e-3, "m/s", 0.0, 1.0, "velocity scale of tanh in the Coulomb term", lo_open=True)
    flow_gain: float = spec(3.2e-3, "kg/(s·V)", 0.0, 1.0, "nominal valve mass flow per volt beyond the overlap", lo_open=True)
    temperature: float = spec(T_ANR, "K", 0.0, 1000.0, "air temperature of the chamber model", lo_open=True)
    velocity_cutoff: float = spec(100.0, "Hz", 0.0, 499.0, "velocity-estimate Butterworth cut-off; 0 = unfiltered")
    deadband_negative: float = spec(0.45, "V", 0.0, 4.5, "nominal negative overlap (0 = no inverse)")
    deadband_positive: float = spec(0.45, "V", 0.0, 4.5, "nominal positive overlap (0 = no inverse)")
    deadband_band: float = spec(0.05, "V", 0.0, 1.0, "smoothing band of the deadband inverse")

    def __post_init__(self) -> None:
        validate(self)


def _filter_coeffs(cutoff: float, dt: float) -> np.ndarray:
    return _flt.butter_lowpass(cutoff, dt)


def pack_pid(gains: PIDGains, dt: float = 1e-3) -> np.ndarray:
    """Parameter vector (indices :class:`PP`) of :func:`pid_step`; ``dt`` control period, s."""
    p = np.zeros(N_PID_PARAM)
    p[PidParam.DT] = dt
    p[PidParam.KP], p[PidParam.KI], p[PidParam.KD] = gains.kp, gains.ki, gains.kd
    p[PidParam.T_TRACK] = gains.tracking_time
    p[PidParam.DB_N], p[PidParam.DB_P], p[PidParam.DB_BAND] = gains.deadband_negative, gains.deadband_positive, gains.deadband_band
    p[PidParam.VF_B0:PidParam.VF_A2 + 1] = _filter_coeffs(gains.velocity_cutoff, dt)
    return p


def pack_smc(cylinder: CylinderParams, gains: SMCGains, dt: float = 1e-3, p_atm: float = P_ATM) -> np.ndarray:
    """Parameter vector (indices :class:`SP`) of :func:`smc_step`."""
    p = np.zeros(N_SMC_PARAM)
    lam = gains.lam
    p[SmcParam.DT] = dt
    if gains.integral_action:
        p[SmcParam.K2], p[SmcParam.K1], p[SmcParam.K0] = 3.0 * lam, 3.0 * lam**2, lam**3
    else:
        p[SmcParam.K2], p[SmcParam.K1], p[SmcParam.K0] = 2.0 * lam, lam**2, 0.0
    p[SmcParam.K_SW], p[SmcParam.PHI], p[SmcParam.INT_LIM] = gains.switching_gain, gains.boundary_layer, gains.integral_limit
    p[SmcParam.MASS], p[SmcParam.VISC] = gains.mass, gains.viscous_friction
    p[SmcParam.COUL], p[SmcParam.V_COUL] = gains.coulomb_friction, gains.coulomb_velocity
    p[SmcParam.KQ] = gains.flow_gain
    p[SmcParam.A1], p[SmcParam.A2] = cylinder.area_base, cylinder.area_rod
    p[SmcParam.V01], p[SmcParam.V02], p[SmcParam.L] = cylinder.dead_volume_base, cylinder.dead_volume_rod, cylinder.stroke
    p[SmcParam.P_ATM], p[SmcParam.GAMMA], p[SmcParam.RT] = p_atm, GAMMA_AIR, R_AIR * gains.temperature
    p[SmcParam.DB_N], p[SmcParam.DB_P], p[SmcParam.DB_BAND] = gains.deadband_negative, gains.deadband_positive, gains.deadband_band
    p[SmcParam.VF_B0:SmcParam.VF_A2 + 1] = _filter_coeffs(gains.velocity_cutoff, dt)
    return p


def _init_state(n: int, init_index: int) -> np.ndarray:
    s = np.zeros(n)
    s[init_index] = 1.0
    return s


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def _clip(u):
    return min(max(u, -_U_HALF), _U_HALF)


@numba.njit(cache=True)
def _velocity(state, params, x, i_init, i_prev, i_z1, i_z2, i_b0, dt):
    """Backward difference of x through the Butterworth biquad (filters.py); m/s."""
    if state[i_init] != 0.0:
        state[i_prev] = x
        state[i_z1] = 0.0
        state[i_z2] = 0.0
    v, z1, z2 = _flt.biquad_step((x - state[i_prev]) / dt, params[i_b0], params[i_b0 + 1], params[i_b0 + 2],
                                 params[i_b0 + 3], params[i_b0 + 4], state[i_z1], state[i_z2])
    state[i_prev] = x
    state[i_z1] = z1
    state[i_z2] = z2
    return v


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def _finite_meas_ref(meas, ref):
    return (math.isfinite(meas[Meas.T]) and math.isfinite(meas[Meas.X]) and math.isfinite(meas[Meas.P1])
            and math.isfinite(meas[Meas.P2]) and math.isfinite(ref[Ref.X_D]) and math.isfinite(ref[Ref.V_D])
            and math.isfinite(ref[Ref.A_D]))


@numba.njit(cache=True)
def pid_step(state, params, meas, ref, out):
    """One sample of the PID position controller (optionally with fixed deadband inverse).

    Parameters
    ----------
    state : float64[N_PID_STATE]
        Indices :class:`PS`, updated in place.
    params : float64[N_PID_PARAM]
        Indices :class:`PP` (:func:`pack_pid`).
    meas : float64[4]
        ``M.T`` s, ``M.X`` m, ``M.P1``, ``M.P2`` Pa (pressures are not used).
    ref : float64[N_REF]
        ``R.X_D`` m is used (``V_D``, ``A_D`` only checked for finiteness).
    out : float64[2]
        Receives ``5 + u`` and ``5 − u`` after the deadband inverse, each in [0, 10] V.
    """
    state[PidState.STEPS] += 1.0
    if not _finite_meas_ref(meas, ref):
        out[0] = SAFE_COMMAND
        out[1] = SAFE_COMMAND
        state[PidState.FAULT] = 1.0
        state[PidState.FAULT_COUNT] += 1.0
        state[PidState.INIT] = 1.0
        state[PidState.SAT] = 0.0
        return
    state[PidState.FAULT] = 0.0
    dt = params[PidParam.DT]
    x = meas[Meas.X]
    v = _velocity(state, params, x, PidState.INIT, PidState.X_PREV, PidState.VF_Z1, PidState.VF_Z2, PidParam.VF_B0, dt)
    state[PidState.INIT] = 0.0
    e = ref[Ref.X_D] - x
    u = params[PidParam.KP] * e + state[PidState.INTEG] - params[PidParam.KD] * v
    c1, deficit, sat = _valves(u, params[PidParam.DB_N], params[PidParam.DB_P], params[PidParam.DB_BAND], out)
    # back-calculation: bleed the integrator by what the valves could not take
    state[PidState.INTEG] += dt * (params[PidParam.KI] * e + deficit / params[PidParam.T_TRACK])
    state[PidState.V_EST] = v
    state[PidState.ERR] = e
    state[PidState.U_PID] = u
    state[PidState.U_CMD] = c1
    state[PidState.SAT] = 1.0 if sat else 0.0


@numba.njit(cache=True)
def smc_step(state, params, meas, ref, out):
    """One sample of the sliding-mode position controller (module docstring).

    Parameters
    ----------
    state : float64[N_SMC_STATE]
        Indices :class:`SS`, updated in place.
    params : float64[N_SMC_PARAM]
        Indices :class:`SP` (:func:`pack_smc`).
    meas : float64[4]
        ``M.T`` s, ``M.X`` m, ``M.P1``, ``M.P2`` Pa absolute.
    ref : float64[N_REF]
        ``R.X_D`` m, ``R.V_D`` m/s, ``R.A_D`` m/s².
    out : float64[2]
        Receives ``5 + u`` and ``5 − u`` after the deadband inverse, each in [0, 10] V.
    """
    state[SmcState.STEPS] += 1.0
    if not _finite_meas_ref(meas, ref):
        out[0] = SAFE_COMMAND
        out[1] = SAFE_COMMAND
        state[SmcState.FAULT] = 1.0
        state[SmcState.FAULT_COUNT] += 1.0
        state[SmcState.INIT] = 1.0
        state[SmcState.SAT] = 0.0
        return
    state[SmcState.FAULT] = 0.0
    dt = params[SmcParam.DT]
    x = meas[Meas.X]
    p1 = meas[Meas.P1]
    p2 = meas[Meas.P2]
    a_d = ref[Ref.A_D]
    init = state[SmcState.INIT] != 0.0
    v = _velocity(state, params, x, SmcState.INIT, SmcState.X_PREV, SmcState.VF_Z1, SmcState.VF_Z2, SmcParam.VF_B0, dt)
    j_d = 0.0 if init else (a_d - state[SmcState.AD_PREV]) / dt
    state[SmcState.AD_PREV] = a_d
    state[SmcState.INIT] = 0.0

    a1 = params[SmcParam.A1]
    a2 = params[SmcParam.A2]
    m = params[SmcParam.MASS]
    c = params[SmcParam.VISC]
    force = p1 * a1 - p2 * a2 - params[SmcParam.P_ATM] * (a1 - a2)  # Eq. 1
    acc = (force - c * v - params[SmcParam.COUL] * math.tanh(v / params[SmcParam.V_COUL])) / m

    e = x - ref[Ref.X_D]
    de = v - ref[Ref.V_D]
    dde = acc - a_d
    k2 = params[SmcParam.K2]
    k1 = params[SmcParam.K1]
    k0 = params[SmcParam.K0]
    s = dde + k2 * de + k1 * e + k0 * state[SmcState.INTEG]

    L = params[SmcParam.L]
    xc = min(max(x, 0.0), L)
    v1 = params[SmcParam.V01] + a1 * xc
    v2 = params[SmcParam.V02] + a2 * (L - xc)
    g = params[SmcParam.GAMMA]
    b = g * params[SmcParam.RT] * params[SmcParam.KQ] * (a1 / v1 + a2 / v2)   # N/s per V
    kp = g * (p1 * a1 * a1 / v1 + p2 * a2 * a2 / v2)                # N/m
    u_eq = (m * (j_d - k2 * dde - k1 * de - k0 * e) + kp * v + c * acc) / b
    phi = params[SmcParam.PHI]
    sat_s = min(max(s / phi, -1.0), 1.0)  # boundary layer: continuous in s
    u = u_eq - params[SmcParam.K_SW] * sat_s
    _, _, sat = _valves(u, params[SmcParam.DB_N], params[SmcParam.DB_P], params[SmcParam.DB_BAND], out)
    if not sat:  # conditional integration: freeze ∫e while a valve is clipped
        lim = params[SmcParam.INT_LIM]
        state[SmcState.INTEG] = min(max(state[SmcState.INTEG] + dt * e, -lim), lim)
    state[SmcState.V_EST] = v
    state[SmcState.A_EST] = acc
    state[SmcState.ERR] = e
    state[SmcState.S] = s
    state[SmcState.U_EQ] = u_eq
    state[SmcState.U] = u
    state[SmcState.SAT] = 1.0 if sat else 0.0


# --------------------------------------------------------------------------- wrappers


class _Baseline:
    """Shared Python wrapper: preallocated arrays, one kernel call per sample."""

    _kernel = staticmethod(pid_step)
    _n_state = N_PID_STATE
    _init_index = PidState.INIT

    def _setup(self) -> None:
        self.state = _init_state(self._n_state, self._init_index)
        self._meas = np.zeros(N_MEAS)
        self._ref = np.zeros(N_REF)
        self._out = np.full(2, SAFE_COMMAND)
        # compile (or load from cache) now, not on the first real-time sample
        self._kernel(_init_state(self._n_state, self._init_index), self.params,
                     np.array([0.0, 0.0254, 3e5, 3e5]), np.zeros(N_REF), np.zeros(2))

    def reset(self) -> None:
        """Zero the integrators, filters and diagnostics."""
        self.state[:] = _init_state(self._n_state, self._init_index)

    def step(self, t: float, x: float, p1: float, p2: float, x_d: float, v_d: float = 0.0,
             a_d: float = 0.0) -> tuple[float, float]:
        """One sample → valve voltages ``(u1, u2)`` in V.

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
        m = self._meas
        m[Meas.T], m[Meas.X], m[Meas.P1], m[Meas.P2] = t, x, p1, p2
        r = self._ref
        r[Ref.X_D], r[Ref.V_D], r[Ref.A_D] = x_d, v_d, a_d
        self._kernel(self.state, self.params, m, r, self._out)
        return float(self._out[0]), float(self._out[1])

    def step_array(self, meas: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
        """Generic path of the closed loop: ``meas`` (:class:`M`), ``ref`` (:class:`R`) → ``out`` (V)."""
        self._kernel(self.state, self.params, meas, ref, out)

    def record_signals(self) -> tuple[tuple[str, str, int], ...]:
        """``(name, unit, state index)`` of the internal signals worth recording."""
        return self.signals  # type: ignore[attr-defined]

    def describe(self) -> dict[str, Any]:
        """Controller name, gains and period (run metadata)."""
        return {"controller": type(self).__name__, "gains_class": type(self.gains).__name__,  # type: ignore[attr-defined]
                "gains": to_dict(self.gains), "dt": self.dt}  # type: ignore[attr-defined]


class PIDController(_Baseline):
    """PID position controller; with :class:`PIDDeadbandGains`, the PID + fixed deadband inverse.

    ``state`` and ``params`` are the arrays the closed-loop kernel passes to
    :func:`pid_step` directly.
    """

    _kernel = staticmethod(pid_step)
    _n_state = N_PID_STATE
    _init_index = PidState.INIT
    signals = PID_SIGNALS

    def __init__(self, gains: PIDGains | None = None, dt: float = 1e-3):
        self.gains = PIDGains() if gains is None else gains
        if not isinstance(self.gains, PIDGains):
            raise TypeError(f"PIDController: gains must be a PIDGains, got {type(self.gains).__name__}")
        if not (math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise ValueError(f"PIDController: dt = {dt!r} s: allowed range is (0, 1]")
        self.dt = dt
        self.params = pack_pid(self.gains, dt)
        self._setup()


class SMCController(_Baseline):
    """Sliding-mode position controller (:func:`smc_step`)."""

    _kernel = staticmethod(smc_step)
    _n_state = N_SMC_STATE
    _init_index = SmcState.INIT
    signals = SMC_SIGNALS

    def __init__(self, cylinder: CylinderParams | None = None, gains: SMCGains | None = None, dt: float = 1e-3,
                 p_atm: float = P_ATM):
        self.cylinder = CylinderParams() if cylinder is None else cylinder
        self.gains = SMCGains() if gains is None else gains
        if not isinstance(self.gains, SMCGains):
            raise TypeError(f"SMCController: gains must be an SMCGains, got {type(self.gains).__name__}")
        if not isinstance(self.cylinder, CylinderParams):
            raise TypeError(f"SMCController: cylinder must be a CylinderParams, got {type(self.cylinder).__name__}")
        if not (math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise ValueError(f"SMCController: dt = {dt!r} s: allowed range is (0, 1]")
        self.dt = dt
        self.params = pack_smc(self.cylinder, self.gains, dt, p_atm)
        self._setup()


#: Gains class of each baseline, by the scenario's controller name.
BASELINE_GAINS: dict[str, type] = {"pid": PIDGains, "pid_deadband": PIDDeadbandGains, "smc": SMCGains}


def build_baseline(kind: str, rig: Any, overrides: dict[str, Any]) -> PIDController | SMCController:
    """A baseline controller for ``rig`` from a scenario's ``baseline`` table.

    Parameters
    ----------
    kind : str
        ``"pid"``, ``"pid_deadband"`` or ``"smc"``.
    rig : RigParams
        Only what a controller may know is used: cylinder geometry, control period and
        atmospheric pressure (never the true valve overlaps).
    overrides : dict
        Gains to change from the defaults (keys of the gains class); unknown keys are
        errors naming the key.
    """
    if kind not in BASELINE_GAINS:
        raise ParameterError(f"baseline kind = {kind!r}: allowed values are {', '.join(map(repr, BASELINE_GAINS))}")
    gains = from_dict(BASELINE_GAINS[kind], dict(overrides), path="baseline")
    if kind == "smc":
        return SMCController(rig.cylinder, gains, rig.control_period, rig.supply.atmospheric_pressure)
    return PIDController(gains, rig.control_period)
