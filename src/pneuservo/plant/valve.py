"""Proportional spool valve: spool dynamics, overlap deadband, flow through its two paths.

One valve per chamber (a Festo MPYE-5-1/8-HF-010-B 5/3 valve used as a 3/3 valve,
paper §3): the command ``u`` (0–10 V, 5 V = centre) drives a spool whose position ``z``
(volts-equivalent, −5…+5, 0 = centre) opens the supply→chamber path for
``z > overlap_positive`` and the chamber→exhaust path for ``z < −overlap_negative``.
Each path is an ISO 6358 orifice (:mod:`pneuservo.plant.flow`) with sonic conductance
``C``, critical pressure ratio ``b`` and subsonic index ``m``, plus a linear (laminar)
band near pressure ratio 1 so that the flow is smooth through zero pressure difference.
Leakage at centre flows through both paths.

Kernels (private, SI units, no allocation): :func:`_opening`, :func:`_valve_chamber_inflow`,
:func:`_spool_accel`, and :func:`set_overlap` (public: the valve-wear contract of the
closed loop). The Python part is :class:`ValveParams` and :func:`conductance_from_rated_flow`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .._jit import fma, inline, inline_ir
from ..constants import P_ATM, T_ANR
from ..layouts import index_constants
from ..params import ParameterError, spec, validate
from .flow import _flow_function_py, _mass_flow, flow_constants

__all__ = [
    "ValveParams",
    "ValveParamIndex",
    "ValveParam",
    "N_VALVE_PARAM",
    "SPOOL_TRAVEL",
    "INV_SPAN_OFFSET",
    "conductance_from_rated_flow",
    "set_overlap",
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
    lam, inv_1mb, _, slope = flow_constants(b, m)
    phi = _flow_function_py(pr, b, m, lam, inv_1mb, slope)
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
    SHAPE = 14      #: opening shape s (0: linear), -


#: :class:`ValveParamIndex` as plain ints, for the kernels
ValveParam = index_constants(ValveParamIndex)
N_VALVE_PARAM = len(ValveParamIndex)
#: an overlap's derived 1/span sits this far after it (:func:`set_overlap`)
INV_SPAN_OFFSET = ValveParam.INV_SPAN_NEG - ValveParam.OVL_NEG
assert ValveParam.INV_SPAN_POS - ValveParam.OVL_POS == INV_SPAN_OFFSET


@dataclass(frozen=True)
class ValveParams:
    """One proportional spool valve (Festo MPYE-5-1/8-HF-010-B by default).

    Defaults are the base-side valve; :func:`pneuservo.plant.rig.default_rig` gives the
    rod-side valve its own overlaps. The overlaps are chosen so that the paper's calibration
    programme learns the deadband of paper Eq. 32 (docs/plant.md, "Valve overlaps"), so in
    simulation the learned deadband can be compared both with the paper and with the truth.

    Notes
    -----
    Spool: z̈ = ωn²(u − 5 − z) − 2ζωn ż, |z| ≤ 5 V (travel stops). Opening fraction of
    the supply path f = (z − o_p)/(5 − o_p) for z > o_p, of the exhaust path (−z − o_n)/(5 − o_n)
    for z < −o_n; with an opening shape s the path opens as f + s·f(1 − f)(2f − 1) (s = 1:
    3f² − 2f³, slow at both ends as a round port; monotone for |s| ≤ 1); conductance
    C = C_leak + (C_max − C_leak)·fraction, so a fully open path has exactly C_max (the
    datasheet flow) and a closed one C_leak.
    """

    natural_frequency: float = spec(2 * math.pi * 100.0, "rad/s", 0.0, 1.0e4, "spool natural frequency ωn (100 Hz bandwidth, paper §3)", lo_open=True)
    damping_ratio: float = spec(0.7, "-", 0.0, 5.0, "spool damping ratio ζ", lo_open=True)
    overlap_negative: float = spec(0.436, "V", 0.0, 4.5, "overlap on the exhaust side o_n (spool must pass −o_n to open)")
    overlap_positive: float = spec(0.295, "V", 0.0, 4.5, "overlap on the supply side o_p (spool must pass +o_p to open)")
    sonic_conductance: float = spec(C_MAX_MPYE_HF, "m³/(s·Pa)", 0.0, 1.0e-5, "ISO 6358 C of a fully open path (700 l/min at 6→5 bar g)", lo_open=True)
    leakage_fraction: float = spec(0.015, "-", 0.0, 0.5, "leakage conductance at centre, fraction of C (each path)")
    critical_ratio: float = spec(0.35, "-", 0.0, 1.0, "ISO 6358 critical pressure ratio b", lo_open=True, hi_open=True)
    subsonic_index: float = spec(0.5, "-", 0.1, 1.0, "ISO 6358 subsonic index m")
    laminar_ratio: float = spec(0.99, "-", 0.0, 1.0, "pressure ratio where the linear laminar band starts (RK4 stability, docs/plant.md)", lo_open=True, hi_open=True)
    opening_shape: float = spec(0.0, "-", -1.0, 1.0, "S-shape of each path's opening: 0 linear in spool travel; 1 slow at both ends (3f² − 2f³, as round ports); −1 fast at both ends")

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
        set_overlap(out, base + ValveParam.OVL_NEG, self.overlap_negative)
        set_overlap(out, base + ValveParam.OVL_POS, self.overlap_positive)
        out[base + ValveParam.C_MAX] = self.sonic_conductance
        out[base + ValveParam.C_LEAK] = self.leakage_conductance
        out[base + ValveParam.B] = self.critical_ratio
        out[base + ValveParam.M] = self.subsonic_index
        out[base + ValveParam.PR_LAM] = self.laminar_ratio
        _, inv_1mb, phi_lam, lam_slope = flow_constants(self.critical_ratio, self.subsonic_index, self.laminar_ratio)
        out[base + ValveParam.PHI_LAM] = phi_lam
        out[base + ValveParam.INV_1MB] = inv_1mb
        out[base + ValveParam.LAM_SLOPE] = lam_slope
        out[base + ValveParam.SHAPE] = self.opening_shape

    def pack(self) -> np.ndarray:
        """This valve alone as float64[N_VALVE_PARAM] (layout :class:`VP`)."""
        out = np.zeros(N_VALVE_PARAM)
        self.pack_into(out, 0)
        return out

    def opening(self, z: float) -> tuple[float, float]:
        """Opening fractions (supply path, exhaust path) at spool position ``z`` (V)."""
        vp = self.pack()
        return _opening(z, vp[ValveParam.OVL_NEG], vp[ValveParam.OVL_POS], vp[ValveParam.INV_SPAN_NEG], vp[ValveParam.INV_SPAN_POS],
                        vp[ValveParam.SHAPE])

    def mass_flow(self, conductance: float, p_a: float, p_b: float, t_a: float = T_ANR, t_b: float = T_ANR) -> float:
        """Mass flow a → b (kg/s) through one of this valve's paths with conductance ``conductance``
        (m³/(s·Pa)) between pressures ``p_a``, ``p_b`` (Pa abs) at temperatures ``t_a``, ``t_b`` (K)."""
        from .flow import mass_flow

        return mass_flow(conductance, p_a, p_b, self.critical_ratio, self.subsonic_index, self.laminar_ratio, t_a, t_b)

    def conductances(self, z: float) -> tuple[float, float]:
        """Conductances (supply path, exhaust path) at spool position ``z``, m³/(s·Pa)."""
        fs, fe = self.opening(z)
        cl, cm = self.leakage_conductance, self.sonic_conductance
        return cl + (cm - cl) * fs, cl + (cm - cl) * fe


# --------------------------------------------------------------------------- kernels


@inline_ir
def _opening(z, o_n, o_p, inv_span_n, inv_span_p, shape):
    """Opening fractions (supply, exhaust) in [0, 1] at spool position z (V).

    ``inv_span_*`` = 1/(5 − o_*) (packed by :func:`set_overlap`): a vectorised batch
    evaluates both branches for every lane, and two divisions per valve per stage were
    a sixth of its divider time. ``shape`` s bends each fraction f to f + s·f(1 − f)(2f − 1)
    (:class:`ValveParams`); s = 0 leaves it exactly linear (and the block kernels, which fix
    s at 0, without the extra work).
    """
    fs = 0.0
    fe = 0.0
    if z > o_p:
        fs = min((z - o_p) * inv_span_p, 1.0)
    elif z < -o_n:
        fe = min((-z - o_n) * inv_span_n, 1.0)
    if shape != 0.0:
        fs = fma(shape * fs * (1.0 - fs), 2.0 * fs - 1.0, fs)
        fe = fma(shape * fe * (1.0 - fe), 2.0 * fe - 1.0, fe)
    return fs, fe


@inline
def set_overlap(p, idx, value):
    """Write an overlap (V) at ``p[idx]`` (a ``ValveParam.OVL_*`` slot of packed rig parameters) and its
    derived 1/span; the closed loops call it for valve wear (a drifting overlap)."""
    p[idx] = value
    p[idx + INV_SPAN_OFFSET] = 1.0 / (SPOOL_TRAVEL - value)


@inline
def _valve_chamber_inflow(z, p_ch, inv_p_ch, t_ch, s2_ch, p_sup, inv_p_sup, t_sup, s2_sup, p_exh, inv_p_exh, t_exh,
                          s2_exh, p, base):
    """Mass inflow (kg/s) and enthalpy inflow / c_p (K·kg/s) of one chamber.

    Returns ``(w, e)``: w = net mass flow into the chamber through both paths;
    e = Σ q·T_upstream over both paths (inflow at the source temperature, outflow at the
    chamber temperature), as needed by the chamber energy balance. ``s2_ch``, ``s2_sup``,
    ``s2_exh`` are T_ANR / T of the chamber, supply and exhaust air (the squared
    temperature factors of ISO 6358), ``inv_p_*`` the reciprocal pressures (1/Pa).
    """
    fs, fe = _opening(z, p[base + ValveParam.OVL_NEG], p[base + ValveParam.OVL_POS], p[base + ValveParam.INV_SPAN_NEG],
                      p[base + ValveParam.INV_SPAN_POS], p[base + ValveParam.SHAPE])
    c_leak = p[base + ValveParam.C_LEAK]
    c_span = p[base + ValveParam.C_MAX] - c_leak
    b = p[base + ValveParam.B]
    m = p[base + ValveParam.M]
    pr_lam = p[base + ValveParam.PR_LAM]
    inv_1mb = p[base + ValveParam.INV_1MB]
    lam_slope = p[base + ValveParam.LAM_SLOPE]
    # supply → chamber (reverse when the chamber is above supply)
    q_s = _mass_flow(fma(c_span, fs, c_leak), p_sup, inv_p_sup, s2_sup, p_ch, inv_p_ch, s2_ch, b, m, pr_lam, inv_1mb, lam_slope)
    # exhaust → chamber (normally negative: the chamber empties to atmosphere)
    q_x = _mass_flow(fma(c_span, fe, c_leak), p_exh, inv_p_exh, s2_exh, p_ch, inv_p_ch, s2_ch, b, m, pr_lam, inv_1mb, lam_slope)
    e = fma(q_s, t_sup if q_s > 0.0 else t_ch, q_x * (t_exh if q_x > 0.0 else t_ch))
    return q_s + q_x, e


@inline_ir
def _spool_accel(u, z, zd, p, base):
    """Spool acceleration (V/s²): 2nd-order response to the command u (0–10 V)."""
    wn = p[base + ValveParam.WN]
    u = min(max(u, 0.0), 2.0 * SPOOL_TRAVEL)  # the valve driver accepts 0–10 V only
    return wn * wn * (u - SPOOL_TRAVEL - z) - 2.0 * p[base + ValveParam.ZETA] * wn * zd

