"""Rigs the identification tests fit: seeded draws of the robustness sampler with their own geometry, and their logs."""

import dataclasses

import numpy as np

from pneuservo.experiments.robustness import rig_from_sample, sample_rigs
from pneuservo.identify.excitation import recommended_programmes, simulate_programme
from pneuservo.identify.logs import MeasuredLog
from pneuservo.plant import default_rig

r_ = dataclasses.replace


def drawn_rig(seed: int, index: int = 0):
    """``(true rig, starting rig, noise seed)``.

    The true rig is sample ``index`` of ``sample_rigs(seed=seed)`` (valve overlaps and leakage,
    supply, payload, friction, load) with its own bore, rod, stroke, dead volumes, moving mass
    and valve flow capacities drawn from a generator seeded by (seed, index). The starting rig
    is the paper's rig with what a user knows: geometry, position-sensor range, supply,
    payload, load.
    """
    s = sample_rigs(index + 1, seed=seed)[index]
    base = rig_from_sample(s)
    g = np.random.default_rng([seed, index, 7])
    bore = g.uniform(0.020, 0.040)
    rod = bore * g.uniform(0.25, 0.35)
    stroke = g.uniform(0.04, 0.10)
    cyl = r_(base.cylinder, bore=bore, rod_diameter=rod, stroke=stroke,
             dead_volume_base=g.uniform(2e-6, 6e-6), dead_volume_rod=g.uniform(2e-6, 6e-6))
    c = base.valve_base.sonic_conductance
    truth = r_(base, cylinder=cyl, sensors=r_(base.sensors, position_range=stroke),
               valve_base=r_(base.valve_base, sonic_conductance=c * g.uniform(0.6, 1.5)),
               valve_rod=r_(base.valve_rod, sonic_conductance=c * g.uniform(0.6, 1.5)),
               mechanics=r_(base.mechanics, moving_mass=g.uniform(0.08, 0.3)))
    d = default_rig()
    start = r_(d, cylinder=r_(d.cylinder, bore=bore, rod_diameter=rod, stroke=stroke), supply=truth.supply,
               sensors=truth.sensors,
               mechanics=r_(d.mechanics, payload_mass=truth.mechanics.payload_mass,
                            load_force=truth.mechanics.load_force))
    return truth, start, int(s["noise_seed"])


def log_of(result, name: str, blocked: bool, supply_logged: bool = True) -> MeasuredLog:
    """A :class:`MeasuredLog` of an open-loop result (what ``read_log`` makes of its Parquet file)."""
    return MeasuredLog(name, name, float(result.t[1] - result.t[0]), result.t, result["u1"], result["u2"],
                       result["f_ext"], result["p_supply"] if supply_logged else None, result["x_meas"],
                       result["p1_meas"], result["p2_meas"], blocked)


def programme_logs(truth, start, noise_seed: int, short: bool = True) -> list[MeasuredLog]:
    """The recommended programmes (designed for ``start``) played on ``truth``, sensor noise on."""
    logs = []
    for k, pr in enumerate(recommended_programmes(start, short=short)):
        res = simulate_programme(truth, pr, seed=noise_seed + k)
        logs.append(log_of(res, pr.name, pr.blocked))
    return logs


def relative_errors(truth, values: dict) -> dict:
    """Field → (fitted / true − 1)."""
    from pneuservo.params import describe

    true = {row[0]: row[1] for row in describe(truth)}
    return {name: value / true[name] - 1.0 for name, value in values.items()}
