"""Desired chamber forces from the desired net force (docs/controller.md §12.7).

The paper attributes its split to Wolbrecht (2009) without giving it. We use a smooth,
exactly consistent split with minimum chamber force ``f0`` (sets compliance) and width ``ε``::

    Fa   = F_d + f_atm,          r = √(Fa² + ε²)
    f1_d = f0 + ½(Fa + r),       f2_d = f0 + ½(−Fa + r)
    ḟ1_d = ½(1 + Fa/r)·Ḟ_d,     ḟ2_d = ½(−1 + Fa/r)·Ḟ_d

so ``f1_d − f2_d − f_atm = F_d`` exactly and, since ``r > |Fa|``, both stay above ``f0``
(by ``ε/2`` at ``Fa = 0``, by about ``ε²/(4|Fa|)`` far from it).
Each is then capped at what the supply can reach, ``f_i,max = a_i·(p_s − margin)``:
above the cap the desired force is held at the cap and its rate set to zero (a hard
cap with zeroed derivative; the cap is reported in diagnostics and pauses the Θ
adaptation, since the net force is then not deliverable).
"""

from __future__ import annotations

import math

from .._jit import inline_ir

__all__ = ["split", "cap"]


@inline_ir
def _split(fd, dfd, f_atm, f0, eps):
    """(f1_d, f2_d, ḟ1_d, ḟ2_d) in N and N/s from F_d (N), Ḟ_d (N/s)."""
    fa = fd + f_atm
    r = math.sqrt(fa * fa + eps * eps)
    q = fa / r
    return f0 + 0.5 * (fa + r), f0 + 0.5 * (-fa + r), 0.5 * (1.0 + q) * dfd, 0.5 * (q - 1.0) * dfd


@inline_ir
def _cap(f, df, fmax):
    """Hard cap at ``fmax`` with zeroed rate; returns (f, ḟ, capped 0/1)."""
    if f > fmax:
        return fmax, 0.0, 1
    return f, df, 0


def split(f_d: float, df_d: float, f_atm: float, f0: float, eps: float):
    """Smooth split of the net force; see module docstring. Returns (f1_d, f2_d, ḟ1_d, ḟ2_d)."""
    return _split(float(f_d), float(df_d), float(f_atm), float(f0), float(eps))


def cap(f: float, df: float, fmax: float):
    """Cap a desired chamber force at ``fmax``; returns (f, ḟ, capped)."""
    return _cap(float(f), float(df), float(fmax))
