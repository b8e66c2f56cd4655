"""Lines between the valves and the cylinder ports: their parameters (volume, transport delay).

Lines are not in the paper's rig (its valves sit at the ports, docs/plant.md), but many rigs
have them. They act at the level of the control sample, outside the RK4 kernels of
``plant/rig.py`` (docs/plant.md, "Lines and supply droop"):

* a line of length L and inner diameter d adds its volume V_l = π d² L / 4 to its
  chamber's dead volume (lumped: the pressure in the line is the chamber's;
  :meth:`~pneuservo.plant.rig_params.RigParams.pack`);
* a pressure wave needs τ = L / c to travel it (c the speed of sound in the line): the
  valve commands reach the chambers ``round(τ / T)`` whole control periods later
  (:meth:`~pneuservo.plant.rig_params.RigParams.line_delay_periods`; the loops of
  ``sim/closed_loop.py``, ``sim/block.py``, ``sim/open_loop.py`` and ``rt/simplant.py``);
* (the supply regulator's droop, the other sample-level addition, is ``plant/supply.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..params import spec, validate

__all__ = ["LineParams", "MAX_LINE_DELAY_PERIODS", "SPEED_OF_SOUND_AIR", "whole_periods"]

#: the longest transport delay the loops model, in control periods (the command history is a
#: small shift register of at most this many past DAC outputs per valve)
MAX_LINE_DELAY_PERIODS = 50

#: speed of sound in air at 20 °C, m/s: c = sqrt(γ R T) = sqrt(1.4 · 287.05 · 293.15) = 343.2
SPEED_OF_SOUND_AIR = 343.0


def whole_periods(duration: float, period: float) -> int:
    """``duration`` (s) in whole control periods of ``period`` s, rounded half up (error ≤ period / 2)."""
    return int(math.floor(duration / period + 0.5))


@dataclass(frozen=True)
class LineParams:
    """The lines from each valve to its cylinder port (the same for both chambers).

    ``length = 0`` (the default) is the paper's rig: valves at the ports, no line. The
    volume :attr:`volume` adds to each chamber's dead volume; the delay
    :attr:`transport_delay` delays the valve commands by whole control periods.
    ``inner_diameter = 0`` is a line whose volume is already counted in the cylinder's dead
    volumes (as ``identify`` writes a delay it found in a fit of the dead volumes).

    Notes
    -----
    The speed of sound in the line is that of free air (343 m/s at 20 °C) unless the line
    is known to be slower (a narrow, long tube's wall friction lowers it, docs/plant.md).
    """

    length: float = spec(0.0, "m", 0.0, 100.0, "length of the line from each valve to its port (0: no lines)")
    inner_diameter: float = spec(4.0e-3, "m", 0.0, 0.1,
                                 "inner diameter of each line (its volume is π d² L / 4; 0: its volume is in the dead volumes)")
    speed_of_sound: float = spec(SPEED_OF_SOUND_AIR, "m/s", 50.0, 1000.0,
                                 "speed of pressure waves in the line (transport delay = length / speed_of_sound)")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def volume(self) -> float:
        """Volume of one line, m³: V_l = π d² L / 4 (0.0 without lines)."""
        return math.pi / 4.0 * self.inner_diameter**2 * self.length

    @property
    def transport_delay(self) -> float:
        """Time a pressure wave takes from the valve to the port, s: τ = L / c."""
        return self.length / self.speed_of_sound
