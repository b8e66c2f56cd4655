"""PID position control, with or without a fixed nominal deadband inverse (see :mod:`pneuservo.control.baselines`)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from ..._jit import kernel
from ...dsp import butter2_lowpass
from ...layouts import Meas, Ref
from ...params import spec, validate
from ..controller import _safe_command, _velocity_estimate
from .common import BaselineController, _check_dt, _finite_meas_ref, _valves

__all__ = ["PidParam", "PidState", "N_PID_PARAM", "N_PID_STATE", "PID_SIGNALS", "PIDGains", "PIDDeadbandGains",
           "pack_pid", "pid_step", "PIDController"]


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


#: (name, unit, state index) of the PID signals worth recording.
PID_SIGNALS: tuple[tuple[str, str, int], ...] = (
    ("v_est", "m/s", PidState.V_EST), ("x_err", "m", PidState.ERR), ("integral", "V", PidState.INTEG),
    ("u_pid", "V", PidState.U_PID), ("saturated", "-", PidState.SAT), ("fault", "-", PidState.FAULT),
)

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

    The 0.38 V per side is a datasheet-style nominal overlap, one number for both valves and
    sides: the default rig's mean overlap (0.380 V; its four edges are 0.295–0.452 V,
    docs/plant.md "Valve overlaps"), not each edge's true value; gains tuned in closed loop
    with a 0.45 V inverse (docs/tuning.md).
    """

    kp: float = spec(139.5, "V/m", 0.0, 1e5, "proportional gain (tuned with a 0.45 V inverse, docs/tuning.md)")
    ki: float = spec(1.66e4, "V/(m·s)", 0.0, 1e7, "integral gain (tuned)")
    kd: float = spec(1.4e-4, "V·s/m", 0.0, 1e3, "derivative gain (tuned: the search drove it to its lower bound)")
    deadband_negative: float = spec(0.38, "V", 0.0, 4.5, "nominal negative overlap: jump for commands below centre")
    deadband_positive: float = spec(0.38, "V", 0.0, 4.5, "nominal positive overlap: jump for commands above centre")


def pack_pid(gains: PIDGains, dt: float = 1e-3) -> np.ndarray:
    """Parameter vector (indices :class:`PidParam`) of :func:`pid_step`; ``dt`` control period, s."""
    p = np.zeros(N_PID_PARAM)
    p[PidParam.DT] = dt
    p[PidParam.KP], p[PidParam.KI], p[PidParam.KD] = gains.kp, gains.ki, gains.kd
    p[PidParam.T_TRACK] = gains.tracking_time
    p[PidParam.DB_N], p[PidParam.DB_P], p[PidParam.DB_BAND] = gains.deadband_negative, gains.deadband_positive, gains.deadband_band
    p[PidParam.VF_B0:PidParam.VF_A2 + 1] = butter2_lowpass(gains.velocity_cutoff, 1.0 / dt)
    return p



@kernel
def pid_step(state, params, meas, ref, out):
    """One sample of the PID position controller (optionally with fixed deadband inverse).

    Parameters
    ----------
    state : float64[N_PID_STATE]
        Indices :class:`PidState`, updated in place.
    params : float64[N_PID_PARAM]
        Indices :class:`PidParam` (:func:`pack_pid`).
    meas : float64[4]
        ``Meas.T`` s, ``Meas.X`` m, ``Meas.P1``, ``Meas.P2`` Pa (pressures are not used).
    ref : float64[N_REF]
        ``Ref.X_D`` m is used (``V_D``, ``A_D`` only checked for finiteness).
    out : float64[2]
        Receives ``5 + u`` and ``5 − u`` after the deadband inverse, each in [0, 10] V.
    """
    state[PidState.STEPS] += 1.0
    if not _finite_meas_ref(meas, ref):
        _safe_command(state, out, PidState.FAULT, PidState.FAULT_COUNT, PidState.INIT)
        state[PidState.SAT] = 0.0
        return
    state[PidState.FAULT] = 0.0
    dt = params[PidParam.DT]
    x = meas[Meas.X]
    v, z1, z2 = _velocity_estimate(x, state[PidState.X_PREV], state[PidState.VF_Z1], state[PidState.VF_Z2],
                                   state[PidState.INIT] != 0.0, dt, params[PidParam.VF_B0], params[PidParam.VF_B1],
                                   params[PidParam.VF_B2], params[PidParam.VF_A1], params[PidParam.VF_A2])
    state[PidState.X_PREV] = x
    state[PidState.VF_Z1] = z1
    state[PidState.VF_Z2] = z2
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



class PIDController(BaselineController):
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
        self.dt = _check_dt("PIDController", dt)
        self.params = pack_pid(self.gains, self.dt)
        self.state = self._fresh_state()
        self._setup(0.0254)


