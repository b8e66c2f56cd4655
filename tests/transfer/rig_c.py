"""Rig C, "40 mm, heavy": a plant written independently of pneuservo (numpy + numba only).

Hardware it stands for: a 40 mm bore, 16 mm rod, 100 mm stroke cylinder with a 1.5 kg
moving mass (a carriage on the rod), two proportional valves of the 350 l/min class
(Festo MPYE-5-1/8-LF), 300 l/min ANR each with their fittings, position and pressure sensors behind RC anti-alias filters, 12-bit
converters, 1 kHz. Physics that pneuservo's plant (docs/plant.md) does not have:

**Valve flow** — ISO 6358-1 (1989) with other constants per path: critical ratio b = 0.20
on the supply path, 0.25 on the exhaust path, subsonic index m = 0.7 on both, linear in Δp
above pr = 0.995 (value matched); mass flow q = C ρ_ANR p_up sqrt(T_ANR/T_up) φ(pr). The
sonic conductance C_max = 1.57e-8 m³/(s·Pa) gives 300 l/min ANR at 6 → 5 bar gauge with
these constants (Festo MPYE datasheet rating).

**Opening** — an empirical flow map: the conductance as a share of C_max against the share of
travel beyond the overlap, tabulated (as a valve's measured flow curve would be) and
interpolated linearly, progressive at first (a notched metering edge):

    travel share  0     0.05   0.1    0.2    0.4    0.7    1.0
    C / C_max     0     0.01   0.04   0.15   0.42   0.80   1.0

Overlaps exhaust / supply: base valve 0.45 / 0.30 V, rod valve 0.30 / 0.55 V; leakage 2 % of
C_max on each path at any spool position.

**Spool** — 2nd order, 40 Hz, ζ = 1 (a slower valve, critically damped) behind one period of
transport delay (a valve with a digital position controller acts on the previous period's
command), travel ±5 V; commands through a 12-bit DAC.

**Chambers** — air mass as the state and a barotropic (polytropic) gas: the pressure follows
the density, p = p_atm (ρ / ρ_atm)^n, n = 1.2, ρ = m / V (a polytropic process referred to
atmospheric air; "polytropic process" in any engineering thermodynamics text, e.g. Çengel &
Boles). The volume change enters through ρ; no temperature state, no energy balance.
Dead volumes 5 cm³ each.

**Friction** — pressure-loaded seals: the Coulomb level grows with the chamber pressures,
F_c = F_c0 + k_p (p1 + p2 − 2 p_atm) (lip seals pressed harder by the air they seal; e.g.
Belforte, Mattiazzo, Mauro & Tokashiki, "Measurement of friction force in pneumatic
cylinders", Tribotest 2003), regularised by an arctangent, plus viscous:
F_f = F_c (2/π) atan(v / 1 mm/s) + b v, F_c0 = 10 N, k_p = 1.5e-5 m², b = 60 N·s/m.

**End stops** — progressive bumpers: F = F0 (exp(δ/δ0) − 1) + c δ̇ (never pulling), F0 = 200 N,
δ0 = 0.1 mm, c = 500 N·s/m.

**Mechanics**, **loads**: as rig A (gravity along the rod when ``vertical``, a step load).

**Sensors** — first-order RC anti-alias filters (300 Hz) on all three channels, noise 15 µm and
200 Pa, 12-bit ADC over 0…L and 0…690 kPa abs.

**Numerics** — classical RK4, 10 substeps per period (h = 0.1 ms). Largest |λ|h at the
defaults: laminar band at the dead volume ≈ 0.6, friction slope ≈ 1.1, bumper ≈ 1.4 at a
full-speed impact.

State (``RigC.state``): x, v, m1, m2 (kg), z1, ż1, z2, ż2, M1, M2 (integrated net inflows).
"""

import math
import sys

import numba
import numpy as np

# Numba's cache rebuilds a compiled function's environment by importing its module by name. The
# tests import this file as ``transfer.rig_c``, pneuservo's plant backend under a name of its
# own: the kernels get one name that every process which has loaded the file can import.
sys.modules["pneuservo_transfer_rig_c"] = sys.modules[__name__]
__name__ = "pneuservo_transfer_rig_c"  # noqa: A001

P_ATM = 101325.0
T_AMB = 293.15
R_GAS = 287.0
RHO_ATM = P_ATM / (R_GAS * T_AMB)
RHO_ANR = 1.185
G_ACC = 9.81
PR_LIN = 0.995
ADC_FULL = 4095.0
MAP_SHARE = np.array([0.0, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0])
MAP_CONDUCTANCE = np.array([0.0, 0.01, 0.04, 0.15, 0.42, 0.80, 1.0])

X, V, M1, M2, Z1, ZD1, Z2, ZD2, MI1, MI2 = range(10)
N_STATE = 10

(A1, A2, STROKE, V01, V02, MASS, GX, SUPPLY, C_MAX, LEAK, B_SUP, B_EXH, M_SUB, ON1, OP1, ON2, OP2, WN, ZETA,
 N_POLY, F_C0, K_P, V_T, B_VISC, F0_STOP, D0_STOP, C_STOP, T_LOAD, F_LOAD, CLAMPED) = range(30)
N_PARAM = 30


def _phi(pr, b, m):
    return 1.0 if pr <= b else (1.0 - ((pr - b) / (1.0 - b)) ** 2) ** m


def conductance_for_rated_flow(flow_l_min, b=0.2, m=0.7, p_up=7.013e5, p_down=6.013e5):
    """C (m³/(s·Pa)) of ISO 6358 with ``b``, ``m`` passing ``flow_l_min`` l/min ANR at 6 → 5 bar gauge."""
    return flow_l_min / 60000.0 / (p_up * _phi(p_down / p_up, b, m))


@numba.njit(cache=True)
def iso_flow(c, b, m, pa, pb):
    """Mass flow a → b (kg/s, signed), ISO 6358 with conductance ``c`` (m³/(s·Pa)), air at T_AMB."""
    sign = 1.0
    if pb > pa:
        pa, pb, sign = pb, pa, -1.0
    pr = pb / pa
    if pr <= b:
        phi = 1.0
    elif pr <= PR_LIN:
        phi = (1.0 - ((pr - b) / (1.0 - b)) ** 2) ** m
    else:
        phi = (1.0 - ((PR_LIN - b) / (1.0 - b)) ** 2) ** m * (1.0 - pr) / (1.0 - PR_LIN)
    return sign * c * RHO_ANR * pa * phi


@numba.njit(cache=True)
def opening_share(f):
    """Conductance share of the flow map at travel share ``f`` beyond the overlap (0…1)."""
    if f <= 0.0:
        return 0.0
    if f >= 1.0:
        return 1.0
    return np.interp(f, MAP_SHARE, MAP_CONDUCTANCE)


@numba.njit(cache=True)
def chamber_pressure(m, vol, n):
    """Pa abs of ``m`` kg of air in ``vol`` m³, barotropic with exponent ``n``."""
    return P_ATM * (m / (vol * RHO_ATM)) ** n


@numba.njit(cache=True)
def _valve_inflow(z, press, p_sup, o_n, o_p, p):
    c_s = p[C_MAX] * (p[LEAK] + (1.0 - p[LEAK]) * opening_share((z - o_p) / (5.0 - o_p)))
    c_e = p[C_MAX] * (p[LEAK] + (1.0 - p[LEAK]) * opening_share((-z - o_n) / (5.0 - o_n)))
    return iso_flow(c_s, p[B_SUP], p[M_SUB], p_sup, press) - iso_flow(c_e, p[B_EXH], p[M_SUB], press, P_ATM)


@numba.njit(cache=True)
def deriv(s, t, r1, r2, p, out):
    """State derivative into ``out``; r1, r2 the spool references (V about centre)."""
    x, v = s[X], s[V]
    a1, a2, stroke = p[A1], p[A2], p[STROKE]
    p1 = chamber_pressure(s[M1], p[V01] + a1 * x, p[N_POLY])
    p2 = chamber_pressure(s[M2], p[V02] + a2 * (stroke - x), p[N_POLY])
    w1 = _valve_inflow(s[Z1], p1, p[SUPPLY], p[ON1], p[OP1], p)
    w2 = _valve_inflow(s[Z2], p2, p[SUPPLY], p[ON2], p[OP2], p)
    out[M1], out[M2], out[MI1], out[MI2] = w1, w2, w1, w2
    wn, ze = p[WN], p[ZETA]
    out[Z1] = s[ZD1]
    out[ZD1] = wn * wn * (r1 - s[Z1]) - 2.0 * ze * wn * s[ZD1]
    out[Z2] = s[ZD2]
    out[ZD2] = wn * wn * (r2 - s[Z2]) - 2.0 * ze * wn * s[ZD2]
    if p[CLAMPED] > 0.5:
        out[X] = 0.0
        out[V] = 0.0
        return
    f_c = p[F_C0] + p[K_P] * max(p1 + p2 - 2.0 * P_ATM, 0.0)
    f_fric = f_c * (2.0 / math.pi) * math.atan(v / p[V_T]) + p[B_VISC] * v
    f_stop = 0.0
    if x < 0.0:
        f_stop = max(p[F0_STOP] * (math.exp(-x / p[D0_STOP]) - 1.0) - p[C_STOP] * v, 0.0)
    elif x > stroke:
        f_stop = -max(p[F0_STOP] * (math.exp((x - stroke) / p[D0_STOP]) - 1.0) + p[C_STOP] * v, 0.0)
    f_load = p[F_LOAD] if t >= p[T_LOAD] else 0.0
    force = p1 * a1 - p2 * a2 - P_ATM * (a1 - a2) - f_fric + f_stop + f_load + p[MASS] * p[GX]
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
def chamber_pressures(s, p):
    """(p1, p2), Pa abs."""
    return (chamber_pressure(s[M1], p[V01] + p[A1] * s[X], p[N_POLY]),
            chamber_pressure(s[M2], p[V02] + p[A2] * (p[STROKE] - s[X]), p[N_POLY]))


@numba.njit(cache=True)
def advance(s, filt, t0, r1, r2, p, n_sub, period, tau_f):
    """One period of ``n_sub`` RK4 substeps; ``filt`` = the RC filters' outputs (x, p1, p2)."""
    h = period / n_sub
    n = s.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    lag = 1.0 - math.exp(-h / tau_f)
    for j in range(n_sub):
        t = t0 + j * h
        deriv(s, t, r1, r2, p, k1)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * h * k1[i]
        deriv(tmp, t + 0.5 * h, r1, r2, p, k2)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * h * k2[i]
        deriv(tmp, t + 0.5 * h, r1, r2, p, k3)
        for i in range(n):
            tmp[i] = s[i] + h * k3[i]
        deriv(tmp, t + h, r1, r2, p, k4)
        for i in range(n):
            s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _project(s, Z1, ZD1)
        _project(s, Z2, ZD2)
        p1, p2 = chamber_pressures(s, p)
        filt[0] += lag * (s[X] - filt[0])
        filt[1] += lag * (p1 - filt[1])
        filt[2] += lag * (p2 - filt[2])


def adc(value, full_scale):
    """12-bit ADC over 0…full_scale (same unit)."""
    return min(max(round(value / full_scale * ADC_FULL), 0), int(ADC_FULL)) * full_scale / ADC_FULL


def dac(u):
    """12-bit DAC over 0…10 V; NaN gives 5 V."""
    if not math.isfinite(u):
        return 5.0
    return min(max(round(u / 10.0 * ADC_FULL), 0), int(ADC_FULL)) * 10.0 / ADC_FULL


class RigC:
    """Rig C behind the plant interface: ``reset(clamped)``, ``read()``, ``write(u1, u2)``, ``period``."""

    period = 1e-3

    def __init__(self, *, bore=0.040, rod=0.016, stroke=0.100, dead_volume_base=5e-6, dead_volume_rod=5e-6,
                 moving_mass=1.5, payload_mass=0.0, vertical=False, rod_down=True, supply_pressure=600e3,
                 step_load_time=0.0, step_load_force=0.0, seed=0, noise=True, rated_flow=300.0,
                 overlaps=(0.45, 0.30, 0.30, 0.55), leakage=0.02, spool_hz=40.0, spool_damping=1.0,
                 polytropic=1.2, coulomb=10.0, seal_area=1.5e-5, viscous=60.0, substeps=10, filter_hz=300.0,
                 position_noise=15e-6, pressure_noise=200.0, pressure_range=690e3):
        if not (0 < rod < bore and stroke > 0 and moving_mass > 0 and payload_mass >= 0 and supply_pressure > P_ATM):
            raise ValueError("rig C: need 0 < rod < bore, stroke > 0, moving_mass > 0, payload_mass >= 0, "
                             "supply_pressure > atmospheric")
        p = np.zeros(N_PARAM)
        p[A1] = math.pi / 4 * bore**2
        p[A2] = math.pi / 4 * (bore**2 - rod**2)
        p[STROKE], p[V01], p[V02] = stroke, dead_volume_base, dead_volume_rod
        p[MASS] = moving_mass + payload_mass
        p[GX] = (G_ACC if rod_down else -G_ACC) if vertical else 0.0
        p[SUPPLY] = supply_pressure
        p[B_SUP], p[B_EXH], p[M_SUB] = 0.20, 0.25, 0.7
        p[C_MAX] = conductance_for_rated_flow(rated_flow, p[B_SUP], p[M_SUB])
        p[LEAK] = leakage
        p[ON1], p[OP1], p[ON2], p[OP2] = overlaps
        p[WN], p[ZETA] = 2 * math.pi * spool_hz, spool_damping
        p[N_POLY] = polytropic
        p[F_C0], p[K_P], p[V_T], p[B_VISC] = coulomb, seal_area, 1e-3, viscous
        p[F0_STOP], p[D0_STOP], p[C_STOP] = 200.0, 1e-4, 500.0
        p[T_LOAD], p[F_LOAD] = step_load_time, step_load_force
        self.params = p
        #: what a user knows of the rig (SI): for a ``known.toml``
        self.geometry = {"bore": bore, "rod": rod, "stroke": stroke, "dead_volume_base": dead_volume_base,
                         "dead_volume_rod": dead_volume_rod, "moving_mass": moving_mass,
                         "payload_mass": payload_mass, "supply_pressure": supply_pressure}
        self.substeps = int(substeps)
        self.tau_filter = 1.0 / (2 * math.pi * filter_hz)
        self.noise = (position_noise, pressure_noise) if noise else (0.0, 0.0)
        self.pressure_range = pressure_range
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros(N_STATE)
        self.filters = np.zeros(3)
        self.pending = np.zeros(2)  # the command the valves act on in the next period (transport delay)
        self.t = 0.0
        self.reset(False)

    def reset(self, clamped: bool) -> None:
        """At rest at mid-stroke, chambers atmospheric, spools centred, t = 0."""
        p, s = self.params, self.state
        p[CLAMPED] = 1.0 if clamped else 0.0
        s[:] = 0.0
        s[X] = 0.5 * p[STROKE]
        s[M1] = RHO_ATM * (p[V01] + p[A1] * s[X])
        s[M2] = RHO_ATM * (p[V02] + p[A2] * (p[STROKE] - s[X]))
        self.filters[:] = (s[X], P_ATM, P_ATM)
        self.pending[:] = 0.0
        self.t = 0.0

    def pressures(self):
        """True chamber pressures (p1, p2), Pa abs."""
        return chamber_pressures(self.state, self.params)

    def read(self):
        """The measurement of the current sample: (x m, p1 Pa abs, p2 Pa abs), filtered, noisy, 12-bit."""
        sx, sp = self.noise
        r = self.rng.standard_normal(3)
        return (adc(self.filters[0] + sx * r[0], self.params[STROKE]),
                adc(self.filters[1] + sp * r[1], self.pressure_range),
                adc(self.filters[2] + sp * r[2], self.pressure_range))

    def write(self, u1, u2) -> None:
        """Queue the commands (V) for the next period; advance one period on the previous period's commands."""
        r1, r2 = self.pending
        self.pending[:] = (dac(u1) - 5.0, dac(u2) - 5.0)
        advance(self.state, self.filters, self.t, r1, r2, self.params, self.substeps, self.period, self.tau_filter)
        self.t += self.period


def make_plant(**options):
    """Rig C with ``options`` (keyword arguments of :class:`RigC`)."""
    return RigC(**options)
