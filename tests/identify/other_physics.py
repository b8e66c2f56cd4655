"""A rig whose physics differ from pneuservo's, for the structure-mismatch test only (a deliberately naive copy).

What differs from ``plant/`` (docs/plant.md):

* valve flow: the isentropic-nozzle (St Venant–Wantzel) law through an orifice whose area
  grows linearly with the spool travel beyond the overlap, critical ratio 0.528 (ISO 6358
  with b = 0.35 in pneuservo), linearised above a pressure ratio of 0.98 (as pneuservo's
  laminar band: explicit RK4 at 10 kHz needs it);
* chambers: paper Eq. 2 with the supply temperature (no energy balance, no gas temperature);
* spool: a first-order lag (time constant 1.6 ms) instead of a second-order one;
* friction: Coulomb through tanh(v / 2 mm/s) plus viscous, plus a Stribeck bump;
* end stops: Hunt–Crossley contact (damping proportional to penetration);
* sensors: noise and a 12-bit ADC, no anti-alias filter.

State: x, v, p1, p2, z1, z2 (m, m/s, Pa, Pa, V, V). Kernels: :func:`simulate` (open loop)
and :func:`step` (one control period, for a closed loop written in the test).
"""

import math

import numba
import numpy as np

GAMMA = 1.4
R_GAS = 287.05
T_SUPPLY = 293.15
P_ATM = 101325.0
# isentropic-nozzle mass flux factors
_CRIT = (2.0 / (GAMMA + 1.0)) ** (GAMMA / (GAMMA - 1.0))  # 0.528
_CHOKED = math.sqrt(GAMMA / (R_GAS * T_SUPPLY) * (2.0 / (GAMMA + 1.0)) ** ((GAMMA + 1.0) / (GAMMA - 1.0)))
_SUB = math.sqrt(2.0 * GAMMA / (R_GAS * T_SUPPLY * (GAMMA - 1.0)))
_PR_LIN = 0.98

# parameter vector layout
(BORE_A1, ROD_A2, STROKE, V01, V02, MASS, F_C, F_S, V_S, B_VISC, AREA_MAX, LEAK, O_N1, O_P1, O_N2, O_P2, TAU,
 K_STOP, C_STOP) = range(19)
N_PARAM = 19


def params(bore=0.032, rod=0.010, stroke=0.0508, v01=4e-6, v02=4e-6, mass=0.5, coulomb=2.0, static=3.0,
           stribeck=0.02, viscous=20.0, area_max=None, leak=0.02, overlaps=(0.45, 0.40, 0.50, 0.42), tau=1.6e-3):
    """The parameter vector; ``area_max`` (m², Cd·A) defaults to the choked flow of pneuservo's default valve."""
    if area_max is None:
        # pneuservo's default C = 2.662e-8 m³/(s·Pa) choked: q = C p ρ_ANR; here q = Cd A p _CHOKED
        area_max = 2.662e-8 * 1.185 / _CHOKED
    p = np.zeros(N_PARAM)
    p[BORE_A1] = math.pi / 4 * bore**2
    p[ROD_A2] = math.pi / 4 * (bore**2 - rod**2)
    p[STROKE], p[V01], p[V02], p[MASS] = stroke, v01, v02, mass
    p[F_C], p[F_S], p[V_S], p[B_VISC] = coulomb, static, stribeck, viscous
    p[AREA_MAX], p[LEAK] = area_max, leak
    p[O_N1], p[O_P1], p[O_N2], p[O_P2] = overlaps
    p[TAU], p[K_STOP], p[C_STOP] = tau, 1e7, 2e7
    return p


@numba.njit(cache=True)
def _flux(p_up, p_down):
    """Mass flux per effective area (kg/(s·m²)) from p_up to p_down ≥ 0, isentropic nozzle, linear near pr = 1."""
    pr = p_down / p_up
    if pr <= _CRIT:
        return p_up * _CHOKED
    if pr <= _PR_LIN:
        return p_up * _SUB * math.sqrt(pr ** (2.0 / GAMMA) - pr ** ((GAMMA + 1.0) / GAMMA))
    f_lin = _SUB * math.sqrt(_PR_LIN ** (2.0 / GAMMA) - _PR_LIN ** ((GAMMA + 1.0) / GAMMA))
    return p_up * f_lin * (1.0 - pr) / (1.0 - _PR_LIN)


@numba.njit(cache=True)
def _orifice(area, pa, pb):
    """Mass flow a → b through ``area`` (m²), signed."""
    if pa >= pb:
        return area * _flux(pa, pb)
    return -area * _flux(pb, pa)


@numba.njit(cache=True)
def _valve_inflow(z, p_ch, p_sup, o_n, o_p, p):
    amax = p[AREA_MAX]
    leak = p[LEAK] * amax
    a_sup = leak + (amax - leak) * min(max((z - o_p) / (5.0 - o_p), 0.0), 1.0)
    a_exh = leak + (amax - leak) * min(max((-z - o_n) / (5.0 - o_n), 0.0), 1.0)
    return _orifice(a_sup, p_sup, p_ch) - _orifice(a_exh, p_ch, P_ATM)


@numba.njit(cache=True)
def _deriv(s, u1, u2, p_sup, p, out):
    x, v, p1, p2, z1, z2 = s[0], s[1], s[2], s[3], s[4], s[5]
    a1, a2, stroke = p[BORE_A1], p[ROD_A2], p[STROKE]
    vol1 = p[V01] + a1 * x
    vol2 = p[V02] + a2 * (stroke - x)
    w1 = _valve_inflow(z1, p1, p_sup, p[O_N1], p[O_P1], p)
    w2 = _valve_inflow(z2, p2, p_sup, p[O_N2], p[O_P2], p)
    out[2] = GAMMA * (R_GAS * T_SUPPLY * w1 - p1 * a1 * v) / vol1
    out[3] = GAMMA * (R_GAS * T_SUPPLY * w2 + p2 * a2 * v) / vol2
    level = p[F_C] + (p[F_S] - p[F_C]) * math.exp(-(v / p[V_S]) ** 2)
    force = p1 * a1 - p2 * a2 - P_ATM * (a1 - a2) - level * math.tanh(v / 0.002) - p[B_VISC] * v
    if x < 0.0:
        force += max(-p[K_STOP] * x - p[C_STOP] * (-x) * v, 0.0)
    elif x > stroke:
        force -= max(p[K_STOP] * (x - stroke) + p[C_STOP] * (x - stroke) * v, 0.0)
    out[0] = v
    out[1] = force / p[MASS]
    out[4] = (min(max(u1, 0.0), 10.0) - 5.0 - z1) / p[TAU]
    out[5] = (min(max(u2, 0.0), 10.0) - 5.0 - z2) / p[TAU]


@numba.njit(cache=True)
def step(s, u1, u2, p_sup, p, h, n_sub):
    """Advance the state ``s`` (in place) by ``n_sub`` RK4 steps of ``h`` s."""
    k1 = np.zeros(6)
    k2 = np.zeros(6)
    k3 = np.zeros(6)
    k4 = np.zeros(6)
    tmp = np.zeros(6)
    for _ in range(n_sub):
        _deriv(s, u1, u2, p_sup, p, k1)
        for i in range(6):
            tmp[i] = s[i] + 0.5 * h * k1[i]
        _deriv(tmp, u1, u2, p_sup, p, k2)
        for i in range(6):
            tmp[i] = s[i] + 0.5 * h * k2[i]
        _deriv(tmp, u1, u2, p_sup, p, k3)
        for i in range(6):
            tmp[i] = s[i] + h * k3[i]
        _deriv(tmp, u1, u2, p_sup, p, k4)
        for i in range(6):
            s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


def measure(s, p, rng):
    """Sensor readings (x m, p1 Pa, p2 Pa): noise and a 12-bit ADC over 0…stroke and 0…690 kPa."""
    x = s[0] + 6e-6 * rng.standard_normal()
    p1 = s[2] + 100.0 * rng.standard_normal()
    p2 = s[3] + 100.0 * rng.standard_normal()

    def adc(value, hi):
        return min(max(round(value / hi * 4095.0), 0), 4095) * hi / 4095.0

    return adc(x, p[STROKE]), adc(p1, 690e3), adc(p2, 690e3)


def initial_state(p, position=None):
    """At rest, atmospheric, spools centred."""
    return np.array([p[STROKE] / 2 if position is None else position, 0.0, P_ATM, P_ATM, 0.0, 0.0])


def simulate(p, u1, u2, seed, blocked=False, p_sup=620e3):
    """Open loop at 1 kHz (10 RK4 substeps): the commands of each sample held; returns the rows of a log."""
    rng = np.random.default_rng(seed)
    n = len(u1)
    s = initial_state(p)
    rows = np.zeros((n + 1, 3))
    q = p.copy()
    if blocked:
        q[MASS] = 1e9  # a clamped rod: it cannot move
    for k in range(n + 1):
        rows[k] = measure(s, q, rng)
        if k < n:
            step(s, u1[k], u2[k], p_sup, q, 1e-4, 10)
            if blocked:
                s[0], s[1] = p[STROKE] / 2, 0.0
    return rows
