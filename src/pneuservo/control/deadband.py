"""Adaptive spool-valve deadband model (paper Eq. 9-16, 29; docs/controller.md §5).

One model per valve. It maps the valve command relative to centre, ``u = command − 5 V``,
to a "mass flow" in volt-equivalents (the outer regions have slope 1; the force-loop
gains convert a physical flow demand into this unit)::

    region A  u ≤ −d_n      ṁ = b0 + u + (1 − 1/n)·d_n
    region B  −d_n < u ≤ 0  ṁ = b0 + u^n / (n·d_n^(n−1))
    region C  0 < u ≤ d_p   ṁ = b0 + u^n / (n·d_p^(n−1))
    region D  u > d_p       ṁ = b0 + u − (1 − 1/n)·d_p

with an odd power ``n`` ∈ {3, 5, 7, 9}. This generalises Eq. 10-13: imposing slope 1 at
``u = d`` and the steepness ``y(d) = d/n`` gives ``b1 = 0``, ``b2 = 1/(n d^(n−1))`` and the
linear-region offset ``(1 − 1/n)·d``; for ``n = 5`` these are the paper's ``1/(5 d⁴)`` and
``4/5``. The curve is C¹ at ``±d`` (value ``b0 ∓ d/n``, slope 1) and strictly increasing.

Parameter vector ``B = [1, b0, d_n, d_p]`` (Eq. 15); the first entry is the constant 1 and
is never adapted (``G_Ψ[0,0] = 0``). ``d_n`` and ``d_p`` are both positive magnitudes (the
negative boundary is at ``u = −d_n``).

Regressor and sign convention (decided here, see docs/controller.md §5)
-----------------------------------------------------------------------
The update law (Eq. 27/29), discretised by forward Euler at the control period ``T``::

    B ← B + T · G_Ψ · (a/v) · φᵀ · f̃,     f̃ = f − f_d

is a gradient law: it is Lyapunov-consistent when ``φ`` is the sensitivity ``∂ṁ/∂B`` of
the model (then an excess force ``f̃ > 0`` raises the predicted flow, so the inverse asks
for less command next time). In regions A and D the paper's regressor (Eq. 15 with the
corrections of docs/controller.md §5) *is* that sensitivity. In the spline regions B and C it is not:
the paper's entry ``u^n/(n d̂^n)`` (times ``d``) has the opposite sign of the true
sensitivity ``∂ṁ/∂d = −(n−1)·u^n/(n d^n)``, so it pushes ``d`` the wrong way whenever the
desired flow lies inside the deadband. The default regressor (``REG_SENSITIVITY``) uses the
sensitivity, with ``d`` held at its current estimate; ``REG_PAPER`` reproduces Eq. 15/29
literally for comparison.
"""

from __future__ import annotations

import numpy as np

from .._jit import inline, inline_ir
from ..plant.flow import flow_constants, flow_function_kernel

__all__ = [
    "REGION_A",
    "REGION_B",
    "REGION_C",
    "REGION_D",
    "REG_SENSITIVITY",
    "REG_PAPER",
    "POWERS",
    "forward",
    "inverse",
    "region_of_flow",
    "regressor",
    "update",
    "leak_shape",
]

#: Region codes (Fig. 3): A linear negative, B spline negative, C spline positive, D linear positive.
REGION_A = 0
REGION_B = 1
REGION_C = 2
REGION_D = 3

#: Regressor choice for the update law: true sensitivity ∂ṁ/∂B (default) or Eq. 15/29 literally.
REG_SENSITIVITY = 0
REG_PAPER = 1

#: Allowed odd spline powers (paper §2.5 note after Eq. 9).
POWERS = (3, 5, 7, 9)


@inline_ir
def _ipow(x, n):
    # integer power by repeated multiplication: exact-order result, no pow() edge cases
    r = 1.0
    for _ in range(n):
        r *= x
    return r


@inline_ir
def _forward(u, b0, dn, dp, n):
    """Model flow ṁ (V-equivalent) for command ``u`` (V from centre); Eq. 12-15 for power n."""
    c = 1.0 - 1.0 / n
    if u <= -dn:
        return b0 + u + c * dn
    if u <= 0.0:
        return b0 + _ipow(u, n) / (n * _ipow(dn, n - 1))
    if u <= dp:
        return b0 + _ipow(u, n) / (n * _ipow(dp, n - 1))
    return b0 + u - c * dp


@inline_ir
def _region_of_flow(mdot, b0, dn, dp, n):
    """Region (A-D) in which the desired flow lies; Eq. 16 tests on ``ṁ_d − b0`` (docs/controller.md §5)."""
    y = mdot - b0
    if y <= -dn / n:
        return REGION_A
    if y <= 0.0:
        return REGION_B
    if y <= dp / n:
        return REGION_C
    return REGION_D


@inline
def _inverse(mdot, b0, dn, dp, n):
    """Exact inverse of :func:`_forward` (Eq. 16 corrected); returns (u V, region)."""
    y = mdot - b0
    c = 1.0 - 1.0 / n
    reg = _region_of_flow(mdot, b0, dn, dp, n)
    if reg == REGION_A:
        return y - c * dn, reg
    if reg == REGION_B:
        # real (negative) n-th root of a negative number
        return -((n * _ipow(dn, n - 1) * (-y)) ** (1.0 / n)), reg
    if reg == REGION_C:
        return (n * _ipow(dp, n - 1) * y) ** (1.0 / n), reg
    return y + c * dp, reg


@inline_ir
def _regressor(u, reg, dn, dp, n, mode):
    """Regressor row φ = [φ_1, φ_b0, φ_dn, φ_dp] for region ``reg`` at command ``u``.

    ``d`` in denominators is the current estimate. ``mode`` selects the sensitivity
    (default, Lyapunov-consistent) or the paper's Eq. 15/29 entries in regions B and C.
    """
    c = 1.0 - 1.0 / n
    if reg == REGION_A:
        return u, 1.0, c, 0.0
    if reg == REGION_D:
        return u, 1.0, 0.0, -c
    if reg == REGION_B:
        q = _ipow(u, n) / (n * _ipow(dn, n))
        if mode == REG_PAPER:
            return 0.0, 1.0, q, 0.0
        return 0.0, 1.0, -(n - 1) * q, 0.0
    q = _ipow(u, n) / (n * _ipow(dp, n))
    if mode == REG_PAPER:
        return 0.0, 1.0, 0.0, q
    return 0.0, 1.0, 0.0, -(n - 1) * q


@inline_ir
def _project(b0, dn, dp, b0_max, d_min, d_max):
    """Projection onto the box |b0| ≤ b0_max, d_min ≤ d_n, d_p ≤ d_max (docs/controller.md §9)."""
    b0 = min(max(b0, -b0_max), b0_max)
    dn = min(max(dn, d_min), d_max)
    dp = min(max(dp, d_min), d_max)
    return b0, dn, dp


@inline
def _update_shaped(b0, dn, dp, u, reg, f_err, a_over_v, g_b0, g_dn, g_dp, dt, n, mode, b0_max, d_min, d_max, shape):
    """:func:`_update` for the pressure-shaped leakage ``b0·ℓ(p)``: the b0 regressor is ``ℓ``."""
    _, p_b0, p_dn, p_dp = _regressor(u, reg, dn, dp, n, mode)
    k = dt * a_over_v * f_err
    return _project(b0 + k * g_b0 * p_b0 * shape, dn + k * g_dn * p_dn, dp + k * g_dp * p_dp, b0_max, d_min, d_max)


@inline_ir
def _update(b0, dn, dp, u, reg, f_err, a_over_v, g_b0, g_dn, g_dp, dt, n, mode, b0_max, d_min, d_max):
    """One forward-Euler step of Eq. 27/29 followed by projection; returns (b0, d_n, d_p).

    ``Ḃ = G_Ψ (a/v) φᵀ f̃`` with ``f̃ = f − f_d`` (N), ``a/v`` in 1/m; gains in V·m/(N·s).
    Zero gains freeze the corresponding entry.
    """
    return _update_shaped(b0, dn, dp, u, reg, f_err, a_over_v, g_b0, g_dn, g_dp, dt, n, mode, b0_max, d_min, d_max, 1.0)


@inline
def _path(pu, pd, b, inv_1mb, pr_lam, lam_slope):
    """Signed flow function of one path from ``pu`` to ``pd`` (Pa): pu·φ(pd/pu), reversed if pd > pu.

    φ is the ISO 6358 curve of :func:`pneuservo.plant.flow.flow_function_kernel` with subsonic
    index ½ and its constants ``inv_1mb``, ``pr_lam``, ``lam_slope``
    (:func:`~pneuservo.plant.flow.flow_constants`: the plain ISO curve).
    """
    if pu >= pd:
        return pu * flow_function_kernel(pd / pu, b, 0.5, pr_lam, inv_1mb, lam_slope)
    return -pd * flow_function_kernel(pu / pd, b, 0.5, pr_lam, inv_1mb, lam_slope)


@inline
def _leak_shape(p, p_s, p_atm, b, inv_1mb, pr_lam, lam_slope):
    """Pressure shape ℓ(p) of the centre leakage (paper §2.5: depends on supply, chamber, atmosphere).

    Equal leak paths supply→chamber and chamber→atmosphere, ISO 6358 flow function with critical
    ratio ``b`` (and its constants, :func:`~pneuservo.plant.flow.flow_constants`):
    ``ℓ = [p_s φ(p/p_s) − p φ(p_atm/p)] / p_s`` ∈ [−1, 1]; 1 at p = p_atm, −1 at p = p_s, 0 at the
    centre equilibrium pressure.
    """
    pc = max(p, 1.0)
    return (_path(p_s, pc, b, inv_1mb, pr_lam, lam_slope) - _path(pc, p_atm, b, inv_1mb, pr_lam, lam_slope)) / p_s


# --------------------------------------------------------------------------- Python API


def _check_power(power: int) -> int:
    if power not in POWERS:
        raise ValueError(f"spline power = {power!r}: must be one of {POWERS}")
    return int(power)


def forward(u, d_n: float, d_p: float, b0: float = 0.0, power: int = 5):
    """Model flow for command(s) ``u`` (V relative to 5 V centre); Eq. 9-15.

    Parameters
    ----------
    u : float or array_like
        Valve command relative to centre, V.
    d_n, d_p : float
        Negative/positive deadband boundary magnitudes, V (> 0).
    b0 : float
        Leakage offset, V-equivalent.
    power : int
        Odd spline power n ∈ {3, 5, 7, 9}.

    Returns
    -------
    float or numpy.ndarray
        Flow in V-equivalents.
    """
    n = _check_power(power)
    if np.ndim(u) == 0:
        return _forward(float(u), b0, d_n, d_p, n)
    ua = np.asarray(u, dtype=float)
    return np.array([_forward(v, b0, d_n, d_p, n) for v in ua.ravel()]).reshape(ua.shape)


def inverse(mdot, d_n: float, d_p: float, b0: float = 0.0, power: int = 5):
    """Command ``u`` (V from centre) that makes the model produce flow ``mdot``; Eq. 16 corrected."""
    n = _check_power(power)
    if np.ndim(mdot) == 0:
        return _inverse(float(mdot), b0, d_n, d_p, n)[0]
    ma = np.asarray(mdot, dtype=float)
    return np.array([_inverse(v, b0, d_n, d_p, n)[0] for v in ma.ravel()]).reshape(ma.shape)


def region_of_flow(mdot: float, d_n: float, d_p: float, b0: float = 0.0, power: int = 5) -> int:
    """Region code (``REGION_A`` … ``REGION_D``) in which the desired flow lies."""
    return int(_region_of_flow(float(mdot), b0, d_n, d_p, _check_power(power)))


def regressor(u: float, region: int, d_n: float, d_p: float, power: int = 5, mode: int = REG_SENSITIVITY):
    """Regressor row ``[φ_1, φ_b0, φ_dn, φ_dp]`` (Eq. 15/29); see the module notes on ``mode``."""
    return np.array(_regressor(float(u), int(region), d_n, d_p, _check_power(power), int(mode)))


def update(b0, d_n, d_p, u, region, f_err, a_over_v, gains, dt, power=5, mode=REG_SENSITIVITY,
           b0_max=1.0, d_min=0.05, d_max=2.0):
    """One discretised update (Eq. 29) + projection; ``gains = (g_b0, g_dn, g_dp)``. Returns (b0, d_n, d_p)."""
    g_b0, g_dn, g_dp = gains
    return _update(float(b0), float(d_n), float(d_p), float(u), int(region), float(f_err), float(a_over_v),
                   float(g_b0), float(g_dn), float(g_dp), float(dt), _check_power(power), int(mode),
                   float(b0_max), float(d_min), float(d_max))


def leak_shape(p: float, p_s: float, p_atm: float, b: float = 0.35) -> float:
    """Pressure shape ℓ(p) of the centre leakage (:func:`_leak_shape`); pressures in Pa abs, 0 < b < 1."""
    if not (0.0 < b < 1.0 and p_s > 0.0 and p_atm > 0.0):
        raise ValueError(f"leak_shape: need 0 < b < 1 and positive p_s, p_atm; got b = {b!r}, p_s = {p_s!r}, p_atm = {p_atm!r}")
    pr_lam, inv_1mb, _, lam_slope = flow_constants(float(b), 0.5)
    return _leak_shape(float(p), float(p_s), float(p_atm), float(b), inv_1mb, pr_lam, lam_slope)
