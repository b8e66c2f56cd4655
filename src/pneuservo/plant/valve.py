"""Proportional spool valve: spool dynamics, overlap deadband, ISO 6358 mass flow.

One valve per chamber (a Festo MPYE-5-1/8-HF-010-B 5/3 valve used as a 3/3 valve,
paper §3): the command ``u`` (0–10 V, 5 V = centre) drives a spool whose position ``z``
(volts-equivalent, −5…+5, 0 = centre) opens the supply→chamber path for
``z > overlap_positive`` and the chamber→exhaust path for ``z < −overlap_negative``.
Each path is an ISO 6358 orifice with sonic conductance ``C``, critical pressure ratio
``b`` and subsonic index ``m``, plus a linear (laminar) band near pressure ratio 1 so
that the flow is smooth through zero pressure difference. Leakage at centre flows
through both paths.

Kernels (private, SI units, no allocation): :func:`_flow_function`, :func:`_mass_flow`,
:func:`_valve_chamber_inflow`, :func:`_spool_accel`. The public part is
:class:`ValveParams` and the helpers :func:`mass_flow`, :func:`flow_function` and
:func:`conductance_from_rated_flow`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np

from ..constants import P_ATM, RHO_ANR, T_ANR
from ..params import ParameterError, spec, validate
from ..signals import index_constants

__all__ = [
    "ValveParams",
    "VP",
    "N_VALVE_PARAM",
    "SPOOL_TRAVEL",
    "conductance_from_rated_flow",
    "flow_function",
    "mass_flow",
    "RATED_FLOW_MPYE_HF",
    "RATED_P_UP",
    "RATED_P_DOWN",
]

#: Spool travel each side of centre in volts-equivalent (command 0–10 V about 5 V).
SPOOL_TRAVEL = 5.0

#: Festo MPYE-5-1/8-HF-010-B nominal flow, m³/s ANR (700 l/min, datasheet / paper §3).
RATED_FLOW_MPYE_HF = 700.0e-3 / 60.0
#: Rating condition: 6 bar gauge upstream → 5 bar gauge downstream (ISO 8778 / Festo),
#: in Pa absolute with the standard atmosphere.
RATED_P_UP = 6.0e5 + P_ATM
RATED_P_DOWN = 5.0e5 + P_ATM


def flow_function(pr: float, b: float, m: float, pr_lam: float) -> float:
    """ISO 6358 flow function φ(pr) with a linear laminar band (Python reference).

    Parameters
    ----------
    pr : float
        Pressure ratio downstream/upstream, 0 ≤ pr ≤ 1.
    b : float
        Critical pressure ratio, 0 < b < 1.
    m : float
        Subsonic index (0.5 for the classic elliptic curve).
    pr_lam : float
        Start of the laminar band, b < pr_lam < 1.

    Returns
    -------
    float
        φ ∈ [0, 1]: 1 when choked (pr ≤ b), the ISO 6358 curve for b < pr ≤ pr_lam, and a
        straight line from φ(pr_lam) down to 0 at pr = 1.
    """
    return _flow_function(pr, b, m, pr_lam, 1.0 / (1.0 - b), _phi_at(pr_lam, b, m) / (1.0 - pr_lam))


def _phi_at(pr: float, b: float, m: float) -> float:
    r = (pr - b) / (1.0 - b)
    return (1.0 - r * r) ** m


def conductance_from_rated_flow(
    q_anr: float = RATED_FLOW_MPYE_HF,
    p_up: float = RATED_P_UP,
    p_down: float = RATED_P_DOWN,
    b: float = 0.35,
    m: float = 0.5,
) -> float:
    """Sonic conductance C that passes a rated ANR volume flow (ISO 6358 inverted).

    Parameters
    ----------
    q_anr : float
        Rated volume flow at ANR conditions, m³/s (700 l/min = 1.1667e-2 m³/s).
    p_up, p_down : float
        Rating pressures, Pa absolute (defaults 7.013 → 6.013 bar abs, i.e. 6 → 5 bar gauge).
    b, m : float
        Critical pressure ratio and subsonic index assumed for the valve.

    Returns
    -------
    float
        C in m³/(s·Pa). For the defaults: pr = 0.857, φ = 0.625,
        C = 1.1667e-2 / (7.013e5 · 0.625) = 2.662e-8 m³/(s·Pa).

    Notes
    -----
    ISO 6358: Q_ANR = C · p_up · sqrt(T_ANR / T_up) · φ(p_down / p_up), rated at
    T_up = T_ANR. The laminar band does not reach pr = 0.857, so it does not enter.
    """
    pr = p_down / p_up
    phi = 1.0 if pr <= b else _phi_at(pr, b, m)
    return q_anr / (p_up * phi)


#: Default sonic conductance of the fully open MPYE-5-1/8-HF path, m³/(s·Pa) (derived
#: from the 700 l/min rating with b = 0.35, m = 0.5: ≈ 2.662e-8).
C_MAX_MPYE_HF = conductance_from_rated_flow()


class ValveParamIndex(IntEnum):
    """Offsets of one valve's block inside the packed rig parameters (see ``rig.P``; as ints: :data:`VP`)."""

    WN = 0          #: spool natural frequency, rad/s
    ZETA = 1        #: spool damping ratio, -
    OVL_NEG = 2     #: negative (exhaust-side) overlap, V
    OVL_POS = 3     #: positive (supply-side) overlap, V
    C_MAX = 4       #: conductance of a fully open path, m³/(s·Pa)
    C_LEAK = 5      #: leakage conductance at centre (each path), m³/(s·Pa)
    B = 6           #: critical pressure ratio, -
    M = 7           #: subsonic index, -
    PR_LAM = 8      #: start of the laminar band, -
    PHI_LAM = 9     #: φ(pr_lam), derived, -
    INV_1MB = 10    #: 1 / (1 − b), derived (saves a division per flow), -
    LAM_SLOPE = 11  #: φ(pr_lam) / (1 − pr_lam), derived slope of the laminar band, -
    INV_SPAN_NEG = 12  #: 1 / (5 − o_n), derived (opening fraction without a division), 1/V
    INV_SPAN_POS = 13  #: 1 / (5 − o_p), derived, 1/V


#: :class:`ValveParamIndex` as plain ints, for the kernels
ValveParam = index_constants(ValveParamIndex)
N_VALVE_PARAM = len(ValveParam)
#: an overlap's derived 1/span sits this far after it (:func:`_set_overlap`)
INV_SPAN_OFFSET = ValveParam.INV_SPAN_NEG - ValveParam.OVL_NEG
assert ValveParam.INV_SPAN_POS - ValveParam.OVL_POS == INV_SPAN_OFFSET


@dataclass(frozen=True)
class ValveParams:
    """One proportional spool valve (Festo MPYE-5-1/8-HF-010-B by default).

    Defaults are the base-side valve; :func:`pneuservo.plant.rig.default_rig` gives the
    rod-side valve its own overlaps. The overlaps are close to the learned deadband of
    paper Eq. 32, so in simulation the learned deadband can be compared with the truth.

    Notes
    -----
    Spool: z̈ = ωn²(u − 5 − z) − 2ζωn ż, |z| ≤ 5 V (travel stops). Opening fraction of
    the supply path (z − o_p)/(5 − o_p) for z > o_p, of the exhaust path (−z − o_n)/(5 − o_n)
    for z < −o_n; conductance C = C_leak + (C_max − C_leak)·fraction, so a fully open path
    has exactly C_max (the datasheet flow) and a closed one C_leak.
    """

    natural_frequency: float = spec(2 * math.pi * 100.0, "rad/s", 0.0, 1.0e4, "spool natural frequency ωn (100 Hz bandwidth, paper §3)", lo_open=True)
    damping_ratio: float = spec(0.7, "-", 0.0, 5.0, "spool damping ratio ζ", lo_open=True)
    overlap_negative: float = spec(0.50, "V", 0.0, 4.5, "overlap on the exhaust side o_n (spool must pass −o_n to open)")
    overlap_positive: float = spec(0.36, "V", 0.0, 4.5, "overlap on the supply side o_p (spool must pass +o_p to open)")
    sonic_conductance: float = spec(C_MAX_MPYE_HF, "m³/(s·Pa)", 0.0, 1.0e-5, "ISO 6358 C of a fully open path (700 l/min at 6→5 bar g)", lo_open=True)
    leakage_fraction: float = spec(0.015, "-", 0.0, 0.5, "leakage conductance at centre, fraction of C (each path)")
    critical_ratio: float = spec(0.35, "-", 0.0, 1.0, "ISO 6358 critical pressure ratio b", lo_open=True, hi_open=True)
    subsonic_index: float = spec(0.5, "-", 0.1, 1.0, "ISO 6358 subsonic index m")
    laminar_ratio: float = spec(0.99, "-", 0.0, 1.0, "pressure ratio where the linear laminar band starts (RK4 stability, docs/plant.md)", lo_open=True, hi_open=True)

    def __post_init__(self) -> None:
        validate(self)
        if self.laminar_ratio <= self.critical_ratio:
            raise ParameterError(
                f"ValveParams.laminar_ratio = {self.laminar_ratio!r}: must be larger than "
                f"critical_ratio = {self.critical_ratio!r}"
            )

    @property
    def leakage_conductance(self) -> float:
        """Leakage conductance of each path at centre, m³/(s·Pa)."""
        return self.leakage_fraction * self.sonic_conductance

    def pack_into(self, out: np.ndarray, base: int) -> None:
        """Write this valve's block (layout :class:`VP`) into ``out[base:base + N_VALVE_PARAM]``."""
        out[base + ValveParam.WN] = self.natural_frequency
        out[base + ValveParam.ZETA] = self.damping_ratio
        _set_overlap(out, base + ValveParam.OVL_NEG, self.overlap_negative)
        _set_overlap(out, base + ValveParam.OVL_POS, self.overlap_positive)
        out[base + ValveParam.C_MAX] = self.sonic_conductance
        out[base + ValveParam.C_LEAK] = self.leakage_conductance
        out[base + ValveParam.B] = self.critical_ratio
        out[base + ValveParam.M] = self.subsonic_index
        out[base + ValveParam.PR_LAM] = self.laminar_ratio
        out[base + ValveParam.PHI_LAM] = _phi_at(self.laminar_ratio, self.critical_ratio, self.subsonic_index)
        out[base + ValveParam.INV_1MB] = 1.0 / (1.0 - self.critical_ratio)
        out[base + ValveParam.LAM_SLOPE] = out[base + ValveParam.PHI_LAM] / (1.0 - self.laminar_ratio)

    def pack(self) -> np.ndarray:
        """This valve alone as float64[N_VALVE_PARAM] (layout :class:`VP`)."""
        out = np.zeros(N_VALVE_PARAM)
        self.pack_into(out, 0)
        return out

    def opening(self, z: float) -> tuple[float, float]:
        """Opening fractions (supply path, exhaust path) at spool position ``z`` (V)."""
        vp = self.pack()
        return _opening(z, vp[ValveParam.OVL_NEG], vp[ValveParam.OVL_POS], vp[ValveParam.INV_SPAN_NEG], vp[ValveParam.INV_SPAN_POS])

    def conductances(self, z: float) -> tuple[float, float]:
        """Conductances (supply path, exhaust path) at spool position ``z``, m³/(s·Pa)."""
        fs, fe = self.opening(z)
        cl, cm = self.leakage_conductance, self.sonic_conductance
        return cl + (cm - cl) * fs, cl + (cm - cl) * fe


def mass_flow(
    conductance: float,
    p_a: float,
    p_b: float,
    valve: ValveParams,
    t_a: float = T_ANR,
    t_b: float = T_ANR,
) -> float:
    """ISO 6358 mass flow from side a to side b through one path, kg/s.

    Parameters
    ----------
    conductance : float
        Sonic conductance C of the path, m³/(s·Pa).
    p_a, p_b : float
        Absolute pressures on the two sides, Pa.
    valve : ValveParams
        Supplies b, m and the laminar band.
    t_a, t_b : float
        Gas temperatures on the two sides, K (the upstream one enters).

    Returns
    -------
    float
        Positive when air flows a → b, negative when b → a.
    """
    vp = valve.pack()
    s_a, s_b = math.sqrt(T_ANR / t_a), math.sqrt(T_ANR / t_b)
    inv_a = 1.0 / p_a if p_a != 0.0 else math.inf
    inv_b = 1.0 / p_b if p_b != 0.0 else math.inf
    return _mass_flow(conductance, p_a, inv_a, s_a, p_b, inv_b, s_b,
                      vp[ValveParam.B], vp[ValveParam.M], vp[ValveParam.PR_LAM], vp[ValveParam.INV_1MB], vp[ValveParam.LAM_SLOPE])


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True, forceinline=True, error_model="numpy")
def _flow_function(pr, b, m, pr_lam, inv_1mb, lam_slope):
    """φ(pr) of ISO 6358 with a linear band on (pr_lam, 1]; pr ∈ [0, 1].

    ``inv_1mb`` = 1/(1 − b) and ``lam_slope`` = φ(pr_lam)/(1 − pr_lam) are packed
    constants (no divisions in the hot path).
    """
    if pr <= b:
        return 1.0
    if pr <= pr_lam:
        r = (pr - b) * inv_1mb
        s = 1.0 - r * r
        if m == 0.5:
            return math.sqrt(s)  # the common case without a pow()
        return s**m
    # Linear (laminar) band: continuous at pr_lam, zero at pr = 1, finite slope, so the
    # flow is smooth through zero pressure difference and the ODE stays non-stiff.
    return lam_slope * (1.0 - pr)


@numba.njit(cache=True, forceinline=True, error_model="numpy")
def _mass_flow(c, p_a, inv_p_a, s_a, p_b, inv_p_b, s_b, b, m, pr_lam, inv_1mb, lam_slope):
    """Mass flow a → b (negative for b → a), kg/s; ISO 6358 with the upstream state.

    ``inv_p_a``, ``inv_p_b`` are 1/p of the two sides (1/Pa) and ``s_a``, ``s_b`` their
    temperature factors sqrt(T_ANR / T), passed in so that each is computed once per
    derivative: the pressure ratio costs a product, not a division.
    """
    # One inlined copy of the flow function serves both directions: a quarter fewer
    # inlined bodies in the RK4 step (compile time), and sign·(c p_up ρ s_up φ) is
    # bit-identical to (−c)·p_up·ρ·s_up·φ (IEEE products are symmetric under negation).
    if p_a >= p_b:
        if p_a <= 0.0:
            return 0.0
        sign = 1.0
        p_up = p_a
        s_up = s_a
        pr = p_b * inv_p_a
    else:
        sign = -1.0
        p_up = p_b
        s_up = s_b
        pr = p_a * inv_p_b
    return sign * (c * p_up * RHO_ANR * s_up * _flow_function(pr, b, m, pr_lam, inv_1mb, lam_slope))


@numba.njit(cache=True, forceinline=True, error_model="numpy")
def _opening(z, o_n, o_p, inv_span_n, inv_span_p):
    """Opening fractions (supply, exhaust) in [0, 1] at spool position z (V).

    ``inv_span_*`` = 1/(5 − o_*) (packed by :func:`_set_overlap`): a vectorised batch
    evaluates both branches for every lane, and two divisions per valve per stage were
    a sixth of its divider time.
    """
    fs = 0.0
    fe = 0.0
    if z > o_p:
        fs = min((z - o_p) * inv_span_p, 1.0)
    elif z < -o_n:
        fe = min((-z - o_n) * inv_span_n, 1.0)
    return fs, fe


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
def _set_overlap(p, idx, value):
    """Write an overlap (V) at ``p[idx]`` (a VP.OVL_* slot) and its derived 1/span."""
    p[idx] = value
    p[idx + INV_SPAN_OFFSET] = 1.0 / (SPOOL_TRAVEL - value)


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
def _valve_chamber_inflow(z, p_ch, inv_p_ch, t_ch, s_ch, p_sup, inv_p_sup, t_sup, s_sup, p_exh, inv_p_exh, t_exh,
                          s_exh, p, base):
    """Mass inflow (kg/s) and enthalpy inflow / c_p (K·kg/s) of one chamber.

    Returns ``(w, e)``: w = net mass flow into the chamber through both paths;
    e = Σ q·T_upstream over both paths (inflow at the source temperature, outflow at the
    chamber temperature), as needed by the chamber energy balance. ``s_ch``, ``s_sup``,
    ``s_exh`` are sqrt(T_ANR / T) of the chamber, supply and exhaust air, ``inv_p_*`` the
    reciprocal pressures (1/Pa).
    """
    fs, fe = _opening(z, p[base + ValveParam.OVL_NEG], p[base + ValveParam.OVL_POS], p[base + ValveParam.INV_SPAN_NEG],
                      p[base + ValveParam.INV_SPAN_POS])
    c_leak = p[base + ValveParam.C_LEAK]
    c_span = p[base + ValveParam.C_MAX] - c_leak
    b = p[base + ValveParam.B]
    m = p[base + ValveParam.M]
    pr_lam = p[base + ValveParam.PR_LAM]
    inv_1mb = p[base + ValveParam.INV_1MB]
    lam_slope = p[base + ValveParam.LAM_SLOPE]
    # supply → chamber (reverse when the chamber is above supply)
    q_s = _mass_flow(c_leak + c_span * fs, p_sup, inv_p_sup, s_sup, p_ch, inv_p_ch, s_ch, b, m, pr_lam, inv_1mb, lam_slope)
    # exhaust → chamber (normally negative: the chamber empties to atmosphere)
    q_x = _mass_flow(c_leak + c_span * fe, p_exh, inv_p_exh, s_exh, p_ch, inv_p_ch, s_ch, b, m, pr_lam, inv_1mb, lam_slope)
    e = q_s * (t_sup if q_s > 0.0 else t_ch) + q_x * (t_exh if q_x > 0.0 else t_ch)
    return q_s + q_x, e


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
def _spool_accel(u, z, zd, p, base):
    """Spool acceleration (V/s²): 2nd-order response to the command u (0–10 V)."""
    wn = p[base + ValveParam.WN]
    u = min(max(u, 0.0), 2.0 * SPOOL_TRAVEL)  # the valve driver accepts 0–10 V only
    return wn * wn * (u - SPOOL_TRAVEL - z) - 2.0 * p[base + ValveParam.ZETA] * wn * zd

