"""Rig A, "32 mm class": a plant written independently of pneuservo (numpy + numba only).

Hardware it stands for: a 32 mm bore, 10 mm rod, 50 mm stroke double-acting cylinder with a
0.25 kg moving mass, two 3/3 proportional spool valves of 200 l/min ANR each with their
fittings (one per chamber), a position sensor over the stroke and two 0-690 kPa abs pressure sensors, 12-bit
converters, 1 kHz. Physics that pneuservo's plant (docs/plant.md) does not have:

**Valve flow** — the compressible orifice equation with a discharge coefficient (Perry's
Chemical Engineers' Handbook, "flow through orifices"; Sanville, "A new method of specifying
the flow capacity of pneumatic fluid power valves", 1971), mass flow from the higher to the
lower pressure:

    q = Cd·A · p_up / sqrt(T_up) · Φ(pr),   pr = p_down / p_up
    Φ = sqrt(γ/R · (2/(γ+1))^((γ+1)/(γ−1)))                    pr ≤ 0.528     (choked)
    Φ = sqrt(2γ/(R(γ−1))) · sqrt(pr^(2/γ) − pr^((γ+1)/γ))        0.528 < pr ≤ pr_l
    Φ = a·δ + b·δ²,  δ = 1 − pr                                pr_l < pr ≤ 1  (laminar region)

with a, b chosen so that Φ and dΦ/dpr are continuous at pr_l = 0.99 (Φ is then linear in
Δp at Δp → 0, so the flow is integrable by an explicit method; the sqrt law has an infinite
slope there). Cd·A_max = 3.3e-6 m² gives 200 l/min ANR at 6 → 5 bar gauge (the rating
point of Festo's MPYE datasheet, whose 1/8 valves are rated 350 and 700 l/min; 200 l/min
stands for such a valve with its fittings and keeps an open-loop slam at 8 V below 2 m/s).

**Port area** — each metering edge uncovers a row of circular ports; the open area is the
area of the circle segments the spool edge has passed, so it grows as travel^1.5 at first and
linearly only about half-open:

    f = clip((z − o)/(5 V − o), 0, 1),   A_open = A_max · S(2f),
    S(h) = [acos(1 − h) − (1 − h)·sqrt(2h − h²)] / π          (unit circle, segment height h)

Overlaps are asymmetric: base valve o_exhaust = 0.55 V, o_supply = 0.32 V; rod valve 0.38 V,
0.60 V. Leakage at the centre flows through the radial clearance of the covering land; its
area falls as the land covers more (laminar gap, conductance ∝ 1 / land length):
A_leak = ε·A_max · w / (w + covered), w = 0.3 V, ε = 1 %, covered = how far the edge is
inside its overlap (V).

**Spool** — 2nd order, 60 Hz, ζ = 0.8 (another bandwidth than pneuservo's 100 Hz), the
spool speed limited to 2000 V/s and its travel to ±5 V (projections after each substep);
the command passes a 12-bit DAC over 0-10 V.

**Chambers** — mass m and gas temperature T as states, the first law for an open system
with wall heat transfer (Bird, Stewart & Lightfoot, "Transport Phenomena", energy balance of
a control volume; Carneiro & de Almeida 2006, "Heat transfer evaluation of industrial
pneumatic cylinders", for the order of the coefficient):

    V1 = V01 + a1·x,  V2 = V02 + a2·(L − x),  p = m R T / V
    ṁ = Σ q_j                              (q_j > 0 into the chamber)
    m c_v Ṫ = Σ c_p T_src,j q_j − p V̇ + h_w A_w (T_w − T) − c_v T ṁ

T_src is the supply temperature for air coming from supply, ambient for air coming from
atmosphere, the chamber's own T for air leaving. A_w is the chamber's wall (bore, rod for
the rod side, two end faces), h_w = 30 W/(m²·K), T_w = 293.15 K. With h_w = 0 and the
valves shut the chamber is adiabatic (p·V^γ constant); with h_w > 0 a slow process tends to
isothermal, a fast one to adiabatic: a polytropic exponent between 1 and 1.4 that depends
on the motion, which pneuservo's fixed n cannot represent.

**Friction** — LuGre (Canudas de Wit, Olsson, Åström & Lischinsky, "A new model for control
of systems with friction", IEEE TAC 1995) with a Gaussian Stribeck curve and the bristle
damping fading with speed (Olsson et al., "Friction models and friction compensation",
Eur. J. Control 1998):

    g(v) = F_c + (F_s − F_c)·exp(−(v/v_s)²),   ż = v − σ0·|v|·z / g(v)
    F_f = σ0 z + σ1·exp(−(v/v_d)²)·ż + σ2 v

F_c = 6 N, F_s = 9 N, v_s = 8 mm/s, σ0 = 8e4 N/m, σ1 = 150 N·s/m, v_d = 10 mm/s,
σ2 = 25 N·s/m (seal friction of a 32 mm cylinder of the ISO 15552 class: some newtons).

**End stops** — Hunt & Crossley (ASME J. Appl. Mech. 1975) contact with Hertz exponent 1.5:
F = k δ^1.5 (1 + α δ̇), never pulling; k = 5e9 N/m^1.5, α = 0.5 s/m.

**Mechanics** — (m + m_payload) ẍ = p1 a1 − p2 a2 − p_atm (a1 − a2) − F_f + F_stop + F_load
+ (m + m_payload) g_x, g_x = +g with the rod pointing down (gravity extends), −g pointing up,
0 horizontal; F_load a step load F from time t_load after reset.

**Sensors** — position: noise 8 µm (1σ) → 12-bit ADC over 0…L; pressures: a first-order
sensor lag τ = 0.25 ms → noise 120 Pa → 12-bit ADC over 0…690 kPa abs.

**Numerics** — classical RK4, 20 substeps per 1 ms period (h = 50 µs). Largest |λ|h at the
defaults: laminar region at the dead volume ≈ 1.0, end-stop contact ω h ≈ 0.9, bristles
(σ0 |v| / F_c) h ≈ 0.7 at 1 m/s, all inside RK4's stability limit 2.78.

State (``RigA.state``): x, v (m, m/s), z (bristle, m), m1, T1, m2, T2 (kg, K), z1, ż1,
z2, ż2 (spool, V, V/s), and the integrated net inflows of each chamber M1, M2 (kg, for the
mass balance check).
"""

import math
import sys

import numba
import numpy as np

# Numba's cache rebuilds a compiled function's environment by importing its module by name. The
# tests import this file as ``transfer.rig_a``, pneuservo's plant backend under a name of its
# own: the kernels get one name that every process which has loaded the file can import.
sys.modules["pneuservo_transfer_rig_a"] = sys.modules[__name__]
__name__ = "pneuservo_transfer_rig_a"  # noqa: A001

GAMMA = 1.4
R_GAS = 287.0
CV = R_GAS / (GAMMA - 1.0)
CP = GAMMA * CV
P_ATM = 101325.0
T_AMB = 293.15
G_ACC = 9.81
RHO_ANR = 1.185  # kg/m³ at 20 °C, 1 atm (ISO 8778)
PR_CRIT = (2.0 / (GAMMA + 1.0)) ** (GAMMA / (GAMMA - 1.0))
PHI_CHOKED = math.sqrt(GAMMA / R_GAS * (2.0 / (GAMMA + 1.0)) ** ((GAMMA + 1.0) / (GAMMA - 1.0)))
PHI_SUB = math.sqrt(2.0 * GAMMA / (R_GAS * (GAMMA - 1.0)))
ADC_FULL = 4095.0

# state layout
X, V, ZB, M1, T1, M2, T2, Z1, ZD1, Z2, ZD2, MI1, MI2 = range(13)
N_STATE = 13

# parameter layout
(A1, A2, STROKE, V01, V02, D_BORE, D_ROD, MASS, GX, SUPPLY, T_SUP, CDA1, CDA2, LEAK, LEAK_LAND,
 ON1, OP1, ON2, OP2, WN, ZETA, ZD_MAX, PR_L, LAM_A, LAM_B, H_WALL, T_WALL, F_C, F_S, V_S, SIGMA0,
 SIGMA1, V_D, SIGMA2, K_STOP, ALPHA_STOP, T_LOAD, F_LOAD, CLAMPED) = range(39)
N_PARAM = 39


def _phi_sub(pr):
    return PHI_SUB * math.sqrt(pr ** (2.0 / GAMMA) - pr ** ((GAMMA + 1.0) / GAMMA))


def laminar_coefficients(pr_l):
    """(a, b) of Φ = a δ + b δ² (δ = 1 − pr) matching the subsonic law's value and slope at ``pr_l``."""
    d_l = 1.0 - pr_l
    f_l = _phi_sub(pr_l)
    e = 1e-7
    slope = (_phi_sub(pr_l - e) - _phi_sub(pr_l + e)) / (2 * e)  # dΦ/dδ
    b = (slope * d_l - f_l) / d_l**2
    a = slope - 2.0 * b * d_l
    return a, b


def effective_area_for_rated_flow(flow_l_min, p_up=7.013e5, p_down=6.013e5, t_up=T_AMB):
    """Cd·A (m²) that passes ``flow_l_min`` l/min ANR at the datasheet rating point (6 → 5 bar gauge)."""
    q = flow_l_min / 60000.0 * RHO_ANR
    return q / (p_up / math.sqrt(t_up) * _phi_sub(p_down / p_up))


@numba.njit(cache=True)
def orifice_flux(pr, pr_l, lam_a, lam_b):
    """Φ(pr) of the orifice equation, kg·K^0.5/(s·m²·Pa): q = Cd·A · p_up / sqrt(T_up) · Φ."""
    if pr <= PR_CRIT:
        return PHI_CHOKED
    if pr <= pr_l:
        return PHI_SUB * math.sqrt(pr ** (2.0 / GAMMA) - pr ** ((GAMMA + 1.0) / GAMMA))
    d = 1.0 - pr
    return lam_a * d + lam_b * d * d


@numba.njit(cache=True)
def orifice_flow(area, pa, ta, pb, tb, pr_l, lam_a, lam_b):
    """Mass flow a → b (kg/s, negative when b is higher) through effective area ``area`` (m²)."""
    if pa >= pb:
        return area * pa / math.sqrt(ta) * orifice_flux(pb / pa, pr_l, lam_a, lam_b)
    return -area * pb / math.sqrt(tb) * orifice_flux(pa / pb, pr_l, lam_a, lam_b)


@numba.njit(cache=True)
def segment_fraction(f):
    """Share of a circular port uncovered when the edge has crossed ``f`` (0…1) of its diameter."""
    if f <= 0.0:
        return 0.0
    if f >= 1.0:
        return 1.0
    h = 2.0 * f
    c = 1.0 - h
    return (math.acos(c) - c * math.sqrt(max(2.0 * h - h * h, 0.0))) / math.pi


@numba.njit(cache=True)
def port_areas(z, o_n, o_p, cda, leak, land):
    """Effective areas (m²) of the supply→chamber and chamber→exhaust paths at spool position ``z`` (V)."""
    a_leak = leak * cda
    a_sup = cda * segment_fraction((z - o_p) / (5.0 - o_p)) + a_leak * land / (land + max(o_p - z, 0.0))
    a_exh = cda * segment_fraction((-z - o_n) / (5.0 - o_n)) + a_leak * land / (land + max(o_n + z, 0.0))
    return a_sup, a_exh


@numba.njit(cache=True)
def lugre_force(v, zb, p):
    """LuGre friction force (N, opposing motion) and the bristle rate ż (m/s)."""
    g = p[F_C] + (p[F_S] - p[F_C]) * math.exp(-(v / p[V_S]) ** 2)
    zdot = v - p[SIGMA0] * abs(v) * zb / g
    force = p[SIGMA0] * zb + p[SIGMA1] * math.exp(-(v / p[V_D]) ** 2) * zdot + p[SIGMA2] * v
    return force, zdot


@numba.njit(cache=True)
def _chamber_rates(m, temp, vol, vdot, wall, z, o_n, o_p, cda, p_sup, p):
    """(ṁ, Ṫ) of one chamber and its pressure (Pa)."""
    press = m * R_GAS * temp / vol
    a_sup, a_exh = port_areas(z, o_n, o_p, cda, p[LEAK], p[LEAK_LAND])
    q_s = orifice_flow(a_sup, p_sup, p[T_SUP], press, temp, p[PR_L], p[LAM_A], p[LAM_B])
    q_e = orifice_flow(a_exh, press, temp, P_ATM, T_AMB, p[PR_L], p[LAM_A], p[LAM_B])
    h_in = CP * (p[T_SUP] if q_s >= 0.0 else temp) * q_s - CP * (temp if q_e >= 0.0 else T_AMB) * q_e
    mdot = q_s - q_e
    qdot = p[H_WALL] * wall * (p[T_WALL] - temp)
    tdot = (h_in - press * vdot + qdot - CV * temp * mdot) / (m * CV)
    return mdot, tdot, press


@numba.njit(cache=True)
def deriv(s, t, u1, u2, p, out):
    """Time derivative of the state ``s`` at time ``t`` (s) with spool commands u1, u2 (V) into ``out``."""
    x, v = s[X], s[V]
    a1, a2, stroke = p[A1], p[A2], p[STROKE]
    vol1 = p[V01] + a1 * x
    vol2 = p[V02] + a2 * (stroke - x)
    wall1 = math.pi * p[D_BORE] * vol1 / a1 + 2.0 * a1
    wall2 = math.pi * (p[D_BORE] + p[D_ROD]) * vol2 / a2 + 2.0 * a2
    clamped = p[CLAMPED] > 0.5
    vel = 0.0 if clamped else v
    md1, td1, p1 = _chamber_rates(s[M1], s[T1], vol1, a1 * vel, wall1, s[Z1], p[ON1], p[OP1], p[CDA1], p[SUPPLY], p)
    md2, td2, p2 = _chamber_rates(s[M2], s[T2], vol2, -a2 * vel, wall2, s[Z2], p[ON2], p[OP2], p[CDA2], p[SUPPLY], p)
    out[M1], out[T1], out[M2], out[T2] = md1, td1, md2, td2
    out[MI1], out[MI2] = md1, md2
    # spools: the valve's internal position loop
    wn, ze = p[WN], p[ZETA]
    out[Z1] = s[ZD1]
    out[ZD1] = wn * wn * (u1 - 5.0 - s[Z1]) - 2.0 * ze * wn * s[ZD1]
    out[Z2] = s[ZD2]
    out[ZD2] = wn * wn * (u2 - 5.0 - s[Z2]) - 2.0 * ze * wn * s[ZD2]
    if clamped:
        out[X] = 0.0
        out[V] = 0.0
        out[ZB] = 0.0
        return
    f_fric, zdot = lugre_force(v, s[ZB], p)
    f_stop = 0.0
    if x < 0.0:
        d = -x
        f_stop = max(p[K_STOP] * d * math.sqrt(d) * (1.0 - p[ALPHA_STOP] * v), 0.0)
    elif x > stroke:
        d = x - stroke
        f_stop = -max(p[K_STOP] * d * math.sqrt(d) * (1.0 + p[ALPHA_STOP] * v), 0.0)
    f_load = p[F_LOAD] if t >= p[T_LOAD] else 0.0
    force = p1 * a1 - p2 * a2 - P_ATM * (a1 - a2) - f_fric + f_stop + f_load + p[MASS] * p[GX]
    out[X] = v
    out[V] = force / p[MASS]
    out[ZB] = zdot


@numba.njit(cache=True)
def _project_spool(s, z_i, zd_i, zd_max):
    if s[zd_i] > zd_max:
        s[zd_i] = zd_max
    elif s[zd_i] < -zd_max:
        s[zd_i] = -zd_max
    if s[z_i] > 5.0:
        s[z_i] = 5.0
        s[zd_i] = min(s[zd_i], 0.0)
    elif s[z_i] < -5.0:
        s[z_i] = -5.0
        s[zd_i] = max(s[zd_i], 0.0)


@numba.njit(cache=True)
def advance(s, sens, t0, u1, u2, p, n_sub, period, tau_p):
    """One control period: ``n_sub`` RK4 substeps of the state ``s`` and the pressure sensors' lags ``sens``."""
    h = period / n_sub
    n = s.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    lag = 1.0 if tau_p <= 0.0 else 1.0 - math.exp(-h / tau_p)
    for j in range(n_sub):
        t = t0 + j * h
        deriv(s, t, u1, u2, p, k1)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * h * k1[i]
        deriv(tmp, t + 0.5 * h, u1, u2, p, k2)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * h * k2[i]
        deriv(tmp, t + 0.5 * h, u1, u2, p, k3)
        for i in range(n):
            tmp[i] = s[i] + h * k3[i]
        deriv(tmp, t + h, u1, u2, p, k4)
        for i in range(n):
            s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _project_spool(s, Z1, ZD1, p[ZD_MAX])
        _project_spool(s, Z2, ZD2, p[ZD_MAX])
        p1, p2 = chamber_pressures(s, p)
        sens[0] += lag * (p1 - sens[0])
        sens[1] += lag * (p2 - sens[1])


@numba.njit(cache=True)
def chamber_pressures(s, p):
    """(p1, p2), Pa abs, from the chambers' mass and temperature at rod position s[X]."""
    vol1 = p[V01] + p[A1] * s[X]
    vol2 = p[V02] + p[A2] * (p[STROKE] - s[X])
    return s[M1] * R_GAS * s[T1] / vol1, s[M2] * R_GAS * s[T2] / vol2


def adc(value, full_scale):
    """12-bit ADC over 0…full_scale: the reading (same unit)."""
    code = min(max(round(value / full_scale * ADC_FULL), 0), int(ADC_FULL))
    return code * full_scale / ADC_FULL


def dac(u):
    """12-bit DAC over 0…10 V (commands outside are clipped; NaN gives 5 V, the safe centre)."""
    if not math.isfinite(u):
        return 5.0
    return min(max(round(u / 10.0 * ADC_FULL), 0), int(ADC_FULL)) * 10.0 / ADC_FULL


class RigA:
    """Rig A behind the plant interface: ``reset(clamped)``, ``read()``, ``write(u1, u2)``, ``period``."""

    period = 1e-3

    def __init__(self, *, bore=0.032, rod=0.010, stroke=0.050, dead_volume_base=2.5e-6, dead_volume_rod=2.5e-6,
                 moving_mass=0.25, payload_mass=0.0, vertical=False, rod_down=True, supply_pressure=600e3,
                 step_load_time=0.0, step_load_force=0.0, seed=0, noise=True, rated_flow=200.0,
                 overlaps=(0.55, 0.32, 0.38, 0.60), leakage=0.01, heat_transfer=30.0, spool_hz=60.0,
                 spool_damping=0.8, coulomb=6.0, static=9.0, viscous=25.0, substeps=20, pressure_lag=0.25e-3,
                 position_noise=8e-6, pressure_noise=120.0, pressure_range=690e3):
        if not (0 < rod < bore and stroke > 0 and moving_mass > 0 and payload_mass >= 0 and supply_pressure > P_ATM):
            raise ValueError("rig A: need 0 < rod < bore, stroke > 0, moving_mass > 0, payload_mass >= 0, "
                             "supply_pressure > atmospheric")
        p = np.zeros(N_PARAM)
        p[A1] = math.pi / 4 * bore**2
        p[A2] = math.pi / 4 * (bore**2 - rod**2)
        p[STROKE], p[V01], p[V02], p[D_BORE], p[D_ROD] = stroke, dead_volume_base, dead_volume_rod, bore, rod
        p[MASS] = moving_mass + payload_mass
        p[GX] = (G_ACC if rod_down else -G_ACC) if vertical else 0.0
        p[SUPPLY], p[T_SUP] = supply_pressure, T_AMB
        p[CDA1] = p[CDA2] = effective_area_for_rated_flow(rated_flow)
        p[LEAK], p[LEAK_LAND] = leakage, 0.3
        p[ON1], p[OP1], p[ON2], p[OP2] = overlaps
        p[WN], p[ZETA], p[ZD_MAX] = 2 * math.pi * spool_hz, spool_damping, 2000.0
        p[PR_L] = 0.99
        p[LAM_A], p[LAM_B] = laminar_coefficients(p[PR_L])
        p[H_WALL], p[T_WALL] = heat_transfer, T_AMB
        p[F_C], p[F_S], p[V_S], p[SIGMA0], p[SIGMA1], p[V_D], p[SIGMA2] = coulomb, static, 0.008, 8e4, 150.0, 0.01, \
            viscous
        p[K_STOP], p[ALPHA_STOP] = 5e9, 0.5
        p[T_LOAD], p[F_LOAD] = step_load_time, step_load_force
        self.params = p
        #: what a user knows of the rig (SI): for a ``known.toml``
        self.geometry = {"bore": bore, "rod": rod, "stroke": stroke, "dead_volume_base": dead_volume_base,
                         "dead_volume_rod": dead_volume_rod, "moving_mass": moving_mass,
                         "payload_mass": payload_mass, "supply_pressure": supply_pressure}
        self.substeps = int(substeps)
        self.pressure_lag = pressure_lag
        self.noise = (position_noise, pressure_noise) if noise else (0.0, 0.0)
        self.pressure_range = pressure_range
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros(N_STATE)
        self.sensors = np.zeros(2)
        self.t = 0.0
        self.reset(False)

    @property
    def clamped(self):
        return self.params[CLAMPED] > 0.5

    def reset(self, clamped: bool) -> None:
        """At rest, chambers at atmospheric pressure and ambient temperature, spools centred, t = 0.

        ``clamped``: the rod held at mid-stroke for the whole run.
        """
        p, s = self.params, self.state
        p[CLAMPED] = 1.0 if clamped else 0.0
        s[:] = 0.0
        s[X] = 0.5 * p[STROKE]
        s[M1] = P_ATM * (p[V01] + p[A1] * s[X]) / (R_GAS * T_AMB)
        s[M2] = P_ATM * (p[V02] + p[A2] * (p[STROKE] - s[X])) / (R_GAS * T_AMB)
        s[T1] = s[T2] = T_AMB
        self.sensors[:] = P_ATM
        self.t = 0.0

    def pressures(self):
        """True chamber pressures (p1, p2), Pa abs."""
        return chamber_pressures(self.state, self.params)

    def read(self):
        """The measurement of the current sample: (x m, p1 Pa abs, p2 Pa abs), noisy and 12-bit."""
        sx, sp = self.noise
        r = self.rng.standard_normal(3)
        x = adc(self.state[X] + sx * r[0], self.params[STROKE])
        p1 = adc(self.sensors[0] + sp * r[1], self.pressure_range)
        p2 = adc(self.sensors[1] + sp * r[2], self.pressure_range)
        return x, p1, p2

    def write(self, u1, u2) -> None:
        """Apply the valve commands (V, 0-10, 5 = centre) through the DAC for one period and advance the plant."""
        advance(self.state, self.sensors, self.t, dac(u1), dac(u2), self.params, self.substeps, self.period,
                self.pressure_lag)
        self.t += self.period


def make_plant(**options):
    """Rig A with ``options`` (keyword arguments of :class:`RigA`)."""
    return RigA(**options)
