"""Test-only ideal plants that meet the assumptions of the paper's derivation.

* chambers obey Eq. 2 exactly, with the valve flow ``K_q · forward(u − 5; B_true)``
  (the deadband model with the *true* parameters: "flow = U B_true");
* the rod obeys ``m ẍ + c ẋ + k x + η = f1 − f2 − f_atm`` (Eq. 1, 5), or is blocked;
* measurements are exact (no noise, no sensor dynamics, no valve spool dynamics).

Not cached (the test package name depends on how pytest is started). Integrated by RK4 with ``n_sub`` substeps per control period, the valve command held.
"""

import numba
import numpy as np

from pneuservo.constants import GAMMA_AIR, P_ATM, R_AIR
from pneuservo.control import ApcState, LyapunovTruth, apc_lyapunov, apc_step
from pneuservo.control.apc_layout import N_TRUTH
from pneuservo.control.deadband import _forward
from pneuservo.layouts import N_REF
from pneuservo.plant.cylinder import CylinderParams

K_Q = 0.003  # kg/(s·V): matches ApcGains.from_physical's default
T_AIR = 293.15
C_GAIN = GAMMA_AIR * R_AIR * T_AIR * K_Q  # γ R T K_q

# plant parameter indices
PP_M, PP_C, PP_K, PP_ETA, PP_CG, PP_A1, PP_A2, PP_V01, PP_V02, PP_L, PP_FATM, PP_BLOCKED, PP_N = range(13)
PP_B = 13  # 6 entries: b0_1, dn_1, dp_1, b0_2, dn_2, dp_2
N_PP = 19


def plant_params(cyl=None, m=0.1, c=10.0, k=0.0, eta=0.0, b_true=(0.02, 0.515, 0.354, -0.01, 0.389, 0.549),
                 blocked=False, power=5):
    cyl = CylinderParams() if cyl is None else cyl
    p = np.zeros(N_PP)
    p[PP_M], p[PP_C], p[PP_K], p[PP_ETA] = m, c, k, eta
    p[PP_CG] = C_GAIN
    p[PP_A1], p[PP_A2] = cyl.area_base, cyl.area_rod
    p[PP_V01], p[PP_V02], p[PP_L] = cyl.dead_volume_base, cyl.dead_volume_rod, cyl.stroke
    p[PP_FATM] = P_ATM * (cyl.area_base - cyl.area_rod)
    p[PP_BLOCKED] = 1.0 if blocked else 0.0
    p[PP_N] = power
    p[PP_B:PP_B + 6] = b_true
    return p


@numba.njit
def _deriv(y, u1, u2, pp, dy):
    x, v, f1, f2 = y[0], y[1], y[2], y[3]
    a1 = pp[PP_A1]
    a2 = pp[PP_A2]
    n = int(pp[PP_N])
    v1 = pp[PP_V01] + a1 * x
    v2 = pp[PP_V02] + a2 * (pp[PP_L] - x)
    md1 = _forward(u1 - 5.0, pp[PP_B], pp[PP_B + 1], pp[PP_B + 2], n)
    md2 = _forward(u2 - 5.0, pp[PP_B + 3], pp[PP_B + 4], pp[PP_B + 5], n)
    if pp[PP_BLOCKED] != 0.0:
        v = 0.0
    dy[2] = pp[PP_CG] * a1 / v1 * md1 - 1.4 * (a1 * v / v1) * f1
    dy[3] = pp[PP_CG] * a2 / v2 * md2 - 1.4 * (-a2 * v / v2) * f2
    if pp[PP_BLOCKED] != 0.0:
        dy[0] = 0.0
        dy[1] = 0.0
    else:
        dy[0] = v
        dy[1] = (f1 - f2 - pp[PP_FATM] - pp[PP_C] * v - pp[PP_K] * x - pp[PP_ETA]) / pp[PP_M]


@numba.njit
def _rk4(y, u1, u2, pp, h, k1, k2, k3, k4, tmp):
    _deriv(y, u1, u2, pp, k1)
    for i in range(4):
        tmp[i] = y[i] + 0.5 * h * k1[i]
    _deriv(tmp, u1, u2, pp, k2)
    for i in range(4):
        tmp[i] = y[i] + 0.5 * h * k2[i]
    _deriv(tmp, u1, u2, pp, k3)
    for i in range(4):
        tmp[i] = y[i] + h * k3[i]
    _deriv(tmp, u1, u2, pp, k4)
    for i in range(4):
        y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit
def run(state, params, y, pp, refs, dt, n_sub, truth, log):
    """Closed loop for ``refs.shape[0]`` samples; ``log[k] = [x, v, f1, f2, u1, u2, V, f1_d, f2_d]``."""
    meas = np.zeros(4)
    out = np.zeros(2)
    k1 = np.zeros(4)
    k2 = np.zeros(4)
    k3 = np.zeros(4)
    k4 = np.zeros(4)
    tmp = np.zeros(4)
    h = dt / n_sub
    for k in range(refs.shape[0]):
        meas[0] = k * dt
        meas[1] = y[0]
        meas[2] = y[2] / pp[PP_A1]
        meas[3] = y[3] / pp[PP_A2]
        apc_step(state, params, meas, refs[k], out)
        truth[LyapunovTruth.V] = y[1]
        log[k, 0] = y[0]
        log[k, 1] = y[1]
        log[k, 2] = y[2]
        log[k, 3] = y[3]
        log[k, 4] = out[0]
        log[k, 5] = out[1]
        log[k, 6] = apc_lyapunov(state, params, truth)
        log[k, 7] = state[ApcState.F1_D]
        log[k, 8] = state[ApcState.F2_D]
        for _ in range(n_sub):
            _rk4(y, out[0], out[1], pp, h, k1, k2, k3, k4, tmp)


def truth_vector(pp):
    t = np.zeros(N_TRUTH)
    t[LyapunovTruth.M], t[LyapunovTruth.C], t[LyapunovTruth.K], t[LyapunovTruth.ETA] = pp[PP_M], pp[PP_C], pp[PP_K], pp[PP_ETA]
    t[LyapunovTruth.B0_1:LyapunovTruth.DP_2 + 1] = pp[PP_B:PP_B + 6]
    t[LyapunovTruth.V] = np.nan
    return t


def simulate(ctrl, pp, refs, y0, n_sub=4):
    """Run the controller object's state/params against the ideal plant; returns the log (n×9)."""
    y = np.array(y0, dtype=float)
    log = np.zeros((refs.shape[0], 9))
    run(ctrl.state, ctrl.params, y, pp, np.ascontiguousarray(refs), ctrl.settings.dt, n_sub, truth_vector(pp), log)
    return log


def chamber_force_refs(t, f1, f2, df1, df2):
    r = np.zeros((len(t), N_REF))
    from pneuservo.layouts import Ref
    r[:, Ref.F1_D], r[:, Ref.F2_D], r[:, Ref.DF1_D], r[:, Ref.DF2_D] = f1, f2, df1, df2
    return r
