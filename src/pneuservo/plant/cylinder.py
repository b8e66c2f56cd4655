"""Double-acting cylinder: geometry, chamber volumes and the net pneumatic force (paper Eq. 1).

Shared by the plant, the controllers' models and the results: the kernels here are the one
definition of the chamber volumes ``V1 = V01 + a1 x``, ``V2 = V02 + a2 (L − x)`` and of
Eq. 1, ``F = f1 − f2 − f_atm`` with the absolute chamber forces ``f_i = p_i a_i`` and
``f_atm = p_atm (a1 − a2)``. No dynamics live here (the controllers may import it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._jit import inline_ir, python_function
from ..params import ParameterError, spec, validate

__all__ = ["CylinderParams", "chamber_volumes", "net_force", "atmospheric_force", "chamber_volumes_kernel",
           "net_force_kernel", "atmospheric_force_kernel"]


@inline_ir
def chamber_volumes_kernel(x, a1, a2, stroke, v01, v02):
    """Chamber volumes ``(V1, V2)`` in m³ at rod position ``x`` (m): ``V01 + a1 x``, ``V02 + a2 (L − x)``.

    Areas in m², stroke in m, dead volumes in m³ (chamber 1 at x = 0, chamber 2 at x = L).
    """
    return v01 + a1 * x, v02 + a2 * (stroke - x)


@inline_ir
def net_force_kernel(f1, f2, f_atm):
    """Net pneumatic force on the rod along +x, N (paper Eq. 1): ``F = f1 − f2 − f_atm``.

    ``f1 = p1 a1`` and ``f2 = p2 a2`` are the absolute chamber forces (N), ``f_atm = p_atm (a1 − a2)``
    the atmosphere's push on the rod's cross-section (N).
    """
    return f1 - f2 - f_atm


@inline_ir
def atmospheric_force_kernel(a1, a2, p_atm):
    """``f_atm = p_atm (a1 − a2)``, N (Eq. 1): areas m², atmospheric pressure Pa."""
    return p_atm * (a1 - a2)


def chamber_volumes(x, a1: float, a2: float, stroke: float, v01: float, v02: float):
    """:func:`chamber_volumes_kernel` for a number or a NumPy array of positions (m); returns ``(V1, V2)`` m³."""
    return python_function(chamber_volumes_kernel)(x, a1, a2, stroke, v01, v02)


def net_force(f1, f2, f_atm):
    """Eq. 1 (:func:`net_force_kernel`) for numbers or NumPy arrays of chamber forces, N."""
    return python_function(net_force_kernel)(f1, f2, f_atm)


def atmospheric_force(a1: float, a2: float, p_atm: float) -> float:
    """``p_atm (a1 − a2)``, N (:func:`atmospheric_force_kernel`)."""
    return python_function(atmospheric_force_kernel)(a1, a2, p_atm)


@dataclass(frozen=True)
class CylinderParams:
    """Geometry of a double-acting, single-rod cylinder.

    Position ``x`` runs from 0 (fully retracted) to ``stroke``; positive ``x`` extends the
    rod, so the base-side chamber 1 grows and the rod-side chamber 2 shrinks.
    Default: Bimba PFC-092-XBL (paper §3; bore code 09 = 1-1/16 in, stroke 2 in),
    rod 5/16 in (typical for this bore; assumption), ~3 cm³ dead volume per side
    (ports plus ~0.3 m of 3 mm tube; assumption, docs/plant.md).
    """

    bore: float = spec(0.026988, "m", 0.0, 1.0, "piston diameter", lo_open=True)
    rod_diameter: float = spec(0.0079375, "m", 0.0, 1.0, "piston-rod diameter", lo_open=True)
    stroke: float = spec(0.0508, "m", 0.0, 5.0, "stroke L", lo_open=True)
    dead_volume_base: float = spec(3.0e-6, "m³", 0.0, 1.0e-2, "dead volume of chamber 1 (base) at x = 0", lo_open=True)
    dead_volume_rod: float = spec(3.0e-6, "m³", 0.0, 1.0e-2, "dead volume of chamber 2 (rod) at x = L", lo_open=True)

    def __post_init__(self) -> None:
        validate(self)
        if self.rod_diameter >= self.bore:
            raise ParameterError(
                f"CylinderParams.rod_diameter = {self.rod_diameter!r} m: must be smaller than bore = {self.bore!r} m"
            )

    @property
    def area_base(self) -> float:
        """Piston area on the base side a1, m²."""
        return math.pi / 4.0 * self.bore**2

    @property
    def area_rod(self) -> float:
        """Annular piston area on the rod side a2, m²."""
        return math.pi / 4.0 * (self.bore**2 - self.rod_diameter**2)

    def chamber_volumes(self, x):
        """Chamber volumes ``(V1, V2)``, m³, at rod position ``x`` (m, a number or an array)."""
        return chamber_volumes(x, self.area_base, self.area_rod, self.stroke, self.dead_volume_base, self.dead_volume_rod)
