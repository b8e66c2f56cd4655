"""Chamber force loop: the desired mass flow of each chamber (paper Eq. 22–24, docs/controller.md §2).

With the chamber model of Eq. 2 and the deadband model's flow in volt-equivalents (the
valve flow gain absorbed by the gains), the desired flow of chamber ``i`` is (Eq. 24)::

    ṁ_i,d = (V_i / a_i) · ( −G_f f̃_i + G_v (V̇_i / V_i) f_i + G_fd ḟ_i,d − G_s s_i )

with ``f̃_i = f_i − f_i,d``, ``V̇1 = a1 ẋ``, ``V̇2 = −a2 ẋ`` and the sliding surface entering
with ``s_1 = s`` on the base side and ``s_2 = −s`` on the rod side (docs/controller.md §2).
The feed-forward part (no feedback of ``f̃`` or ``s``) is the same equation with ``G_f``
and ``G_s`` zero; the deadband regressor may be evaluated there (docs/controller.md §5).
"""

from __future__ import annotations

from .._jit import inline_ir

__all__ = ["desired_flow"]


@inline_ir
def _desired_flow(vol, area, vol_rate, force, force_err, dforce_d, s_i, g_f, g_v, g_fd, g_s):
    """Desired flow ṁ_i,d of one chamber, V-equivalent (Eq. 24).

    Parameters (SI): chamber volume m³, piston area m², volume rate m³/s, absolute chamber
    force N, force error f − f_d N, desired force rate N/s, the chamber's sliding term
    ``s_i`` m/s (``s`` base side, ``−s`` rod side); gains G_f V/(N·m), G_v and G_fd
    V·s/(N·m), G_s V·s/m².
    """
    return (vol / area) * (-g_f * force_err + g_v * (vol_rate / vol) * force + g_fd * dforce_d - g_s * s_i)


@inline_ir
def _feedforward_flow(vol, area, vol_rate, force, dforce_d, g_v, g_fd):
    """The feed-forward part of Eq. 24 (``G_f = G_s = 0``), V-equivalent."""
    return _desired_flow(vol, area, vol_rate, force, 0.0, dforce_d, 0.0, 0.0, g_v, g_fd, 0.0)


def desired_flow(vol: float, area: float, vol_rate: float, force: float, force_err: float, dforce_d: float,
                 s_i: float, g_f: float, g_v: float, g_fd: float, g_s: float) -> float:
    """Eq. 24 for one chamber (see :func:`_desired_flow`); ``vol`` and ``area`` must be > 0."""
    if not (vol > 0.0 and area > 0.0):
        raise ValueError(f"desired_flow: vol = {vol!r} m³ and area = {area!r} m² must be > 0")
    return _desired_flow(float(vol), float(area), float(vol_rate), float(force), float(force_err), float(dforce_d),
                         float(s_i), float(g_f), float(g_v), float(g_fd), float(g_s))
