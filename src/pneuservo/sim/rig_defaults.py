"""Defaults scaled to the user's rig: calibration programme, minimum force, references, starting gains.

The shipped gains, the deadband-learning programme (110 + 135 N minimum force, 245 ± 67.5 N
force sines) and the position references (3.8 cm peak-to-peak about mid-stroke) belong to the
paper's rig: a 27 mm bore, 50.8 mm stroke, 0.1 kg rod at 620 kPa. A rig of another size needs
other values. Each is scaled here by the ratio of one physical quantity of the user's rig to
the paper's (:func:`rig_scales`), so that on the paper's rig every ratio is exactly 1 and every
default is the shipped one:

========================  ======================================================================
``force``                 force capacity of the smaller chamber, ``a_min·p_s`` (N)
``length``                stroke L (m)
``flow_gain``             valve flow per volt of spool beyond the overlap, ``C·p_s/(5 − o)``
                          (the ``K_q`` of docs/controller.md §3)
``mass``                  moving mass plus payload (kg)
``omega``                 pneumatic natural frequency at mid-stroke and half the supply pressure,
                          ``sqrt(γ p (a1²/V1 + a2²/V2) / m)`` (rad/s)
``volume_per_area``       ``V/a`` of the chambers at mid-stroke (m)
========================  ======================================================================

and the starting gains keep the shipped ones except two whose units carry the rig's size:
``G_s`` (V·s/m², the coupling of the force loop to the sliding surface) goes as force/length
and ``G_Ψ`` (the deadband learning rates) as ``(V/a)/force``. The other gains were tried scaled
too and left alone, measured on 13 rigs (docs/tuning.md, "Rig-aware defaults": the 4-scenario
cost's geometric mean was 0.0209 this way, 0.0311 with every gain shipped, 0.0245 with the
force-loop gains ``G_f, G_v, G_fd`` also scaled by the valve's ``1/K_q`` of Eq. 23; on 11 of them
0.039 against 0.020 with ``K`` ∝ m·ω, ``Λ`` ∝ ω and ``G_Γ`` by the units of Eq. 27 as well). These are
starting points for tuning (docs/tuning.md), not tuned values.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from ..constants import G_STANDARD, GAMMA_AIR
from ..plant.rig_params import RigParams, default_rig
from ..plant.valve import SPOOL_TRAVEL

__all__ = ["RigScales", "rig_scales", "rig_gains", "rig_settings", "calibration_scenario", "position_reference",
           "rig_scenario", "payload_note", "mass_estimate_start", "RIG_SCALED_SCENARIOS"]

#: catalogue scenarios :func:`rig_scenario` knows how to scale (their references and loads)
RIG_SCALED_SCENARIOS = ("deadband_learning", "position_adaptive", "position_no_adapt", "position_sine_5hz",
                        "position_loaded", "position_step_load", "position_impacts", "position_square_1hz",
                        "position_sawtooth_1hz", "force_sine_1hz", "force_sine_3hz", "force_sine_5hz",
                        "force_square_1hz", "force_sawtooth_1hz")


@dataclass(frozen=True)
class RigScales:
    """Ratios of the user's rig to the paper's (all 1.0 for the paper's rig; module docstring)."""

    force: float
    length: float
    flow_gain: float
    mass: float
    omega: float
    volume_per_area: float


def _quantities(rig: RigParams) -> dict[str, float]:
    c, mech, p_s = rig.cylinder, rig.mechanics, rig.supply.pressure
    a1, a2 = c.area_base, c.area_rod
    v1, v2 = rig.chamber_volumes(0.5 * c.stroke)  # the lines' volume included, as the plant has it
    overlap = 0.25 * (rig.valve_base.overlap_negative + rig.valve_base.overlap_positive
                      + rig.valve_rod.overlap_negative + rig.valve_rod.overlap_positive)
    conductance = 0.5 * (rig.valve_base.sonic_conductance + rig.valve_rod.sonic_conductance)
    m = mech.total_mass
    k_pneu = GAMMA_AIR * 0.5 * p_s * (a1 * a1 / v1 + a2 * a2 / v2)
    return {"force": min(a1, a2) * p_s, "length": c.stroke, "flow_gain": conductance * p_s / (SPOOL_TRAVEL - overlap),
            "mass": m, "omega": math.sqrt(k_pneu / m), "volume_per_area": 0.5 * (v1 / a1 + v2 / a2)}


def rig_scales(rig: RigParams) -> RigScales:
    """The ratios of ``rig`` to the paper's rig (:func:`~pneuservo.plant.rig_params.default_rig`)."""
    mine, paper = _quantities(rig), _quantities(default_rig())
    return RigScales(**{k: mine[k] / paper[k] for k in mine})


def rig_gains(rig: RigParams, gains: Any = None) -> Any:
    """The shipped :class:`~pneuservo.control.ApcGains` (or ``gains``) with ``G_s`` and ``G_Ψ`` scaled to
    ``rig`` (module docstring)."""
    from ..control import ApcGains

    g = ApcGains() if gains is None else gains
    s = rig_scales(rig)
    psi = s.volume_per_area / s.force
    return dataclasses.replace(g, g_s=g.g_s * s.force / s.length, gpsi_b0=g.gpsi_b0 * psi, gpsi_dn=g.gpsi_dn * psi,
                               gpsi_dp=g.gpsi_dp * psi)


def rig_settings(rig: RigParams) -> dict[str, float]:
    """:class:`~pneuservo.control.ApcSettings` overrides for ``rig``: minimum force, split width and load
    bound with the force scale, the model's initial and largest mass with the moving mass (and its smallest,
    ``m_min``, down to the initial one on a rig so light that m̂₀ falls below the shipped m_min)."""
    from ..control import ApcSettings

    st, s = ApcSettings(), rig_scales(rig)
    out = {"f0": st.f0 * s.force, "split_eps": st.split_eps * s.force, "eta_max": st.eta_max * s.force,
           "m_init": st.m_init * s.mass, "m_max": max(st.m_max, 20.0 * st.m_init * s.mass)}
    if out["m_init"] < st.m_min:  # continuous at the bound: a rig just above it has m_min ≈ m̂₀ too
        out["m_min"] = out["m_init"]
    return out


def position_reference(rig: RigParams, reference: Any) -> Any:
    """A position reference of the paper's rig (about mid-stroke) moved to ``rig``: same share of the stroke."""
    s = rig_scales(rig)
    changes = {}
    if hasattr(reference, "amplitude"):
        changes["amplitude"] = reference.amplitude * s.length
    if hasattr(reference, "offset"):
        changes["offset"] = reference.offset * s.length
    return dataclasses.replace(reference, **changes)


def rig_scenario(scenario: Any, rig: RigParams, move: bool = True) -> Any:
    """A catalogue scenario moved to ``rig``: its reference (position: share of the stroke; force: share of
    the force capacity), its loads (weight, step load, impacts, spring), the controller's starting gains
    (:func:`rig_gains`) and rig settings (:func:`rig_settings`); the scenario's own ``apc`` tables win
    over those. On the paper's rig the scenario is unchanged. ``move=False`` keeps the reference and the
    loads as written (a scenario file written for the rig) and adds only the gains and settings."""
    from ..params import deep_merge, to_dict
    from .disturbances import Impacts, Spring, StepLoad, Weight
    from .scenario import Mode

    apc = deep_merge({"gains": to_dict(rig_gains(rig)), "settings": rig_settings(rig)}, scenario.apc)
    if not move:
        return scenario.replace(apc=apc)
    s = rig_scales(rig)
    if scenario.mode is Mode.POSITION:
        ref = position_reference(rig, scenario.reference)
    else:
        changes = {k: getattr(scenario.reference, k) * s.force for k in ("amplitude", "offset", "value")
                   if hasattr(scenario.reference, k)}
        ref = dataclasses.replace(scenario.reference, **changes)
    dists = []
    for d in scenario.disturbances:
        if isinstance(d, StepLoad):
            d = dataclasses.replace(d, force=d.force * s.force)
        elif isinstance(d, Impacts):
            d = dataclasses.replace(d, amplitude=d.amplitude * s.force)
        elif isinstance(d, Weight):
            d = dataclasses.replace(d, weight=d.weight * s.force)
        elif isinstance(d, Spring):
            d = dataclasses.replace(d, stiffness=d.stiffness * s.force / s.length,
                                    free_position=d.free_position * s.length)
        dists.append(d)
    return scenario.replace(reference=ref, disturbances=tuple(dists), apc=apc)


def calibration_scenario(rig: RigParams | None = None) -> Any:
    """The deadband-learning programme (paper §4.1) for ``rig``: its force references and minimum force
    scaled by the force capacity (the built-in ``deadband_learning`` on the paper's rig)."""
    from .scenario import builtin_scenario

    sc = builtin_scenario("deadband_learning")
    return sc if rig is None else rig_scenario(sc, rig)


def mass_estimate_start(scenario: Any, rig: RigParams | None = None) -> float | None:
    """Where the paper's controller starts its mass estimate m̂ in a run of ``scenario``, kg: its ``apc`` settings'
    ``m_init`` (:func:`rig_scenario` puts the rig's moving mass plus payload there, :func:`rig_settings`), else that
    of ``rig``, else the shipped one; None for a baseline controller (no mass estimate)."""
    from ..control import ApcSettings
    from .scenario import ControllerKind

    if scenario.controller is not ControllerKind.APC:
        return None
    default = rig_settings(rig)["m_init"] if rig is not None else ApcSettings().m_init
    return float((scenario.apc.get("settings") or {}).get("m_init", default))


def payload_note(scenario: Any, rig: RigParams) -> str | None:
    """One line when ``scenario`` (as run: moved to ``rig``) hangs a weight on the rod that ``rig`` does not state
    as its payload (``mechanics.payload_mass`` off by more than 1 %), else None.

    The controller's mass estimate starts at the rig file's moving mass plus payload (:func:`rig_settings`) and
    its σ-modification pulls it back there, so on a rig set up with the weight the rig file should state it
    (docs/tuning.md, "A set-up that carries a payload"); the paper's own loaded experiment leaves it to the
    adaptation, so this is a note, not an error.
    """
    from .disturbances import Weight

    weights = [d for d in scenario.disturbances if isinstance(d, Weight)]
    start = mass_estimate_start(scenario, rig)
    if not weights or start is None:
        return None
    hung = weights[-1].weight / G_STANDARD
    stated = rig.mechanics.payload_mass
    if abs(stated - hung) <= 0.01 * hung:
        return None
    return (f"note: {scenario.name} hangs a {weights[-1].weight:.3g} N weight on the rod ({hung:.3g} kg); the rig "
            f"file states payload_mass = {stated:.3g} kg, so the controller's mass estimate starts at {start:.3g} kg. "
            "A set-up that carries the weight states it in its rig file ([mechanics] payload_mass; docs/tuning.md, "
            "\"A set-up that carries a payload\")")

