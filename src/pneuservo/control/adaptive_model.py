"""Position loop and adaptive 2nd-order model (paper Eq. 3-8, 21, 27; docs/controller.md §12.1, §12.4, §12.8).

Sliding surface and reference velocity (Eq. 3 corrected, Eq. 4)::

    x̃ = x − x_d,   s = (ẋ − ẋ_d) + Λ x̃,   w = ẋ_d − Λ x̃,   ẇ = ẍ_d − Λ (ẋ − ẋ_d)

Regressor and parameters (Eq. 7): ``Y = [ẇ, ẋ, x, 1]``, ``Θ = [m, c, k, η]``.
Desired net force (Eq. 21): ``F_d = YΘ − K s`` (N), the net force of Eq. 1
(``F = f1 − f2 − f_atm``). Because the force split adds ``f_atm`` explicitly, ``η`` here
is the external load only; the paper's Eq. 5 ``η`` equals this ``η`` plus ``f_atm``.

Update (Eq. 27), forward Euler at the control period ``T`` with box projection::

    Θ ← Π( Θ − T · G_Γ · Yᵀ · s )

Robust modifications (docs/controller.md §10 and §12.8; switched by ``ApcSettings.theta_*``,
shipped on: desired regressor and σ-leakage): the update may use the desired regressor
``Y_d = [ẍ_d, ẋ_d, x_d, 1]`` (Sadegh & Horowitz) instead of ``Y``, a continuous dead zone on
``s`` and σ-modification (leakage towards the a-priori ``Θ0``)::

    Θ ← Π( Θ − T · G_Γ · Y_uᵀ · s_Δ − T · σ · (Θ − Θ0) )

Coulomb friction (an extension of Eq. 7, docs/controller.md §10): a fifth regressor entry
``Y5 = tanh(v/v_c)``, a smooth sign of the velocity ``v`` (the desired ``ẋ_d`` by default, or the
measured ``ẋ``) over the scale ``v_c`` (m/s), with the adapted weight ``θ5 = F_c`` (N): ``F_d``
of Eq. 21 gains ``+ F_c·Y5`` and Eq. 27 the row ``F_c ← Π(F_c − T · G_Γ[4,4] · Y5 · s_Δ)``,
projected onto ``[0, F_c,max]``. With ``G_Γ[4,4] = 0`` and ``F_c = 0`` it adds exactly zero.

Sign check (docs/controller.md §5): with ``Θ̃ = Θ̂ − Θ`` the plant gives
``m ṡ = YΘ̃ − K s + F̃``, so ``s·YΘ̃`` in V̇ is cancelled by ``Θ̃ᵀΓΘ̂̇`` exactly when
``Θ̂̇ = −Γ⁻¹Yᵀs``: the paper's sign is consistent.
"""

from __future__ import annotations

import math

from .._jit import inline_ir

__all__ = ["sliding", "desired_force", "theta_update", "coulomb_regressor", "coulomb_update"]


@inline_ir
def _sliding(x, v, x_d, v_d, a_d, lam):
    """(s m/s, x̃ m, w m/s, ẇ m/s²) of Eq. 3-4 (Eq. 3 corrected)."""
    xt = x - x_d
    vt = v - v_d
    s = vt + lam * xt
    w = v_d - lam * xt
    wdot = a_d - lam * vt
    return s, xt, w, wdot


@inline_ir
def _desired_force(wdot, v, x, m, c, k, eta, gain_k, s):
    """F_d = YΘ − K s (Eq. 21), N."""
    return wdot * m + v * c + x * k + eta - gain_k * s


@inline_ir
def _desired_force_rate(acc, v, a_d, v_d, m, c, k, gain_k, lam):
    """Ḟ_d = Θ̂·Ẏ − K ṡ (Θ̂̇ and the jerk of x_d neglected), N/s.

    ``Ẏ = [ẅ, ẍ, ẋ, 0]`` with ``ẅ = −Λ(ẍ − ẍ_d)``, ``ṡ = (ẍ − ẍ_d) + Λ(ẋ − ẋ_d)``; ``acc`` is ẍ, m/s².
    """
    at = acc - a_d
    return -m * lam * at + c * acc + k * v - gain_k * (at + lam * (v - v_d))


@inline_ir
def _clip(v, lo, hi):
    return min(max(v, lo), hi)


@inline_ir
def _theta_update(m, c, k, eta, wdot, v, x, s, g_m, g_c, g_k, g_eta, dt,
                  m_min, m_max, c_min, c_max, k_min, k_max, eta_max):
    """Θ ← Π(Θ − T G_Γ Yᵀ s) (Eq. 27, forward Euler) with box projection; returns (m, c, k, η)."""
    m = _clip(m - dt * g_m * wdot * s, m_min, m_max)
    c = _clip(c - dt * g_c * v * s, c_min, c_max)
    k = _clip(k - dt * g_k * x * s, k_min, k_max)
    eta = _clip(eta - dt * g_eta * s, -eta_max, eta_max)
    return m, c, k, eta


@inline_ir
def _deadzone(s, s0):
    """Continuous dead zone ``s_Δ = s − s0·sat(s/s0)`` (Slotine & Li §8.5); ``s0 = 0``: ``s``."""
    if s > s0:
        return s - s0
    if s < -s0:
        return s + s0
    return 0.0


@inline_ir
def _theta_update_robust(m, c, k, eta, y1, y2, y3, s, g_m, g_c, g_k, g_eta, dt,
                         m_min, m_max, c_min, c_max, k_min, k_max, eta_max,
                         sigma, sigma_eta, m0, c0, k0, eta0):
    """Θ ← Π(Θ − T G_Γ Yᵀ s − T σ (Θ − Θ0)): Eq. 27 plus σ-modification, then the box.

    ``(y1, y2, y3, 1)`` is the update regressor (``Y`` of Eq. 7 or the desired ``Y_d``),
    ``s`` the (possibly dead-zoned) sliding surface, ``σ`` the leakage rate (1/s) towards the
    a-priori ``Θ0`` for m, c, k and ``σ_η`` for η. With ``σ = σ_η = 0`` this is exactly
    :func:`_theta_update`.
    """
    m = _clip(m - dt * g_m * y1 * s - dt * sigma * (m - m0), m_min, m_max)
    c = _clip(c - dt * g_c * y2 * s - dt * sigma * (c - c0), c_min, c_max)
    k = _clip(k - dt * g_k * y3 * s - dt * sigma * (k - k0), k_min, k_max)
    eta = _clip(eta - dt * g_eta * s - dt * sigma_eta * (eta - eta0), -eta_max, eta_max)
    return m, c, k, eta


@inline_ir
def _coulomb_regressor(v, v_c):
    """``Y5 = tanh(v/v_c)``, the smooth sign of the velocity ``v`` (m/s) over ``v_c`` (m/s),
    the Coulomb-friction entry of the regressor (an extension of Eq. 7), dimensionless."""
    return math.tanh(v / v_c)


@inline_ir
def _coulomb_regressor_rate(y5, a, v_c):
    """``Ẏ5 = (1 − Y5²)·a/v_c`` (1/s), with ``a`` the derivative (m/s²) of the regressor's velocity."""
    return (1.0 - y5 * y5) * a / v_c


@inline_ir
def _coulomb_update(fc, y5, s, g_fc, dt, fc_max):
    """``F_c ← Π(F_c − T G_Γ[4,4] Y5 s)`` (the Coulomb row of Eq. 27, forward Euler), projected
    onto ``[0, fc_max]``; N. ``g_fc`` in N/m, ``s`` (possibly dead-zoned) in m/s, ``dt`` in s."""
    return _clip(fc - dt * g_fc * y5 * s, 0.0, fc_max)


# --------------------------------------------------------------------------- Python API


def sliding(x: float, v: float, x_d: float, v_d: float, a_d: float, lam: float):
    """Sliding surface quantities ``(s, x̃, w, ẇ)`` in SI units (Eq. 3-4)."""
    return _sliding(float(x), float(v), float(x_d), float(v_d), float(a_d), float(lam))


def desired_force(wdot: float, v: float, x: float, theta, gain_k: float, s: float) -> float:
    """Desired net force ``F_d = YΘ − K s`` (Eq. 21), N; ``theta = (m, c, k, η)``."""
    m, c, k, eta = theta
    return _desired_force(float(wdot), float(v), float(x), float(m), float(c), float(k), float(eta),
                          float(gain_k), float(s))


def theta_update(theta, wdot, v, x, s, gains, dt, bounds):
    """One projected Euler step of Eq. 27.

    Parameters
    ----------
    theta : sequence of 4 floats
        (m kg, c N·s/m, k N/m, η N).
    gains : sequence of 4 floats
        Diagonal of G_Γ: (kg·s²/m², kg/m², N/m³, N/m).
    bounds : sequence of 7 floats
        (m_min, m_max, c_min, c_max, k_min, k_max, η_max).
    """
    m, c, k, eta = theta
    return _theta_update(float(m), float(c), float(k), float(eta), float(wdot), float(v), float(x), float(s),
                         *map(float, gains), float(dt), *map(float, bounds))


def coulomb_regressor(v: float, v_c: float) -> float:
    """Coulomb-friction regressor entry ``Y5 = tanh(v/v_c)`` (dimensionless); ``v``, ``v_c`` in m/s."""
    return _coulomb_regressor(float(v), float(v_c))


def coulomb_update(fc: float, y5: float, s: float, g_fc: float, dt: float, fc_max: float) -> float:
    """One projected Euler step of the Coulomb row of Eq. 27: the new ``F_c`` (N) in ``[0, fc_max]``.

    ``y5`` the regressor entry (-), ``s`` the sliding surface (m/s), ``g_fc`` = G_Γ[4,4] (N/m),
    ``dt`` the control period (s).
    """
    return _coulomb_update(float(fc), float(y5), float(s), float(g_fc), float(dt), float(fc_max))
