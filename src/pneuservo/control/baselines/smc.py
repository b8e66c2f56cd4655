"""Sliding-mode position control (see :mod:`pneuservo.control.baselines`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from ..._jit import kernel
from ...constants import GAMMA_AIR, P_ATM, R_AIR, T_ANR
from ...dsp import butter2_lowpass
from ...layouts import Meas, Ref
from ...params import spec, validate
from ...plant.cylinder import CylinderParams, atmospheric_force_kernel, chamber_volumes_kernel, net_force_kernel
from ..controller import _safe_command, _velocity_estimate
from .common import BaselineController, _check_dt, _finite_meas_ref, _valves

__all__ = ["SmcParam", "SmcState", "N_SMC_PARAM", "N_SMC_STATE", "SMC_SIGNALS", "SMCGains", "pack_smc", "smc_step",
           "SMCController"]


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

#: (name, unit, state index) of the SMC signals worth recording.
SMC_SIGNALS: tuple[tuple[str, str, int], ...] = (
    ("v_est", "m/s", SmcState.V_EST), ("a_est", "m/s²", SmcState.A_EST), ("x_err", "m", SmcState.ERR),
    ("s", "m/s²", SmcState.S), ("u_eq", "V", SmcState.U_EQ), ("u_smc", "V", SmcState.U), ("saturated", "-", SmcState.SAT),
    ("fault", "-", SmcState.FAULT),
)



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
    deadband_negative: float = spec(0.38, "V", 0.0, 4.5, "nominal negative overlap (0 = no inverse)")
    deadband_positive: float = spec(0.38, "V", 0.0, 4.5, "nominal positive overlap (0 = no inverse)")
    deadband_band: float = spec(0.05, "V", 0.0, 1.0, "smoothing band of the deadband inverse")

    def __post_init__(self) -> None:
        validate(self)


def pack_smc(cylinder: CylinderParams, gains: SMCGains, dt: float = 1e-3, p_atm: float = P_ATM) -> np.ndarray:
    """Parameter vector (indices :class:`SmcParam`) of :func:`smc_step`."""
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
    p[SmcParam.VF_B0:SmcParam.VF_A2 + 1] = butter2_lowpass(gains.velocity_cutoff, 1.0 / dt)
    return p



@kernel
def smc_step(state, params, meas, ref, out):
    """One sample of the sliding-mode position controller (module docstring).

    Parameters
    ----------
    state : float64[N_SMC_STATE]
        Indices :class:`SmcState`, updated in place.
    params : float64[N_SMC_PARAM]
        Indices :class:`SmcParam` (:func:`pack_smc`).
    meas : float64[4]
        ``Meas.T`` s, ``Meas.X`` m, ``Meas.P1``, ``Meas.P2`` Pa absolute.
    ref : float64[N_REF]
        ``Ref.X_D`` m, ``Ref.V_D`` m/s, ``Ref.A_D`` m/s².
    out : float64[2]
        Receives ``5 + u`` and ``5 − u`` after the deadband inverse, each in [0, 10] V.
    """
    state[SmcState.STEPS] += 1.0
    if not _finite_meas_ref(meas, ref):
        _safe_command(state, out, SmcState.FAULT, SmcState.FAULT_COUNT, SmcState.INIT)
        state[SmcState.SAT] = 0.0
        return
    state[SmcState.FAULT] = 0.0
    dt = params[SmcParam.DT]
    x = meas[Meas.X]
    p1 = meas[Meas.P1]
    p2 = meas[Meas.P2]
    a_d = ref[Ref.A_D]
    init = state[SmcState.INIT] != 0.0
    v, z1, z2 = _velocity_estimate(x, state[SmcState.X_PREV], state[SmcState.VF_Z1], state[SmcState.VF_Z2], init, dt,
                                   params[SmcParam.VF_B0], params[SmcParam.VF_B1], params[SmcParam.VF_B2],
                                   params[SmcParam.VF_A1], params[SmcParam.VF_A2])
    state[SmcState.X_PREV] = x
    state[SmcState.VF_Z1] = z1
    state[SmcState.VF_Z2] = z2
    j_d = 0.0 if init else (a_d - state[SmcState.AD_PREV]) / dt
    state[SmcState.AD_PREV] = a_d
    state[SmcState.INIT] = 0.0

    a1 = params[SmcParam.A1]
    a2 = params[SmcParam.A2]
    m = params[SmcParam.MASS]
    c = params[SmcParam.VISC]
    force = net_force_kernel(p1 * a1, p2 * a2, atmospheric_force_kernel(a1, a2, params[SmcParam.P_ATM]))  # Eq. 1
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
    v1, v2 = chamber_volumes_kernel(xc, a1, a2, L, params[SmcParam.V01], params[SmcParam.V02])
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



class SMCController(BaselineController):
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
        self.dt = _check_dt("SMCController", dt)
        self.params = pack_smc(self.cylinder, self.gains, self.dt, p_atm)
        self.state = self._fresh_state()
        self._setup(0.5 * self.cylinder.stroke)


