"""Recommended excitation for identification: valve-command programmes of steps, ramps and chirps.

Two programmes, both open loop (the valve commands are fixed in advance, as ``pneuservo
openloop`` plays them), both starting and ending at rest with the spools centred (the
replay starts from rest, ``identify/replay.py``):

* :func:`blocked_programme` — the rod clamped at mid-stroke (as for the deadband learning,
  paper §4.1). Each valve alone steps out of centre to both sides at levels from inside a
  typical deadband to fully open, back to centre after each step (the overlap, the flow
  capacity and the leakage of each path: the chamber fills or empties through it alone,
  then settles on the leakage); then both valves together in antiphase through a chirp.
  No motion: any amplitude is safe; the pressures stay between atmosphere and supply.
* :func:`free_programme` — the rod free. Antisymmetric commands (``5 V ± a``: one chamber
  fills while the other empties, as a position controller drives them) at a few moderate
  levels, each held until the rod has crossed the stroke and stands at the end stop, then
  centre; then each valve alone, the other chamber closed. The levels
  are set beyond the rig's mean overlap by an amount divided by how fast its rod moves
  (flow capacity over piston area, relative to the paper's rig), so that on the starting
  rig the rod reaches the stops at about half a metre per second, never beyond
  :data:`FREE_LEVEL_LIMIT` from centre (:func:`impact_speeds` says how fast it did).
  Without feedback the rod does reach the stops: the replay is put where the measured rod
  stands after each arrival (``identify/replay.py``), so the impacts themselves are not
  fitted. There is no free-rod chirp: open loop it rattles the rod against a stop, impact
  after impact with no standstill between them, and made the fit's cost rough (one seeded
  draw stopped with the Coulomb friction 18 % off; without the chirp, 1 %; docs/identify.md).

A programme is a list of :class:`Segment` (hold, ramp, chirp) and writes to TOML
(:meth:`Programme.to_toml`, :func:`load_programme`); :meth:`Programme.commands` gives the
command of every control sample. Those classes are defined in :mod:`pneuservo.sim.programme`
(the real-time runtime plays programme files too: ``pneuservo run PROGRAMME.toml --io
io.toml``, ``rt/programme.py``) and re-exported here. :func:`simulate_programme` plays one on
a simulated rig (:func:`pneuservo.run` of a :func:`~pneuservo.sim.plan.prepare_programme` plan,
once the programme's length is checked as a run on a rig checks it), which is also the dry run
of the identification.
"""

from __future__ import annotations

import numpy as np

from ..params import ParameterError
from ..plant.rig_params import RigParams, default_rig
from ..sim.programme import PROGRAMME_KIND, Programme, Segment, load_programme

__all__ = ["Segment", "Programme", "blocked_programme", "free_programme", "recommended_programmes", "load_programme",
           "simulate_programme", "impact_speeds", "FREE_LEVEL_LIMIT", "PROGRAMME_KIND"]

#: largest distance from centre of a free-rod command, V
FREE_LEVEL_LIMIT = 1.3
# step levels of the blocked-rod programme, V from centre: inside a typical deadband to fully open
_BLOCKED_LEVELS = (0.3, 0.5, 0.7, 1.0, 1.5, 3.0, 5.0)
_BLOCKED_LEVELS_SHORT = (0.4, 0.7, 1.5, 5.0)
# free-rod traverse levels, V from centre, alternating in direction
_FREE_LEVELS = (0.6, 0.8, 1.0, 1.3, 0.7, 1.1)
_FREE_LEVELS_SHORT = (0.7, 1.0, 1.3, 0.8)
# how long the default rig takes to cross its stroke at these levels, with margin, s
_TRAVERSE_TIME = 0.4
# the rigs the programmes are designed for, relative to the default rig's fill time (air volume per flow
# capacity): up to 50× (longer holds make a programme too long); a faster rig holds at least half the
# default's hold times (longer than it needs, never shorter)
_FLOW_TIME_MIN, _FLOW_TIME_MAX = 0.5, 50.0


def _flow_time_scale(rig: RigParams) -> float:
    """How much longer than the default rig this rig's rod takes to cross its stroke (air volume per flow capacity)."""
    ref = default_rig()

    def volume_per_flow(r: RigParams) -> float:
        c = r.cylinder
        flow = min(r.valve_base.sonic_conductance, r.valve_rod.sonic_conductance) * r.supply.pressure
        return (c.area_base * c.stroke + c.dead_volume_base) / flow

    ratio = volume_per_flow(rig) / volume_per_flow(ref)
    if ratio > _FLOW_TIME_MAX:
        raise ParameterError(f"excitation: this rig's valves take {ratio:.3g}× as long as the paper's rig's to fill its "
                             f"cylinder; the programmes are designed for at most {_FLOW_TIME_MAX:g}× (check "
                             "valve_base.sonic_conductance, valve_rod.sonic_conductance in m³/(s·Pa), and the cylinder)")
    return float(max(ratio, _FLOW_TIME_MIN))


def _speed_scale(rig: RigParams) -> float:
    """How much faster than the default rig this rig's rod moves at the same opening (flow capacity over piston area)."""
    ref = default_rig()

    def capacity(r: RigParams) -> float:
        return min(r.valve_base.sonic_conductance, r.valve_rod.sonic_conductance) * r.supply.pressure / r.cylinder.area_base

    # no band: a slow rig's levels stop at FREE_LEVEL_LIMIT, a fast one's at 0.1 V beyond the overlap
    return float(capacity(rig) / capacity(ref))


def _mean_overlap(rig: RigParams) -> float:
    v1, v2 = rig.valve_base, rig.valve_rod
    return (v1.overlap_negative + v1.overlap_positive + v2.overlap_negative + v2.overlap_positive) / 4.0


def _free_level(rig: RigParams, level: float) -> float:
    """A free-rod level (V from centre) for ``rig``: the default rig's ``level`` as a distance beyond the mean
    overlap, divided by how much faster this rig moves (so the rod crosses at about the same speed), within
    0.1 V beyond the overlap and :data:`FREE_LEVEL_LIMIT`."""
    ref_overlap = _mean_overlap(default_rig())
    overlap = _mean_overlap(rig)
    beyond = (level - ref_overlap) / _speed_scale(rig)
    return round(float(np.clip(overlap + max(beyond, 0.1), 0.0, FREE_LEVEL_LIMIT)), 3)


def blocked_programme(rig: RigParams | None = None, short: bool = False) -> Programme:
    """The blocked-rod programme (rod clamped at mid-stroke); about 14 s (``short``: 6 s).

    Parameters
    ----------
    rig : RigParams, optional
        The rig it is for (its flow capacity and volumes set how long each step is held).
    short : bool
        Fewer step levels and a shorter chirp (tests, quick benchmarks).
    """
    rig = default_rig() if rig is None else rig
    scale = _flow_time_scale(rig)
    hold = round(0.15 * scale, 3)
    segs = [Segment("hold", 0.5)]
    for valve in (1, 2):
        for level in _BLOCKED_LEVELS_SHORT if short else _BLOCKED_LEVELS:
            for sign in (1.0, -1.0):
                u = 5.0 + sign * level
                segs.append(Segment("hold", hold, u1=u if valve == 1 else 5.0, u2=u if valve == 2 else 5.0))
                segs.append(Segment("hold", hold))
    segs.append(Segment("chirp", 2.5 if short else 5.0, amplitude1=1.5, amplitude2=-1.5, f0=0.5, f1=20.0))
    segs.append(Segment("hold", 0.5))
    return Programme(
        "identify_blocked",
        "Rod clamped at mid-stroke: each valve alone steps out of centre to both sides (inside the deadband to fully "
        "open), then both valves in antiphase through a 0.5-20 Hz chirp. Clamp the rod before playing it.",
        True, tuple(segs))


def free_programme(rig: RigParams | None = None, short: bool = False) -> Programme:
    """The free-rod programme; about 12 s on the default rig (``short``: 7 s).

    Parameters
    ----------
    rig : RigParams, optional
        The rig it is for: how long a level is held so that the rod crosses the stroke
        scales with its air volume over its flow capacity.
    short : bool
        Fewer levels and a shorter chirp.
    """
    rig = default_rig() if rig is None else rig
    traverse = round(_TRAVERSE_TIME * _flow_time_scale(rig), 3)
    segs = [Segment("hold", 0.5)]
    sign = 1.0
    levels = [_free_level(rig, lv) for lv in (_FREE_LEVELS_SHORT if short else _FREE_LEVELS)]
    for level in levels:
        segs.append(Segment("hold", traverse, u1=5.0 + sign * level, u2=5.0 - sign * level))
        segs.append(Segment("hold", 0.3))
        sign = -sign
    singles = [_free_level(rig, lv) for lv in ((1.0,) if short else (0.8, 1.2))]
    for single in singles:
        for valve in (1, 2):
            for sign in (1.0, -1.0):
                u = 5.0 + sign * single
                segs.append(Segment("hold", 0.3, u1=u if valve == 1 else 5.0, u2=u if valve == 2 else 5.0))
                segs.append(Segment("hold", 0.3))
    segs.append(Segment("hold", 0.2))
    return Programme(
        "identify_free",
        f"Rod free: antisymmetric commands (5 V ± {min(levels):g}…{max(levels):g} V) held until the rod stands at the "
        f"end stop, alternating; then each valve alone, the other chamber closed, "
        f"{' and '.join(f'{v:g}' for v in singles)} V each way.",
        False, tuple(segs))


def recommended_programmes(rig: RigParams | None = None, short: bool = False) -> list[Programme]:
    """The blocked-rod and the free-rod programme for ``rig``."""
    return [blocked_programme(rig, short), free_programme(rig, short)]


def simulate_programme(rig: RigParams, programme: Programme, seed: int = 0, noise: bool = True):
    """Play ``programme`` on the simulated ``rig`` (clamped at mid-stroke if the programme says so),
    refusing first, in one line, a programme longer than a run on a rig may be
    (:func:`pneuservo.rt.programme.length_problem`: at most
    :data:`~pneuservo.rt.programme.MAX_PROGRAMME_DURATION` s, and tables that fit in memory), as
    ``pneuservo run PROGRAMME --io`` refuses it: before one command array is built.

    The run is :func:`pneuservo.run` of :func:`~pneuservo.sim.plan.prepare_programme` (``seed``:
    the sensor noise, ≥ 0; ``noise``: add it).

    Returns
    -------
    SimResult
        The open-loop result (:func:`pneuservo.sim.open_loop.simulate_open_loop`): the log
        that ``identify`` reads, with the rig and the programme's name in its metadata.
    """
    from ..rt.programme import length_problem
    from ..runs import run
    from ..sim.plan import prepare_programme

    if not isinstance(programme, Programme):
        raise ParameterError(f"programme = {programme!r}: expected a Programme (sim.programme.load_programme)")
    if not isinstance(rig, RigParams):
        raise ParameterError(f"rig = {rig!r}: expected RigParams")
    too_long = length_problem(programme, rig.control_period)  # before the commands are built
    if too_long:
        raise ParameterError(too_long)
    return run(prepare_programme(programme, rig, seed=seed, noise=noise))


def impact_speeds(result) -> np.ndarray:
    """Speeds (m/s) at which the simulated rod of an open-loop result met an end stop, in order."""
    x, v = result["x"], result["v"]
    stroke = float(result.metadata["rig"]["cylinder"]["stroke"])
    contact = (x < 0.0) | (x > stroke)
    starts = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
    return np.abs(v[starts - 1])
