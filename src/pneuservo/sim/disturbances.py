"""Disturbances of a closed-loop run, turned into per-sample input tables.

Each disturbance is a frozen, validated dataclass with a ``kind`` name (used in scenario
TOML files). Time-varying disturbances fill columns of the per-sample table
``dist[k, D.*]`` (external force, supply pressure, valve-overlap drift); the ones that
are really a change of the rig (a weight on a vertical rod, a spring load) return rig
overrides instead, applied before the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar

import numpy as np

from ..constants import G_STANDARD
from ..params import ParameterError, spec, validate

__all__ = [
    "DistColumn",
    "N_DIST",
    "Impacts",
    "StepLoad",
    "SupplyChange",
    "ValveWear",
    "SensorNoise",
    "Weight",
    "Spring",
    "DISTURBANCE_KINDS",
    "disturbance_from_dict",
    "build_disturbance_table",
]


class DistColumn(IntEnum):
    """Columns of the per-sample disturbance table."""

    F_EXT = 0            #: external force on the rod, N (positive extends)
    P_SUPPLY = 1         #: supply pressure, Pa absolute
    OVERLAP_DRIFT_1 = 2  #: added to both overlaps of the base valve, V (wear)
    OVERLAP_DRIFT_2 = 3  #: added to both overlaps of the rod valve, V (wear)


N_DIST = len(DistColumn)


@dataclass(frozen=True)
class Impacts:
    """Short force impulses on the rod (paper Fig. 16): half-sine pulses.

    ``times`` are the pulse starts (s); a pulse lasts ``width`` s and peaks at
    ``amplitude`` N (negative pushes the rod in).
    """

    kind: ClassVar[str] = "impacts"
    times: tuple[float, ...] = (2.3, 4.6, 6.9)
    amplitude: float = spec(-40.0, "N", -1e4, 1e4, "peak force of each impulse")
    width: float = spec(0.02, "s", 0.0, 1.0, "duration of each impulse", lo_open=True)

    def __post_init__(self) -> None:
        validate(self)
        for i, t in enumerate(self.times):
            if not (isinstance(t, (int, float)) and math.isfinite(t) and t >= 0):
                raise ParameterError(f"Impacts.times[{i}] = {t!r} s: must be a finite time >= 0")

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:
        for t0 in self.times:
            sel = (t >= t0) & (t < t0 + self.width)
            table[sel, DistColumn.F_EXT] += self.amplitude * np.sin(np.pi * (t[sel] - t0) / self.width)


@dataclass(frozen=True)
class StepLoad:
    """A constant external force suddenly applied at ``time`` (paper Fig. 17)."""

    kind: ClassVar[str] = "step_load"
    time: float = spec(3.0, "s", 0.0, 1e6, "when the load is applied")
    force: float = spec(-15.0, "N", -1e4, 1e4, "load force (negative pushes the rod in)")
    ramp: float = spec(0.0, "s", 0.0, 10.0, "rise time (0 = a step)")

    def __post_init__(self) -> None:
        validate(self)

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:
        if self.ramp > 0:
            frac = np.clip((t - self.time) / self.ramp, 0.0, 1.0)
        else:
            frac = (t >= self.time).astype(float)
        table[:, DistColumn.F_EXT] += self.force * frac


@dataclass(frozen=True)
class SupplyChange:
    """Supply pressure moves linearly to ``pressure`` over ``ramp`` s starting at ``time``."""

    kind: ClassVar[str] = "supply_change"
    time: float = spec(3.0, "s", 0.0, 1e6, "start of the change")
    pressure: float = spec(520e3, "Pa", 150e3, 1.2e6, "new supply pressure (absolute)")
    ramp: float = spec(0.5, "s", 0.0, 100.0, "duration of the change")

    def __post_init__(self) -> None:
        validate(self)

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:
        start = table[:, DistColumn.P_SUPPLY].copy()
        frac = np.clip((t - self.time) / self.ramp, 0.0, 1.0) if self.ramp > 0 else (t >= self.time).astype(float)
        table[:, DistColumn.P_SUPPLY] = start + (self.pressure - start) * frac


@dataclass(frozen=True)
class ValveWear:
    """Spool-overlap drift (wear) at ``rate`` V/s from ``start`` s on, per valve.

    A positive rate widens the deadband; both overlaps of the chosen valve(s) drift.
    """

    kind: ClassVar[str] = "valve_wear"
    rate: float = spec(0.01, "V/s", -1.0, 1.0, "overlap change per second")
    start: float = spec(0.0, "s", 0.0, 1e6, "when the drift starts")
    valve: str = "both"

    def __post_init__(self) -> None:
        validate(self)
        if self.valve not in ("both", "base", "rod"):
            raise ParameterError(f"ValveWear.valve = {self.valve!r}: allowed values are 'both', 'base', 'rod'")

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:
        drift = self.rate * np.clip(t - self.start, 0.0, None)
        if self.valve in ("both", "base"):
            table[:, DistColumn.OVERLAP_DRIFT_1] += drift
        if self.valve in ("both", "rod"):
            table[:, DistColumn.OVERLAP_DRIFT_2] += drift


@dataclass(frozen=True)
class SensorNoise:
    """Additive Gaussian sensor noise (before ADC quantisation), from the run's seed."""

    kind: ClassVar[str] = "sensor_noise"
    position_std: float = spec(20e-6, "m", 0.0, 0.01, "standard deviation of position noise")
    pressure_std: float = spec(500.0, "Pa", 0.0, 1e5, "standard deviation of pressure noise")

    def __post_init__(self) -> None:
        validate(self)

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:  # noise is drawn by the runner
        return None


@dataclass(frozen=True)
class Weight:
    """A weight hung on a vertical rod (paper Fig. 12): rig override, gravity on.

    The paper's rod-side chamber forces grow with the weight ("to move the larger weight
    against gravity"), so the rod-side chamber carries it: the rod points down and
    gravity pulls it out (``orientation = "rod_down"``, the default here).
    """

    kind: ClassVar[str] = "weight"
    weight: float = spec(16.9, "N", 0.0, 1e4, "weight of the payload (mass · g)")
    orientation: str = "rod_down"

    def __post_init__(self) -> None:
        validate(self)
        if self.orientation not in ("rod_down", "rod_up"):
            raise ParameterError(f"Weight.orientation = {self.orientation!r}: allowed values are 'rod_down', 'rod_up'")

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:
        return None

    def rig_overrides(self) -> dict[str, Any]:
        return {"mechanics": {"orientation": self.orientation, "payload_mass": self.weight / G_STANDARD}}


@dataclass(frozen=True)
class Spring:
    """A spring load on the rod: rig override (stiffness and free position)."""

    kind: ClassVar[str] = "spring"
    stiffness: float = spec(1000.0, "N/m", 0.0, 1e7, "spring rate")
    free_position: float = spec(0.0254, "m", -1.0, 1.0, "rod position at which the spring is relaxed")

    def __post_init__(self) -> None:
        validate(self)

    def fill(self, t: np.ndarray, table: np.ndarray) -> None:
        return None

    def rig_overrides(self) -> dict[str, Any]:
        return {"mechanics": {"spring_stiffness": self.stiffness, "spring_free_position": self.free_position}}


DISTURBANCE_KINDS: dict[str, type] = {
    cls.kind: cls for cls in (Impacts, StepLoad, SupplyChange, ValveWear, SensorNoise, Weight, Spring)
}


def disturbance_from_dict(data: dict[str, Any], path: str = "disturbances") -> Any:
    """Build a disturbance from a TOML table with a ``kind`` key."""
    from ..params import tagged_from_dict

    return tagged_from_dict(DISTURBANCE_KINDS, data, path)


def build_disturbance_table(t: np.ndarray, disturbances: tuple, supply_pressure: float) -> np.ndarray:
    """Per-sample disturbance table, shape (len(t), N_DIST), columns :class:`D`.

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    disturbances : tuple
        Disturbance objects (applied in order; forces add up).
    supply_pressure : float
        Nominal supply pressure of the rig, Pa absolute.
    """
    table = np.zeros((len(t), N_DIST))
    table[:, DistColumn.P_SUPPLY] = supply_pressure
    for d in disturbances:
        d.fill(t, table)
    return table
