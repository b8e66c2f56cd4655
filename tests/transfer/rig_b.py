"""Rig B, "long lines": a plant written independently of pneuservo (numpy + numba only).

Hardware it stands for: a 32 mm bore, 12 mm rod, 80 mm stroke cylinder (0.4 kg moving mass)
whose two proportional valves sit 1.5 m away, each connected to its cylinder port by a
1.5 m line of 4 mm bore; a pressure regulator feeds both valves; the pressure sensors sit at
the cylinder ports. Physics that pneuservo's plant (docs/plant.md) does not have:

**Lines** — transmission-line modelling (TLM; Krus, Jansson & Palmberg, "Distributed
simulation of hydromechanical systems", 1990; the line element of the Hopsan simulator),
written here for a gas line in mass-flow variables. Each end of a line of length l and bore
d behaves at every instant as its characteristic impedance behind a wave that left the other
end one transport delay τ = l / c earlier:

    p_end,1(t) = c1(t) + Z_c q_1(t),    c1(t) = p_end,2(t − τ) + Z_c q_2(t − τ)   (and 1 ↔ 2)
    Z_c = c / A_line,   c = sqrt(γ R T) = 343 m/s,   τ = 1.5 m / 343 m/s = 4.37 ms

(q_i: mass flow into the line at end i). The line's volume π d²/4 · l = 18.8 cm³ is in the
element (its compliance τ / Z_c = V_line / c², the linear gas compliance V/(γ p) · ρ). Each end
has half the line's flow resistance in series, Hagen–Poiseuille laminar plus a turbulent term
with a constant Darcy factor 0.03 (any fluid-mechanics text, e.g. White, "Fluid Mechanics"):

    Δp = r_l q + r_t q |q|,   r_l = 8 μ (l/2) / (π r⁴ ρ),   r_t = f (l/2) / (2 d ρ A_line²)

with ρ the density at the node it joins; p_node − c = Z_c q + Δp(q) is solved for q in closed
form (a quadratic). The waves are held over one substep and stored in a ring buffer of
round(τ / h) = 87 substeps (4.35 ms). Nothing reaches the far end before that delay: a step
of a valve command shows at the cylinder port no earlier than 4.35 ms later. The valve's
working port and fitting is a 2 cm³ node between the valve and the line.

**Chambers and nodes** — the pressure form of Richer & Hurmuzlu ("A high performance
pneumatic force actuator system, Part I", ASME J. Dyn. Syst. Meas. Control 2000), with
different polytropic constants for charging, discharging and the volume change:

    ṗ = (R T_s / V) (α_in q_in − α_out q_out) − α p V̇ / V,
    α_in = 1.4, α_out = 1.2, α = 1.25 (this plant's choice; R&H report 1 ≤ α ≤ 1.4)

V1 = V01 + a1 x, V2 = V02 + a2 (L − x), dead volumes 3.5 cm³ each.

**Valves** — the compressible orifice equation (Perry's handbook form, critical ratio 0.528,
linear in Δp above pr = 0.995 with the value matched) through a rectangular port whose
area is linear beyond the overlap; 350 l/min ANR rated (Festo MPYE-5-1/8-LF) — the lines
limit what reaches the cylinder; overlaps exhaust / supply: base valve 0.42 / 0.36 V, rod
valve 0.34 / 0.47 V; leakage 1.5 % of the full area at centre on each path. Spool:
2nd order, 90 Hz, ζ = 0.7, travel ±5 V. **Spool play**: the spool's reference follows the
command through a backlash of 0.04 V (a dead band that the reference crosses only when the
command moves by more than it), updated once per period.

**Supply regulator** — the supply node droops under the flow the valves draw, with its own
time constant (a relieving regulator's proportional droop; e.g. the flow characteristics in
Festo's LR regulator datasheets): τ_r ṗ_s = p_set − p_s − R_d Σ q_supply, τ_r = 30 ms,
R_d = 1e7 Pa·s/kg (50 kPa at 5 g/s).

**Friction** — an exponential Stribeck curve, tanh-regularised, plus viscous:
F_f = [F_c + (F_s − F_c) exp(−|v|/v_s)] tanh(v / 2 mm/s) + b v, F_c = 8 N, F_s = 11 N,
v_s = 10 mm/s, b = 40 N·s/m.

**End stops** — elastomer bumpers stiffening with compression, with damping proportional to
the compression: F = k1 δ + k3 δ³ + c δ δ̇ (never pulling), k1 = 2e6 N/m, k3 = 5e13 N/m³,
c = 2e6 N·s/m².

**Mechanics**, **loads**: as rig A (gravity along the rod when ``vertical``, a step load).

**Sensors** — position: 10 µm noise → 12-bit ADC over 0…L; pressures (at the cylinder ports):
150 Pa noise → 12-bit ADC over 0…690 kPa abs. Commands through a 12-bit DAC.

**Numerics** — classical RK4, 20 substeps per period (h = 50 µs); the TLM waves are updated
between substeps. Largest |λ|h at the defaults: valve node ≈ 0.9, friction slope ≈ 0.7,
bumper ≈ 0.5.

State (``RigB.state``): x, v, p1, p2 (chamber), pv1, pv2 (valve nodes), z1, ż1, z2, ż2,
p_s (supply node).
"""

import math
import sys

import numba
import numpy as np

# Numba's cache rebuilds a compiled function's environment by importing its module by name. The
# tests import this file as ``transfer.rig_b``, pneuservo's plant backend under a name of its
# own: the kernels get one name that every process which has loaded the file can import.
sys.modules["pneuservo_transfer_rig_b"] = sys.modules[__name__]
__name__ = "pneuservo_transfer_rig_b"  # noqa: A001

GAMMA = 1.4
R_GAS = 287.0
P_ATM = 101325.0
T_AMB = 293.15
G_ACC = 9.81
RHO_ANR = 1.185
MU_AIR = 1.81e-5  # Pa·s at 20 °C
SOUND = math.sqrt(GAMMA * R_GAS * T_AMB)
PR_CRIT = (2.0 / (GAMMA + 1.0)) ** (GAMMA / (GAMMA - 1.0))
PHI_CHOKED = math.sqrt(GAMMA / R_GAS * (2.0 / (GAMMA + 1.0)) ** ((GAMMA + 1.0) / (GAMMA - 1.0)))
PHI_SUB = math.sqrt(2.0 * GAMMA / (R_GAS * (GAMMA - 1.0)))
PR_LIN = 0.995
ADC_FULL = 4095.0

X, V, P1, P2, PV1, PV2, Z1, ZD1, Z2, ZD2, PS = range(11)
N_STATE = 11

(A1, A2, STROKE, V01, V02, VNODE, MASS, GX, P_SET, TAU_REG, R_DROOP, CDA1, CDA2, LEAK, ON1, OP1, ON2, OP2, WN,
 ZETA, ALPHA_IN, ALPHA_OUT, ALPHA_V, ZC, RL_RHO, RT_RHO, F_C, F_S, V_S, V_T, B_VISC, K1, K3, C_STOP, T_LOAD,
 F_LOAD, CLAMPED) = range(37)
N_PARAM = 37


def _phi_sub(pr):
    return PHI_SUB * math.sqrt(pr ** (2.0 / GAMMA) - pr ** ((GAMMA + 1.0) / GAMMA))


def effective_area_for_rated_flow(flow_l_min, p_up=7.013e5, p_down=6.013e5):
    """Cd·A (m²) passing ``flow_l_min`` l/min ANR at the datasheet rating point (6 → 5 bar gauge)."""
    return flow_l_min / 60000.0 * RHO_ANR / (p_up / math.sqrt(T_AMB) * _phi_sub(p_down / p_up))


@numba.njit(cache=True)
def orifice_flow(area, pa, pb):
    """Mass flow a → b (kg/s, signed) through effective area ``area`` (m²), air at T_AMB."""
    sign = 1.0
    if pb > pa:
        pa, pb, sign = pb, pa, -1.0
    pr = pb / pa
    if pr <= PR_CRIT:
        phi = PHI_CHOKED
    elif pr <= PR_LIN:
        phi = PHI_SUB * math.sqrt(pr ** (2.0 / GAMMA) - pr ** ((GAMMA + 1.0) / GAMMA))
    else:
        phi = PHI_SUB * math.sqrt(PR_LIN ** (2.0 / GAMMA) - PR_LIN ** ((GAMMA + 1.0) / GAMMA)) * (1.0 - pr) / (
            1.0 - PR_LIN)
    return sign * area * pa / math.sqrt(T_AMB) * phi


@numba.njit(cache=True)
def line_end_flow(p_node, wave, p):
    """Mass flow (kg/s) from a node at ``p_node`` into a line end whose incoming wave is ``wave`` (Pa).

    Solves p_node − wave = Z_c q + r_l q + r_t q |q| (half the line's resistance at this end).
    """
    rho = p_node / (R_GAS * T_AMB)
    z = p[ZC] + p[RL_RHO] / rho
    rt = p[RT_RHO] / rho
    d = p_node - wave
    return math.copysign(2.0 * abs(d) / (z + math.sqrt(z * z + 4.0 * rt * abs(d))), d)


@numba.njit(cache=True)
def valve_flows(z, p_node, p_sup, o_n, o_p, cda, leak):
    """(supply → node, node → exhaust) mass flows (kg/s) of one valve at spool position ``z`` (V)."""
    f_s = min(max((z - o_p) / (5.0 - o_p), 0.0), 1.0)
    f_e = min(max((-z - o_n) / (5.0 - o_n), 0.0), 1.0)
    a_s = cda * (leak + (1.0 - leak) * f_s)
    a_e = cda * (leak + (1.0 - leak) * f_e)
    return orifice_flow(a_s, p_sup, p_node), orifice_flow(a_e, p_node, P_ATM)


@numba.njit(cache=True)
def _pressure_rate(press, vol, vdot, q_in, p):
    """ṗ (Pa/s) of a volume ``vol`` (m³) changing at ``vdot`` with net inflow ``q_in`` (kg/s)."""
    alpha = p[ALPHA_IN] if q_in >= 0.0 else p[ALPHA_OUT]
    return R_GAS * T_AMB / vol * alpha * q_in - p[ALPHA_V] * press * vdot / vol


@numba.njit(cache=True)
def friction_force(v, p):
    """Friction force (N, opposing motion)."""
    level = p[F_C] + (p[F_S] - p[F_C]) * math.exp(-abs(v) / p[V_S])
    return level * math.tanh(v / p[V_T]) + p[B_VISC] * v


@numba.njit(cache=True)
def deriv(s, t, r1, r2, waves, p, out):
    """State derivative into ``out``; r1, r2 spool references (V about centre); waves = (c_v1, c_c1, c_v2, c_c2)."""
    x, v = s[X], s[V]
    a1, a2, stroke = p[A1], p[A2], p[STROKE]
    clamped = p[CLAMPED] > 0.5
    vel = 0.0 if clamped else v
    vol1 = p[V01] + a1 * x
    vol2 = p[V02] + a2 * (stroke - x)
    qs1, qe1 = valve_flows(s[Z1], s[PV1], s[PS], p[ON1], p[OP1], p[CDA1], p[LEAK])
    qs2, qe2 = valve_flows(s[Z2], s[PV2], s[PS], p[ON2], p[OP2], p[CDA2], p[LEAK])
    ql1 = line_end_flow(s[PV1], waves[0], p)  # valve node → line 1
    qc1 = line_end_flow(s[P1], waves[1], p)   # chamber 1 → line 1
    ql2 = line_end_flow(s[PV2], waves[2], p)
    qc2 = line_end_flow(s[P2], waves[3], p)
    out[PV1] = _pressure_rate(s[PV1], p[VNODE], 0.0, qs1 - qe1 - ql1, p)
    out[PV2] = _pressure_rate(s[PV2], p[VNODE], 0.0, qs2 - qe2 - ql2, p)
    out[P1] = _pressure_rate(s[P1], vol1, a1 * vel, -qc1, p)
    out[P2] = _pressure_rate(s[P2], vol2, -a2 * vel, -qc2, p)
    out[PS] = (p[P_SET] - s[PS] - p[R_DROOP] * (qs1 + qs2)) / p[TAU_REG]
    wn, ze = p[WN], p[ZETA]
    out[Z1] = s[ZD1]
    out[ZD1] = wn * wn * (r1 - s[Z1]) - 2.0 * ze * wn * s[ZD1]
    out[Z2] = s[ZD2]
    out[ZD2] = wn * wn * (r2 - s[Z2]) - 2.0 * ze * wn * s[ZD2]
    if clamped:
        out[X] = 0.0
        out[V] = 0.0
        return
    f_stop = 0.0
    if x < 0.0:
        d = -x
        f_stop = max(p[K1] * d + p[K3] * d * d * d - p[C_STOP] * d * v, 0.0)
    elif x > stroke:
        d = x - stroke
        f_stop = -max(p[K1] * d + p[K3] * d * d * d + p[C_STOP] * d * v, 0.0)
    f_load = p[F_LOAD] if t >= p[T_LOAD] else 0.0
    force = s[P1] * a1 - s[P2] * a2 - P_ATM * (a1 - a2) - friction_force(v, p) + f_stop + f_load + p[MASS] * p[GX]
    out[X] = v
    out[V] = force / p[MASS]


@numba.njit(cache=True)
def _project(s, zi, zdi):
    if s[zi] > 5.0:
        s[zi] = 5.0
        s[zdi] = min(s[zdi], 0.0)
    elif s[zi] < -5.0:
        s[zi] = -5.0
        s[zdi] = max(s[zdi], 0.0)


@numba.njit(cache=True)
def advance(s, ring, head, t0, r1, r2, p, n_sub, period):
    """One control period of ``n_sub`` RK4 substeps; ``ring`` (n_delay × 4) holds the outgoing waves.

    ring[k] = (w_v1→c, w_c1→v, w_v2→c, w_c2→v) written ``n_delay`` substeps before it is read back
    as the incoming waves (c_c1, c_v1, c_c2, c_v2). Returns the new ring head.
    """
    h = period / n_sub
    n = s.shape[0]
    n_delay = ring.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    waves = np.empty(4)
    for j in range(n_sub):
        old = ring[head]
        waves[0] = old[1]  # at valve end 1: the wave the chamber end sent τ ago
        waves[1] = old[0]  # at chamber end 1: the wave the valve end sent τ ago
        waves[2] = old[3]
        waves[3] = old[2]
        t = t0 + j * h
        deriv(s, t, r1, r2, waves, p, k1)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * h * k1[i]
        deriv(tmp, t + 0.5 * h, r1, r2, waves, p, k2)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * h * k2[i]
        deriv(tmp, t + 0.5 * h, r1, r2, waves, p, k3)
        for i in range(n):
            tmp[i] = s[i] + h * k3[i]
        deriv(tmp, t + h, r1, r2, waves, p, k4)
        for i in range(n):
            s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _project(s, Z1, ZD1)
        _project(s, Z2, ZD2)
        # outgoing waves at the end of the substep: p_end + Z_c q = wave_in + 2 Z_c q
        zc = p[ZC]
        ql1 = line_end_flow(s[PV1], waves[0], p)
        qc1 = line_end_flow(s[P1], waves[1], p)
        ql2 = line_end_flow(s[PV2], waves[2], p)
        qc2 = line_end_flow(s[P2], waves[3], p)
        ring[head, 0] = waves[0] + 2.0 * zc * ql1
        ring[head, 1] = waves[1] + 2.0 * zc * qc1
        ring[head, 2] = waves[2] + 2.0 * zc * ql2
        ring[head, 3] = waves[3] + 2.0 * zc * qc2
        head = (head + 1) % n_delay
    return head


def adc(value, full_scale):
    """12-bit ADC over 0…full_scale (same unit)."""
    return min(max(round(value / full_scale * ADC_FULL), 0), int(ADC_FULL)) * full_scale / ADC_FULL


def dac(u):
    """12-bit DAC over 0…10 V; NaN gives 5 V."""
    if not math.isfinite(u):
        return 5.0
    return min(max(round(u / 10.0 * ADC_FULL), 0), int(ADC_FULL)) * 10.0 / ADC_FULL


class RigB:
    """Rig B behind the plant interface: ``reset(clamped)``, ``read()``, ``write(u1, u2)``, ``period``."""

    period = 1e-3

    def __init__(self, *, bore=0.032, rod=0.012, stroke=0.080, dead_volume_base=3.5e-6, dead_volume_rod=3.5e-6,
                 moving_mass=0.4, payload_mass=0.0, vertical=False, rod_down=True, supply_pressure=600e3,
                 step_load_time=0.0, step_load_force=0.0, seed=0, noise=True, line_length=1.5, line_bore=0.004,
                 rated_flow=350.0, overlaps=(0.42, 0.36, 0.34, 0.47), leakage=0.015, backlash=0.04,
                 regulator_droop=1e7, regulator_tau=0.03, spool_hz=90.0, spool_damping=0.7, coulomb=8.0,
                 static=11.0, viscous=40.0, substeps=20, position_noise=10e-6, pressure_noise=150.0,
                 pressure_range=690e3):
        if not (0 < rod < bore and stroke > 0 and moving_mass > 0 and payload_mass >= 0 and supply_pressure > P_ATM
                and line_length > 0 and line_bore > 0):
            raise ValueError("rig B: need 0 < rod < bore, stroke > 0, moving_mass > 0, payload_mass >= 0, "
                             "supply_pressure > atmospheric, line_length > 0, line_bore > 0")
        p = np.zeros(N_PARAM)
        p[A1] = math.pi / 4 * bore**2
        p[A2] = math.pi / 4 * (bore**2 - rod**2)
        p[STROKE], p[V01], p[V02], p[VNODE] = stroke, dead_volume_base, dead_volume_rod, 2e-6
        p[MASS] = moving_mass + payload_mass
        p[GX] = (G_ACC if rod_down else -G_ACC) if vertical else 0.0
        p[P_SET], p[TAU_REG], p[R_DROOP] = supply_pressure, regulator_tau, regulator_droop
        p[CDA1] = p[CDA2] = effective_area_for_rated_flow(rated_flow)
        p[LEAK] = leakage
        p[ON1], p[OP1], p[ON2], p[OP2] = overlaps
        p[WN], p[ZETA] = 2 * math.pi * spool_hz, spool_damping
        p[ALPHA_IN], p[ALPHA_OUT], p[ALPHA_V] = 1.4, 1.2, 1.25
        area = math.pi / 4 * line_bore**2
        half = 0.5 * line_length
        p[ZC] = SOUND / area
        p[RL_RHO] = 8.0 * MU_AIR * half / (math.pi * (0.5 * line_bore) ** 4)  # × 1/ρ
        p[RT_RHO] = 0.03 * half / (2.0 * line_bore * area**2)                  # × 1/ρ
        p[F_C], p[F_S], p[V_S], p[V_T], p[B_VISC] = coulomb, static, 0.01, 0.002, viscous
        p[K1], p[K3], p[C_STOP] = 2e6, 5e13, 2e6
        p[T_LOAD], p[F_LOAD] = step_load_time, step_load_force
        self.params = p
        #: what a user knows of the rig (SI): for a ``known.toml``
        self.geometry = {"bore": bore, "rod": rod, "stroke": stroke, "dead_volume_base": dead_volume_base,
                         "dead_volume_rod": dead_volume_rod, "moving_mass": moving_mass,
                         "payload_mass": payload_mass, "supply_pressure": supply_pressure}
        self.substeps = int(substeps)
        self.delay_substeps = max(1, round(line_length / SOUND / (self.period / self.substeps)))
        self.delay = self.delay_substeps * self.period / self.substeps
        self.ring = np.zeros((self.delay_substeps, 4))
        self.head = 0
        self.backlash = backlash
        self.noise = (position_noise, pressure_noise) if noise else (0.0, 0.0)
        self.pressure_range = pressure_range
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros(N_STATE)
        self.reference = np.zeros(2)
        self.t = 0.0
        self.reset(False)

    def reset(self, clamped: bool) -> None:
        """At rest at mid-stroke, everything downstream of the valves atmospheric, supply at its set point."""
        p, s = self.params, self.state
        p[CLAMPED] = 1.0 if clamped else 0.0
        s[:] = 0.0
        s[X] = 0.5 * p[STROKE]
        s[P1] = s[P2] = s[PV1] = s[PV2] = P_ATM
        s[PS] = p[P_SET]
        self.ring[:] = P_ATM
        self.head = 0
        self.reference[:] = 0.0
        self.t = 0.0

    def pressures(self):
        """True chamber (cylinder-port) pressures (p1, p2), Pa abs."""
        return self.state[P1], self.state[P2]

    def read(self):
        """The measurement of the current sample: (x m, p1 Pa abs, p2 Pa abs), noisy and 12-bit."""
        sx, sp = self.noise
        r = self.rng.standard_normal(3)
        return (adc(self.state[X] + sx * r[0], self.params[STROKE]),
                adc(self.state[P1] + sp * r[1], self.pressure_range),
                adc(self.state[P2] + sp * r[2], self.pressure_range))

    def write(self, u1, u2) -> None:
        """Apply the valve commands (V) through the DAC and the spool play for one period; advance the plant."""
        half = 0.5 * self.backlash
        for i, u in enumerate((dac(u1), dac(u2))):
            e = u - 5.0 - self.reference[i]
            if e > half:
                self.reference[i] = u - 5.0 - half
            elif e < -half:
                self.reference[i] = u - 5.0 + half
        self.head = advance(self.state, self.ring, self.head, self.t, self.reference[0], self.reference[1],
                            self.params, self.substeps, self.period)
        self.t += self.period


def make_plant(**options):
    """Rig B with ``options`` (keyword arguments of :class:`RigB`)."""
    return RigB(**options)
