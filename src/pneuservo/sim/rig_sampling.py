"""The robustness study's rig sampler: rigs drawn uniformly around a base rig, seeded.

Used by the robustness study (:mod:`pneuservo.experiments.robustness`) and by robust tuning
(:mod:`pneuservo.tuning`, docs/tuning.md). :class:`RobustnessRanges` holds the default ranges
about the paper's rig; :meth:`RobustnessRanges.around` moves them to another rig (same spread
of overlaps and leakage, supply and payload as shares of the rig's own, friction and load with
its force scale).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import ParameterError

__all__ = ["RobustnessRanges", "sample_rigs", "rig_from_sample", "SAMPLE_KEYS"]

#: the sampled quantities, in draw order: (name, unit)
SAMPLE_KEYS: tuple[tuple[str, str], ...] = (
    ("overlap_neg_1", "V"), ("overlap_pos_1", "V"), ("overlap_neg_2", "V"), ("overlap_pos_2", "V"),
    ("leakage_1", "-"), ("leakage_2", "-"),
    ("supply_pressure", "Pa"), ("payload_mass", "kg"),
    ("coulomb_friction", "N"), ("viscous_friction", "N·s/m"), ("load_force", "N"),
)


def _range(lo: float, hi: float) -> tuple[float, float]:
    return dataclasses.field(default=(lo, hi))


@dataclass(frozen=True)
class RobustnessRanges:
    """Uniform sampling ranges ``(low, high)`` of the study.

    Attributes
    ----------
    overlap : (float, float)
        Each of the four spool overlaps, V (default rig 0.36–0.53 V; paper Eq. 32's
        learned values 0.35–0.55 V; the range adds valve-to-valve spread and wear).
    leakage : (float, float)
        Leakage conductance at centre of each valve, fraction of full conductance
        (default rig 0.015; "a few %", docs/plant.md; wear raises it).
    supply_pressure : (float, float)
        Supply, Pa absolute (nominal 620 kPa; kept below the 690 kPa sensor range).
    payload_mass : (float, float)
        Extra moving mass, kg (unloaded moving mass 0.1 kg).
    coulomb_friction : (float, float)
        N (the static level follows it: no Stribeck peak). docs/plant.md: 0.5–2 N.
    viscous_friction : (float, float)
        N·s/m. docs/plant.md: 5–20 N·s/m.
    load_force : (float, float)
        Constant external load along +x, N.
    """

    overlap: tuple[float, float] = _range(0.25, 0.70)
    leakage: tuple[float, float] = _range(0.005, 0.04)
    supply_pressure: tuple[float, float] = _range(540.0e3, 680.0e3)
    payload_mass: tuple[float, float] = _range(0.0, 0.5)
    coulomb_friction: tuple[float, float] = _range(0.5, 3.0)
    viscous_friction: tuple[float, float] = _range(5.0, 25.0)
    load_force: tuple[float, float] = _range(-20.0, 20.0)

    def __post_init__(self) -> None:
        limits = {"overlap": (0.0, 4.5), "leakage": (0.0, 0.5), "supply_pressure": (2.0e5, 2.0e6),
                  "payload_mass": (0.0, 1000.0), "coulomb_friction": (0.0, 1000.0),
                  "viscous_friction": (0.0, 1.0e5), "load_force": (-1.0e5, 1.0e5)}
        for name, (lo_lim, hi_lim) in limits.items():
            value = getattr(self, name)
            ok = (isinstance(value, (tuple, list)) and len(value) == 2
                  and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value))
            if not ok:
                raise ParameterError(f"RobustnessRanges.{name} = {value!r}: expected (low, high), two finite numbers")
            lo, hi = float(value[0]), float(value[1])
            if lo > hi:
                raise ParameterError(f"RobustnessRanges.{name} = {value!r}: low must not exceed high")
            if lo < lo_lim or hi > hi_lim:
                raise ParameterError(f"RobustnessRanges.{name} = {value!r}: must lie within [{lo_lim:g}, {hi_lim:g}]")

    @classmethod
    def around(cls, rig: Any) -> "RobustnessRanges":
        """The default ranges moved from the paper's rig to ``rig``.

        Overlaps keep their spread about the rig's mean overlap (−0.195/+0.255 V), leakage
        its factors (1/3 to 8/3 of the rig's), supply its shares (87–110 %, within the
        allowed range), payload adds up to 5 moving masses of the paper's rig scaled by the
        rig's mass ratio to the rig's own payload, friction its factors of the rig's own
        (0.5–3× and 0.5–2.5×; the force scale where the rig has none) and the constant load
        ±20 N times the force scale about the rig's own. On the paper's rig: the defaults.
        """
        from ..plant.rig_params import default_rig
        from .rig_defaults import rig_scales

        paper, d, s = default_rig(), cls(), rig_scales(rig)
        vb, vr, mech = rig.valve_base, rig.valve_rod, rig.mechanics

        def mean_overlap(r: Any) -> float:
            return 0.25 * (r.valve_base.overlap_negative + r.valve_base.overlap_positive
                           + r.valve_rod.overlap_negative + r.valve_rod.overlap_positive)

        def scaled(rng: tuple[float, float], factor: float) -> tuple[float, float]:
            return (rng[0] * factor, rng[1] * factor)

        def own(value: float, paper_value: float, fallback: float) -> float:
            return value / paper_value if value > 0 and paper_value > 0 else fallback

        shift = mean_overlap(rig) - mean_overlap(paper)
        leak = 0.5 * (vb.leakage_fraction + vr.leakage_fraction) / paper.valve_base.leakage_fraction
        p_ratio = rig.supply.pressure / paper.supply.pressure
        supply = (max(d.supply_pressure[0] * p_ratio, 2.0e5), min(d.supply_pressure[1] * p_ratio, 2.0e6))
        pay = (mech.payload_mass, mech.payload_mass + d.payload_mass[1] * s.mass)
        load = (mech.load_force + d.load_force[0] * s.force, mech.load_force + d.load_force[1] * s.force)
        return cls(
            overlap=(max(d.overlap[0] + shift, 0.0), min(d.overlap[1] + shift, 4.5)),
            leakage=(d.leakage[0] * leak, min(d.leakage[1] * leak, 0.5)),
            supply_pressure=supply, payload_mass=pay,
            coulomb_friction=scaled(d.coulomb_friction, own(mech.coulomb_friction, paper.mechanics.coulomb_friction,
                                                            s.force)),
            viscous_friction=scaled(d.viscous_friction, own(mech.viscous_friction, paper.mechanics.viscous_friction,
                                                            s.force / (s.length * s.omega))),
            load_force=load)

    def bounds(self) -> list[tuple[float, float]]:
        """(low, high) of each entry of :data:`SAMPLE_KEYS`, in order."""
        o, lk = self.overlap, self.leakage
        return [tuple(map(float, r)) for r in (o, o, o, o, lk, lk, self.supply_pressure, self.payload_mass,
                                                 self.coulomb_friction, self.viscous_friction, self.load_force)]


def sample_rigs(n: int, seed: int = 0, ranges: RobustnessRanges | None = None) -> list[dict[str, float]]:
    """Draw ``n`` rig samples (dicts keyed by :data:`SAMPLE_KEYS`, plus ``noise_seed``).

    Uniform in each range, independent; from ``numpy.random.default_rng`` streams
    spawned off ``seed``, so the same seed gives the same samples, and the first ``k``
    samples do not depend on ``n``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ParameterError(f"sample_rigs: n = {n!r}: must be an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"sample_rigs: seed = {seed!r}: must be an integer >= 0")
    ranges = RobustnessRanges() if ranges is None else ranges
    if not isinstance(ranges, RobustnessRanges):
        raise ParameterError(f"sample_rigs: ranges must be RobustnessRanges, got {type(ranges).__name__}")
    param_ss, noise_ss = np.random.SeedSequence(int(seed)).spawn(2)
    u = np.random.default_rng(param_ss).random((int(n), len(SAMPLE_KEYS)))
    noise_seeds = np.random.default_rng(noise_ss).integers(0, 2**31 - 1, size=int(n))
    bounds = np.array(ranges.bounds())
    values = bounds[:, 0] + u * (bounds[:, 1] - bounds[:, 0])
    out = []
    for i in range(int(n)):
        row = {"rig": i, **{k: float(v) for (k, _), v in zip(SAMPLE_KEYS, values[i])}}
        row["noise_seed"] = int(noise_seeds[i])
        out.append(row)
    return out


def _stiction_ratio(mech: Any) -> float:
    """Static over Coulomb friction of the base rig (1 where it has no Stribeck peak, as the paper's)."""
    return mech.static_friction / mech.coulomb_friction if mech.coulomb_friction > 0 else 1.0


def rig_from_sample(sample: dict[str, float], base: Any = None):
    """The :class:`~pneuservo.plant.rig_params.RigParams` of one sample (``base``: default rig); the static
    friction keeps the base rig's ratio to the Coulomb level."""
    from ..plant.rig_params import default_rig

    rig = default_rig() if base is None else base
    r = dataclasses.replace
    return r(
        rig,
        valve_base=r(rig.valve_base, overlap_negative=sample["overlap_neg_1"], overlap_positive=sample["overlap_pos_1"],
                     leakage_fraction=sample["leakage_1"]),
        valve_rod=r(rig.valve_rod, overlap_negative=sample["overlap_neg_2"], overlap_positive=sample["overlap_pos_2"],
                    leakage_fraction=sample["leakage_2"]),
        supply=r(rig.supply, pressure=sample["supply_pressure"]),
        mechanics=r(rig.mechanics, payload_mass=sample["payload_mass"], coulomb_friction=sample["coulomb_friction"],
                    static_friction=sample["coulomb_friction"] * _stiction_ratio(rig.mechanics), viscous_friction=sample["viscous_friction"],
                    load_force=sample["load_force"]),
    )
