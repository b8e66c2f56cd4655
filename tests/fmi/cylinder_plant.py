"""A pneumatic cylinder written for these tests only, as a user would export their plant with pythonfmu.

It imports nothing of pneuservo: its own geometry, a St Venant-Wantzel orifice law (not ISO 6358),
first-order spools with an overlap, adiabatic chambers, viscous and tanh-smoothed Coulomb
friction, stiff end stops and a clamp at mid-stroke; RK4 in 10 substeps per 1 ms step. Its
variables carry its own names and units: rod position in mm, absolute chamber pressures in kPa.
"""

import ctypes
import math

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial

# pythonfmu 0.7's binary releases a reference to this module's namespace at every instantiation that it
# never took (docs/fmi.md): take one each time the script runs
ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))

GAMMA, R_AIR, TEMP = 1.4, 287.05, 293.15
P_SUPPLY, P_ATM = 6.2e5, 1.01325e5
BORE, ROD, STROKE, DEAD = 0.027, 0.008, 0.0508, 3.0e-6
A1 = math.pi / 4 * BORE ** 2
A2 = A1 - math.pi / 4 * ROD ** 2
MASS, VISCOUS, COULOMB = 0.15, 15.0, 1.0
END_STIFFNESS, END_DAMPING = 1.0e7, 2.0e3   # N/m, N·s/m (RK4 at 0.1 ms stays stable: h·sqrt(k/m) = 0.8)
FLOW = 2.26e-8          # kg/(s·Pa): mass flow per upstream pressure at full opening, choked
LEAK = 0.005            # share of FLOW through a centred spool, both ways
OVERLAP = 0.06          # share of the spool's half travel before a port opens
TAU_SPOOL = 1.6e-3      # s
R_CRIT = (2 / (GAMMA + 1)) ** (GAMMA / (GAMMA - 1))
R_LIN = 0.98            # above this pressure ratio the flow falls linearly to zero


def _psi_raw(r):
    return math.sqrt(max(r ** (2 / GAMMA) - r ** ((GAMMA + 1) / GAMMA), 0.0))


PSI_NORM = _psi_raw(R_CRIT)
PSI_LIN = _psi_raw(R_LIN) / PSI_NORM


def orifice(p_up, p_dn):
    """St Venant-Wantzel mass flow factor (kg/(s·Pa) per FLOW) from p_up to p_dn, signed."""
    if p_up < p_dn:
        return -orifice(p_dn, p_up)
    r = p_dn / p_up
    if r <= R_CRIT:
        psi = 1.0
    elif r < R_LIN:
        psi = _psi_raw(r) / PSI_NORM
    else:
        psi = PSI_LIN * (1.0 - r) / (1.0 - R_LIN)
    return p_up * psi


def chamber_flow(z, p):
    """Mass flow into a chamber at pressure p from a spool at opening z (-1..1, + fills), kg/s."""
    a_in = max(z - OVERLAP, 0.0) / (1 - OVERLAP) + LEAK
    a_out = max(-z - OVERLAP, 0.0) / (1 - OVERLAP) + LEAK
    return FLOW * (a_in * orifice(P_SUPPLY, p) - a_out * orifice(p, P_ATM))


class TestCylinder(Fmi2Slave):
    description = "test pneumatic cylinder (own flow law), mm and kPa"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.clamped = False
        self.ua = self.ub = 5.0
        self.f_load = 0.0
        self._rest()
        self.register_variable(Real("valve_a.u", causality=Fmi2Causality.input, start=5.0,
                                    getter=lambda: self.ua, setter=lambda v: setattr(self, "ua", v)))
        self.register_variable(Real("valve_b.u", causality=Fmi2Causality.input, start=5.0,
                                    getter=lambda: self.ub, setter=lambda v: setattr(self, "ub", v)))
        self.register_variable(Real("load.f", causality=Fmi2Causality.input, start=0.0,
                                    getter=lambda: self.f_load, setter=lambda v: setattr(self, "f_load", v)))
        self.register_variable(Boolean("clamped", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, start=False,
                                       getter=lambda: self.clamped, setter=lambda v: setattr(self, "clamped", v)))
        for name, get in (("rod.s", lambda: self.s[0] * 1e3), ("chamber_a.p", lambda: self.s[2] / 1e3),
                          ("chamber_b.p", lambda: self.s[3] / 1e3), ("rod.v", lambda: self.s[1])):
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                        getter=get))

    def _rest(self):
        # at mid-stroke, at rest, both chambers at the pressure a centred leak settles to
        p0 = 0.5 * (P_SUPPLY + P_ATM)
        self.s = [STROKE / 2, 0.0, p0, p0, 0.0, 0.0]

    def exit_initialization_mode(self):
        self._rest()

    def deriv(self, s, ua, ub, f):
        x, v, p1, p2, z1, z2 = s
        v1 = DEAD + A1 * x
        v2 = DEAD + A2 * (STROKE - x)
        if self.clamped:
            v = 0.0
            acc = 0.0
        else:
            force = p1 * A1 - p2 * A2 - P_ATM * (A1 - A2) - VISCOUS * v - COULOMB * math.tanh(v / 1e-3) + f
            # end caps: 1e7 N/m, damped near critically (a few 0.01 mm into the cap at full force)
            if x < 0.0:
                force += -END_STIFFNESS * x - END_DAMPING * v
            elif x > STROKE:
                force += -END_STIFFNESS * (x - STROKE) - END_DAMPING * v
            acc = force / MASS
        m1 = chamber_flow(z1, p1)
        m2 = chamber_flow(z2, p2)
        dp1 = GAMMA / v1 * (R_AIR * TEMP * m1 - p1 * A1 * v)
        dp2 = GAMMA / v2 * (R_AIR * TEMP * m2 + p2 * A2 * v)
        dz1 = ((ua - 5.0) / 5.0 - z1) / TAU_SPOOL
        dz2 = ((ub - 5.0) / 5.0 - z2) / TAU_SPOOL
        return (v, acc, dp1, dp2, dz1, dz2)

    def do_step(self, current_time, step_size):
        n = 10
        h = step_size / n
        ua = min(max(self.ua, 0.0), 10.0)
        ub = min(max(self.ub, 0.0), 10.0)
        s = self.s
        for _ in range(n):
            k1 = self.deriv(s, ua, ub, self.f_load)
            k2 = self.deriv([a + 0.5 * h * b for a, b in zip(s, k1)], ua, ub, self.f_load)
            k3 = self.deriv([a + 0.5 * h * b for a, b in zip(s, k2)], ua, ub, self.f_load)
            k4 = self.deriv([a + h * b for a, b in zip(s, k3)], ua, ub, self.f_load)
            s = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        self.s = s
        return True
