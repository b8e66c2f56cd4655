"""Double-acting cylinder geometry (shared by the plant and the controller)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..params import spec, validate

__all__ = ["CylinderParams"]


@dataclass(frozen=True)
class CylinderParams:
    """Geometry of a double-acting, single-rod cylinder.

    Position ``x`` runs from 0 (fully retracted) to ``stroke``; positive ``x`` extends the
    rod, so the base-side chamber 1 grows and the rod-side chamber 2 shrinks.
    Default: Bimba PFC-092-XBL (paper §3; bore code 09 = 1-1/16 in, stroke 2 in),
    rod 5/16 in (typical for this bore; assumption), ~3 cm³ dead volume per side
    (ports plus ~0.3 m of 3 mm tube; assumption, DESIGN §5).
    """

    bore: float = spec(0.026988, "m", 0.0, 1.0, "piston diameter", lo_open=True)
    rod_diameter: float = spec(0.0079375, "m", 0.0, 1.0, "piston-rod diameter", lo_open=True)
    stroke: float = spec(0.0508, "m", 0.0, 5.0, "stroke L", lo_open=True)
    dead_volume_base: float = spec(3.0e-6, "m³", 0.0, 1.0e-2, "dead volume of chamber 1 (base) at x = 0", lo_open=True)
    dead_volume_rod: float = spec(3.0e-6, "m³", 0.0, 1.0e-2, "dead volume of chamber 2 (rod) at x = L", lo_open=True)

    def __post_init__(self) -> None:
        validate(self)
        if self.rod_diameter >= self.bore:
            from ..params import ParameterError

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
