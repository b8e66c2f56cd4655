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
command of every control sample. :func:`simulate_programme` plays one on a simulated rig
(:func:`pneuservo.sim.open_loop.simulate_open_loop`), which is also the dry run of the
identification.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..params import ParameterError, from_dict, load_toml, spec, to_dict, validate
from ..plant.rig_params import RigParams, default_rig

__all__ = ["Segment", "Programme", "blocked_programme", "free_programme", "recommended_programmes", "load_programme",
           "simulate_programme", "impact_speeds", "FREE_LEVEL_LIMIT", "PROGRAMME_KIND"]

#: the ``kind`` of a programme file
PROGRAMME_KIND = "valve_programme"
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


@dataclass(frozen=True)
class Segment:
    """One piece of a programme: both valve commands over ``duration`` seconds.

    ``kind`` ``"hold"``: constant ``u1``, ``u2``; ``"ramp"``: linear from ``u1``, ``u2`` to
    ``u1_end``, ``u2_end``; ``"chirp"``: ``u_i = u_i + amplitude_i · sin(2π(f0 t + (f1 − f0) t² / (2 T)))``
    (a linear sweep from ``f0`` to ``f1`` Hz; a negative amplitude is the antiphase).
    """

    kind: str = "hold"
    duration: float = spec(0.1, "s", 0.0, 3600.0, "length of the segment", lo_open=True)
    u1: float = spec(5.0, "V", 0.0, 10.0, "valve 1 command (at the start of a ramp; the centre of a chirp)")
    u2: float = spec(5.0, "V", 0.0, 10.0, "valve 2 command (at the start of a ramp; the centre of a chirp)")
    u1_end: float = spec(5.0, "V", 0.0, 10.0, "ramp: valve 1 command at the end")
    u2_end: float = spec(5.0, "V", 0.0, 10.0, "ramp: valve 2 command at the end")
    amplitude1: float = spec(0.0, "V", -5.0, 5.0, "chirp: amplitude of valve 1")
    amplitude2: float = spec(0.0, "V", -5.0, 5.0, "chirp: amplitude of valve 2")
    f0: float = spec(1.0, "Hz", 0.0, 500.0, "chirp: start frequency")
    f1: float = spec(10.0, "Hz", 0.0, 500.0, "chirp: end frequency")

    def __post_init__(self) -> None:
        validate(self)
        if self.kind not in ("hold", "ramp", "chirp"):
            raise ParameterError(f"Segment.kind = {self.kind!r}: allowed values are 'hold', 'ramp', 'chirp'")
        if self.kind == "chirp":
            for valve, centre, amp in ((1, self.u1, self.amplitude1), (2, self.u2, self.amplitude2)):
                if centre - abs(amp) < 0.0 or centre + abs(amp) > 10.0:
                    raise ParameterError(f"Segment (chirp): u{valve} = {centre:g} V ± {abs(amp):g} V leaves 0–10 V")

    def commands(self, period: float) -> tuple[np.ndarray, np.ndarray]:
        """(u1, u2) at each control sample of the segment, V."""
        n = max(int(round(self.duration / period)), 1)
        t = np.arange(n) * period
        if self.kind == "hold":
            return np.full(n, self.u1), np.full(n, self.u2)
        if self.kind == "ramp":
            s = t / self.duration
            return self.u1 + (self.u1_end - self.u1) * s, self.u2 + (self.u2_end - self.u2) * s
        phase = 2.0 * math.pi * (self.f0 * t + 0.5 * (self.f1 - self.f0) / self.duration * t * t)
        wave = np.sin(phase)
        return self.u1 + self.amplitude1 * wave, self.u2 + self.amplitude2 * wave


@dataclass(frozen=True)
class Programme:
    """An open-loop valve-command programme.

    Attributes
    ----------
    name : str
        Name (the stem of the files written for it).
    description : str
        What it is for and how to run it.
    blocked : bool
        The rod must be clamped (at mid-stroke) while it plays.
    segments : tuple of Segment
        The pieces, in order.
    """

    name: str
    description: str
    blocked: bool
    segments: tuple[Segment, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not self.segments:
            raise ParameterError(f"programme {self.name!r}: no segments")
        if not all(isinstance(s, Segment) for s in self.segments):
            raise ParameterError(f"programme {self.name!r}: segments must be Segment objects")

    @property
    def duration(self) -> float:
        """Length, s."""
        return float(sum(s.duration for s in self.segments))

    def commands(self, period: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """(u1, u2) at every control sample, V (0–10, 5 = centre)."""
        parts = [s.commands(period) for s in self.segments]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def to_toml(self) -> str:
        """The programme file (:func:`load_programme` reads it back)."""
        import tomli_w

        data = {"kind": PROGRAMME_KIND, "name": self.name, "description": self.description, "blocked": self.blocked,
                "duration": round(self.duration, 9),
                "segments": [{k: v for k, v in to_dict(s).items() if k in _SEGMENT_KEYS[s.kind]} for s in self.segments]}
        head = (f"# pneuservo valve-command programme for identification (identify/excitation.py): {self.duration:.1f} s,\n"
                f"# rod {'clamped at mid-stroke' if self.blocked else 'free'}; commands in V (5 V = centre)\n")
        return head + tomli_w.dumps(data)

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write :meth:`to_toml` (atomic, never over an existing file unless ``overwrite``)."""
        from ..files import write_text

        return write_text(path, self.to_toml(), overwrite)


_COMMON_KEYS = ("kind", "duration", "u1", "u2")
#: the keys a segment of each kind writes
_SEGMENT_KEYS = {"hold": _COMMON_KEYS, "ramp": _COMMON_KEYS + ("u1_end", "u2_end"),
                 "chirp": _COMMON_KEYS + ("amplitude1", "amplitude2", "f0", "f1")}


def load_programme(path: str | os.PathLike) -> Programme:
    """Read a programme file written by :meth:`Programme.to_toml`; every problem names the file and the key."""
    data = load_toml(path, "programme file")
    if data.get("kind") != PROGRAMME_KIND:
        raise ParameterError(f"{path}: kind = {data.get('kind')!r}; a programme file has kind = {PROGRAMME_KIND!r}")
    allowed = ("kind", "name", "description", "blocked", "duration", "segments")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ParameterError(f"{path}: unknown key {unknown[0]!r}; allowed keys are {', '.join(allowed)}")
    segs = data.get("segments")
    if not isinstance(segs, list) or not segs:
        raise ParameterError(f"{path}: segments must be a non-empty array of tables ([[segments]])")
    try:
        segments = tuple(from_dict(Segment, s, path=f"segments[{i}]") for i, s in enumerate(segs))
        name, description, blocked = data.get("name", Path(path).stem), data.get("description", ""), data.get("blocked")
        if not isinstance(blocked, bool):
            raise ParameterError(f"blocked = {blocked!r}: expected true or false")
        return Programme(str(name), str(description), blocked, segments)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def _flow_time_scale(rig: RigParams) -> float:
    """How much longer than the default rig this rig's rod takes to cross its stroke (air volume per flow capacity)."""
    ref = default_rig()

    def volume_per_flow(r: RigParams) -> float:
        c = r.cylinder
        flow = min(r.valve_base.sonic_conductance, r.valve_rod.sonic_conductance) * r.supply.pressure
        return (c.area_base * c.stroke + c.dead_volume_base) / flow

    return float(np.clip(volume_per_flow(rig) / volume_per_flow(ref), 0.5, 50.0))


def _speed_scale(rig: RigParams) -> float:
    """How much faster than the default rig this rig's rod moves at the same opening (flow capacity over piston area)."""
    ref = default_rig()

    def capacity(r: RigParams) -> float:
        return min(r.valve_base.sonic_conductance, r.valve_rod.sonic_conductance) * r.supply.pressure / r.cylinder.area_base

    return float(np.clip(capacity(rig) / capacity(ref), 0.1, 10.0))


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
    """Play ``programme`` on the simulated ``rig`` (clamped at mid-stroke if the programme says so).

    Returns
    -------
    SimResult
        The open-loop result (:func:`pneuservo.sim.open_loop.simulate_open_loop`): the log
        that ``identify`` reads, with the rig and the programme's name in its metadata.
    """
    from ..sim.open_loop import simulate_open_loop

    mech = rig.mechanics
    if programme.blocked:
        mech = dataclasses.replace(mech, blocked=True, blocked_position=rig.cylinder.stroke / 2)
    else:
        mech = dataclasses.replace(mech, blocked=False)
    played = dataclasses.replace(rig, mechanics=mech)
    u1, u2 = programme.commands(rig.control_period)
    result = simulate_open_loop(played, u1, u2, len(u1) * rig.control_period, seed=seed, noise=noise)
    result.metadata["programme"] = programme.name
    result.metadata["title"] = f"{programme.name} on the simulated rig"
    return result


def impact_speeds(result) -> np.ndarray:
    """Speeds (m/s) at which the simulated rod of an open-loop result met an end stop, in order."""
    x, v = result["x"], result["v"]
    stroke = float(result.metadata["rig"]["cylinder"]["stroke"])
    contact = (x < 0.0) | (x > stroke)
    starts = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
    return np.abs(v[starts - 1])
