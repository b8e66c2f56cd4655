"""Open-loop valve-command programmes: the pieces, the file, the command of every control sample.

A :class:`Programme` is a list of :class:`Segment` (hold, ramp, chirp) of both valve
commands, fixed in advance (no feedback), with whether the rod must be clamped while it
plays. It writes to TOML (:meth:`Programme.to_toml`, ``kind = "valve_programme"``) and
reads back (:func:`load_programme`); :meth:`Programme.commands` gives ``u1``, ``u2`` of every
control sample. Who plays one:

* :func:`pneuservo.identify.excitation.simulate_programme` on the simulated rig (the
  recommended identification programmes are designed there, ``identify/excitation.py``);
* ``pneuservo run PROGRAMME.toml --io io.toml`` on a rig, through the real-time runtime
  (``rt/programme.py``).

The definition lives here, below both (the runtime may not import ``identify``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..params import ParameterError, check_flag, from_dict, load_toml, spec, to_dict, validate

if TYPE_CHECKING:
    from ..plant.rig_params import RigParams

__all__ = ["Segment", "Programme", "load_programme", "is_programme_file", "PROGRAMME_KIND"]

#: the ``kind`` of a programme file
PROGRAMME_KIND = "valve_programme"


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
        """(u1, u2) at each control sample of the segment, V (``period``: the control period, s)."""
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
        """(u1, u2) at every control sample, V (0–10, 5 = centre); ``period``: the control period, s."""
        parts = [s.commands(period) for s in self.segments]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def played_rig(self, rig: RigParams) -> RigParams:
        """``rig`` as the programme needs it: the rod clamped at mid-stroke (``blocked``) or free."""
        mech = rig.mechanics
        if self.blocked:
            mech = dataclasses.replace(mech, blocked=True, blocked_position=rig.cylinder.stroke / 2)
        else:
            mech = dataclasses.replace(mech, blocked=False)
        return dataclasses.replace(rig, mechanics=mech)

    def to_dict(self) -> dict:
        """The contents of the programme file as a table (log metadata; :meth:`to_toml` writes it)."""
        return {"kind": PROGRAMME_KIND, "name": self.name, "description": self.description, "blocked": self.blocked,
                "duration": round(self.duration, 9),
                "segments": [{k: v for k, v in to_dict(s).items() if k in _SEGMENT_KEYS[s.kind]} for s in self.segments]}

    def to_toml(self) -> str:
        """The programme file (:func:`load_programme` reads it back)."""
        import tomli_w

        data = self.to_dict()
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
        for i, s in enumerate(segs):
            kind = s.get("kind", "hold") if isinstance(s, dict) else None
            if isinstance(kind, str) and kind in _SEGMENT_KEYS:  # a key of another kind (amplitude1 on a hold) would be ignored: refused
                foreign = [k for k in s if k not in _SEGMENT_KEYS[kind]]
                if foreign:
                    raise ParameterError(f"segments[{i}]: {foreign[0]!r} is not a key of a {kind!r} segment; its keys "
                                         f"are {', '.join(_SEGMENT_KEYS[kind])}")
        segments = tuple(from_dict(Segment, s, path=f"segments[{i}]") for i, s in enumerate(segs))
        name, description, blocked = data.get("name", Path(path).stem), data.get("description", ""), data.get("blocked")
        for key, value in (("name", name), ("description", description)):
            if not isinstance(value, str):
                raise ParameterError(f"{key} = {value!r}: expected a string")
        blocked = check_flag("blocked", blocked)
        if "duration" in data:  # the file's own total (Programme.to_dict writes it): must agree with the segments
            d, total = data["duration"], float(sum(seg.duration for seg in segments))
            if (isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d)
                    or abs(d - total) > 1e-6 * max(1.0, total)):
                raise ParameterError(f"duration = {d!r} s: must be the sum of the segments' durations, {total:g} s "
                                     "(or be left out)")
        return Programme(str(name), str(description), blocked, segments)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def is_programme_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a TOML file whose top-level ``kind`` is :data:`PROGRAMME_KIND` (``pneuservo run``
    plays it as a programme; any other file, or one that does not read as TOML, is not one)."""
    p = Path(path)
    if p.suffix.lower() != ".toml" or not p.is_file():
        return False
    try:
        return load_toml(p, "programme file").get("kind") == PROGRAMME_KIND
    except ParameterError:
        return False
