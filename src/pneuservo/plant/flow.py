"""ISO 6358 flow through one orifice: the flow function φ and the mass flow (no dynamics, no state).

The one definition of the ISO 6358 law in pneuservo, used by the valve model
(:mod:`pneuservo.plant.valve`) and by the controller's leakage shape
(:mod:`pneuservo.control.deadband`)::

    q = C · p_up · ρ_ANR · sqrt(T_ANR / T_up) · φ(p_down / p_up)
    φ(pr) = 1                                   for pr ≤ b       (choked)
          = (1 − ((pr − b)/(1 − b))²)^m         for b < pr ≤ pr_lam
          = φ(pr_lam) · (1 − pr)/(1 − pr_lam)   for pr_lam < pr ≤ 1 (linear laminar band)

``C`` sonic conductance (m³/(s·Pa)), ``b`` critical pressure ratio, ``m`` subsonic index.
The laminar band makes the flow smooth through zero pressure difference (docs/plant.md:
it keeps the plant's ODE non-stiff); ``pr_lam =`` :data:`PLAIN_ISO` (a band 1e-9 wide) gives
the plain ISO curve, the band only keeping ``(pr − b)/(1 − b)`` below 1 under rounding.
"""

from __future__ import annotations

import math

from .._jit import fma, inline, inline_ir, python_function
from ..constants import RHO_ANR, T_ANR

__all__ = ["flow_function", "flow_constants", "mass_flow", "PLAIN_ISO", "flow_function_kernel"]

#: start of a laminar band so narrow that φ is the plain ISO 6358 curve: a band of 1e-9
#: keeps r = (pr − b)/(1 − b) below 1 even when pr rounds to 1, so 1 − r² never goes
#: negative and the kernel needs no clamp (a clamp in the plant's RK4 step cost 3 % of a run)
PLAIN_ISO = 1.0 - 1e-9


@inline_ir
def _flow_function_squared(pr, b, m, pr_lam, inv_1mb, lam_slope):
    """φ(pr)² of ISO 6358 with a linear band on (pr_lam, 1]; pr ∈ [0, 1], result ∈ [0, 1].

    The square is what the plant needs: the mass flow's temperature factor enters squared
    too (:func:`_mass_flow`), so one square root serves both. ``inv_1mb`` = 1/(1 − b) and
    ``lam_slope`` = φ(pr_lam)/(1 − pr_lam) are precomputed (:func:`flow_constants`): no
    division in the plant's hot path.
    """
    if pr <= b:
        return 1.0
    if pr <= pr_lam:
        r = (pr - b) * inv_1mb
        s = fma(-r, r, 1.0)  # 1 − r² > 0: pr_lam < 1 keeps r < 1
        if m == 0.5:
            return s  # the common case without a pow()
        return s**(2.0 * m)
    # Linear (laminar) band: continuous at pr_lam, zero at pr = 1, finite slope.
    lin = lam_slope * (1.0 - pr)
    return lin * lin


@inline_ir
def flow_function_kernel(pr, b, m, pr_lam, inv_1mb, lam_slope):
    """φ(pr) of ISO 6358 (the square root of :func:`_flow_function_squared`); pr ∈ [0, 1], result ∈ [0, 1]."""
    return math.sqrt(_flow_function_squared(pr, b, m, pr_lam, inv_1mb, lam_slope))


@inline
def _mass_flow(c, p_a, inv_p_a, s2_a, p_b, inv_p_b, s2_b, b, m, pr_lam, inv_1mb, lam_slope):
    """Mass flow a → b (negative for b → a), kg/s; ISO 6358 with the upstream state.

    ``c`` conductance m³/(s·Pa); ``p_a``, ``p_b`` pressures Pa with ``inv_p_a``, ``inv_p_b``
    their reciprocals (1/Pa) and ``s2_a``, ``s2_b`` the squared temperature factors T_ANR / T
    (-), passed in so that each is computed once per derivative: the pressure ratio costs a
    product, not a division, and sqrt(T_ANR / T_up)·φ costs one square root,
    sqrt(s2_up·φ²) (the divide/square-root unit is what limits the plant's RK4 substep,
    docs/performance.md).
    """
    # One inlined copy of the flow function serves both directions: a quarter fewer
    # inlined bodies in the RK4 step (compile time), and sign·(c p_up ρ sqrt(s2_up φ²)) is
    # bit-identical to (−c)·p_up·ρ·sqrt(s2_up φ²) (IEEE products are symmetric under negation).
    if p_a >= p_b:
        if p_a <= 0.0:
            return 0.0
        sign = 1.0
        p_up = p_a
        s2_up = s2_a
        pr = p_b * inv_p_a
    else:
        sign = -1.0
        p_up = p_b
        s2_up = s2_b
        pr = p_a * inv_p_b
    phi2 = _flow_function_squared(pr, b, m, pr_lam, inv_1mb, lam_slope)
    return sign * (c * p_up * RHO_ANR * math.sqrt(s2_up * phi2))


def _flow_function_py(pr: float, b: float, m: float, pr_lam: float, inv_1mb: float, lam_slope: float) -> float:
    """:func:`flow_function_kernel` run as Python (no compilation for the callers that pack parameters)."""
    return math.sqrt(python_function(_flow_function_squared)(pr, b, m, pr_lam, inv_1mb, lam_slope))


def flow_constants(b: float, m: float, pr_lam: float = PLAIN_ISO) -> tuple[float, float, float, float]:
    """``(pr_lam, inv_1mb, phi_lam, lam_slope)`` of :func:`flow_function_kernel` for ``b``, ``m`` and a laminar band
    starting at ``pr_lam`` (:data:`PLAIN_ISO`: the plain ISO curve).

    Raises
    ------
    ValueError
        ``b`` not in (0, 1), ``m`` not positive, or ``pr_lam`` not in (b, 1).
    """
    if not (0.0 < b < 1.0 and m > 0.0 and b < pr_lam < 1.0):
        raise ValueError(f"ISO 6358 constants: need 0 < b < 1, m > 0, b < pr_lam < 1; got b = {b!r}, m = {m!r}, "
                         f"pr_lam = {pr_lam!r}")
    inv_1mb = 1.0 / (1.0 - b)
    phi_lam = _flow_function_py(pr_lam, b, m, pr_lam, inv_1mb, 0.0)
    lam_slope = phi_lam / (1.0 - pr_lam)
    return pr_lam, inv_1mb, phi_lam, lam_slope


def flow_function(pr: float, b: float, m: float = 0.5, pr_lam: float = PLAIN_ISO) -> float:
    """ISO 6358 φ(pr) (:func:`flow_function_kernel`), with a laminar band from ``pr_lam`` (1: none).

    Parameters
    ----------
    pr : float
        Pressure ratio downstream/upstream, 0 ≤ pr ≤ 1.
    b : float
        Critical pressure ratio, 0 < b < 1.
    m : float
        Subsonic index (0.5 for the classic elliptic curve).
    pr_lam : float
        Start of the laminar band, b < pr_lam < 1 (default: the plain ISO curve).
    """
    if not 0.0 <= pr <= 1.0:
        raise ValueError(f"pressure ratio pr = {pr!r}: must lie in [0, 1]")
    lam, inv_1mb, _, slope = flow_constants(b, m, pr_lam)
    return _flow_function_py(float(pr), b, m, lam, inv_1mb, slope)


def mass_flow(conductance: float, p_a: float, p_b: float, b: float, m: float = 0.5, pr_lam: float = PLAIN_ISO,
              t_a: float = T_ANR, t_b: float = T_ANR) -> float:
    """ISO 6358 mass flow from side a to side b through one path, kg/s (:func:`_mass_flow`).

    Parameters
    ----------
    conductance : float
        Sonic conductance C of the path, m³/(s·Pa).
    p_a, p_b : float
        Absolute pressures on the two sides, Pa (≥ 0).
    b, m, pr_lam : float
        Critical ratio, subsonic index, start of the laminar band (see :func:`flow_function`).
    t_a, t_b : float
        Gas temperatures on the two sides, K (the upstream one enters).

    Returns
    -------
    float
        Positive when air flows a → b, negative when b → a.
    """
    if not (p_a >= 0.0 and p_b >= 0.0 and t_a > 0.0 and t_b > 0.0):
        raise ValueError(f"mass_flow: pressures must be >= 0 Pa and temperatures > 0 K; got p_a = {p_a!r}, "
                         f"p_b = {p_b!r}, t_a = {t_a!r}, t_b = {t_b!r}")
    lam, inv_1mb, _, slope = flow_constants(b, m, pr_lam)
    s2_a, s2_b = T_ANR / t_a, T_ANR / t_b
    inv_a = 1.0 / p_a if p_a != 0.0 else math.inf
    inv_b = 1.0 / p_b if p_b != 0.0 else math.inf
    return python_function(_mass_flow)(conductance, p_a, inv_a, s2_a, p_b, inv_b, s2_b, b, m, lam, inv_1mb, slope)
