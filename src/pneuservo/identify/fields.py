"""The rig fields a fit may change: names, search coordinates, bounds, and how a candidate becomes a rig.

A field is a dotted :class:`~pneuservo.plant.rig_params.RigParams` name as ``pneuservo rig
show`` prints it (``valve_base.sonic_conductance``). The optimiser works in scaled
coordinates φ, one per field, 0 at the starting rig:

* quantities that scale (conductance, volumes, mass, …) in log space, value = start·e^φ,
  so a step means the same relative change at any magnitude;
* quantities that may be zero (overlaps, leakage, friction, loads) linearly, value =
  start + scale·φ, with a scale typical of the quantity.

Bounds are the field's allowed range (its :func:`~pneuservo.params.spec`); the
multi-start box (:attr:`FitField.box`) is a narrower region around the start where first
guesses are drawn. A candidate becomes a rig through :func:`apply_values`, which validates
it like any rig (so the packed parameters and everything derived from them come from
:meth:`RigParams.pack`, the one definition).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..params import ParameterError, check_count
from ..plant.rig_params import RigParams, with_field_values

__all__ = ["FitField", "DEFAULT_FIELDS", "EXTENDED_FIELDS", "DELAY_FIELD", "FITTABLE_SECTIONS", "NOT_FITTABLE",
           "FieldChoice", "fittable_names", "rig_field_names", "rig_file_keys", "fit_fields", "make_fields",
           "apply_values", "with_transport_delay", "DEAD_VOLUME_FIELDS"]

#: the fields fitted unless told otherwise: each valve's flow capacity, overlaps and
#: leakage; Coulomb and viscous friction; the dead volumes; the moving mass
DEFAULT_FIELDS = (
    "valve_base.sonic_conductance", "valve_base.overlap_negative", "valve_base.overlap_positive",
    "valve_base.leakage_fraction",
    "valve_rod.sonic_conductance", "valve_rod.overlap_negative", "valve_rod.overlap_positive",
    "valve_rod.leakage_fraction",
    "mechanics.coulomb_friction", "mechanics.viscous_friction",
    "cylinder.dead_volume_base", "cylinder.dead_volume_rod",
    "mechanics.moving_mass",
)

#: what the extended model structure frees besides the requested fields: each valve's flow-law
#: shape (ISO 6358 critical ratio b and subsonic index m, docs/plant.md), which the basic
#: structure keeps at its start, and its spool bandwidth (the lag of a slow spool); the
#: transport delay of the lines (:data:`DELAY_FIELD`) it searches on a grid besides
EXTENDED_FIELDS = (
    "valve_base.critical_ratio", "valve_base.subsonic_index", "valve_base.natural_frequency",
    "valve_rod.critical_ratio", "valve_rod.subsonic_index", "valve_rod.natural_frequency",
)

#: the field the extended structure's transport-delay search writes: the lines' length
#: (delay = length / speed_of_sound, whole control periods; docs/identify.md)
DELAY_FIELD = "lines.length"

#: the dead volumes: when a fit frees neither, the lines the delay search writes carry their own
#: volume (:func:`with_transport_delay`)
DEAD_VOLUME_FIELDS = ("cylinder.dead_volume_base", "cylinder.dead_volume_rod")

#: sections of RigParams whose numeric fields may be fitted
FITTABLE_SECTIONS = ("cylinder", "valve_base", "valve_rod", "gas", "mechanics", "supply")

#: numeric fields that are not fitted, and why (numerical choices, or set by each log)
NOT_FITTABLE = {
    "mechanics.blocked_position": "set from each blocked-rod log's measured position",
    "mechanics.friction_smoothing_velocity": "a numerical regularisation (docs/plant.md)",
    "mechanics.end_stop_stiffness": "a numerical penalty contact (docs/plant.md)",
    "mechanics.end_stop_damping": "a numerical penalty contact (docs/plant.md)",
    "valve_base.laminar_ratio": "a numerical choice for RK4 stability (docs/plant.md)",
    "valve_rod.laminar_ratio": "a numerical choice for RK4 stability (docs/plant.md)",
    "supply.ripple_amplitude": "the replay uses the logged or constant supply",
    "supply.ripple_frequency": "the replay uses the logged or constant supply",
    DELAY_FIELD: "the transport delay is searched on a grid of whole control periods by the extended structure "
                 "(--structure extended); the lines' volume is part of the dead volumes",
}

# linear fields: (scale of one φ unit, multi-start half-width in scales); by field, then by unit
_LINEAR_BY_FIELD = {
    "overlap_negative": (0.1, 3.0), "overlap_positive": (0.1, 3.0),
    "leakage_fraction": (0.005, 4.0),
    "coulomb_friction": (0.5, 4.0),
    "viscous_friction": (5.0, 4.0),
    "opening_shape": (0.1, 5.0),
}
_LINEAR_BY_UNIT = {"V": 0.1, "N": 1.0, "N·s/m": 5.0, "kg": 0.05, "N/m": 100.0, "m": 0.005, "Pa": 1.0e4, "-": 0.01,
                   "m/s": 0.01, "m/s²": 1.0, "K": 10.0}
# log fields: multi-start half-width, as a factor either side of the start
_LOG_BOX_FACTOR = {"sonic_conductance": 2.5, "dead_volume_base": 3.0, "dead_volume_rod": 3.0, "moving_mass": 3.0}
_LOG_BOX_DEFAULT = 2.0
# a log-space field may fall to this fraction of its start value (its range starts at 0, open)
_LOG_FLOOR = 1.0e-3


@dataclass(frozen=True)
class FitField:
    """One fitted field and its search coordinate.

    Attributes
    ----------
    name : str
        Dotted field name (``section.field``).
    unit : str
        The field's unit.
    start : float
        Its value in the starting rig.
    log : bool
        Searched in log space (value = start·e^φ); else linearly (value = start + scale·φ).
    scale : float
        Field units per φ unit of a linear field (unused in log space).
    bounds : (float, float)
        φ bounds: the field's allowed range.
    box : (float, float)
        φ region where multi-start first guesses are drawn.
    allowed : (float, float)
        The field's allowed range in its unit (its :func:`~pneuservo.params.spec` lo, hi).
    """

    name: str
    unit: str
    start: float
    log: bool
    scale: float
    bounds: tuple[float, float]
    box: tuple[float, float]
    allowed: tuple[float, float] = (-math.inf, math.inf)

    def value(self, phi: float) -> float:
        """Field value (field units) at coordinate ``phi``."""
        return self.start * math.exp(phi) if self.log else self.start + self.scale * phi

    def phi(self, value: float) -> float:
        """Coordinate of a field value."""
        return math.log(value / self.start) if self.log else (value - self.start) / self.scale

    def dvalue_dphi(self, phi: float) -> float:
        """d value / d φ at ``phi`` (field units per φ unit), for the confidence intervals."""
        return self.value(phi) if self.log else self.scale

    @property
    def section(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def key(self) -> str:
        return self.name.split(".", 1)[1]


def _numeric_rows(rig: RigParams) -> dict[str, tuple[float, str, dict]]:
    """Every float field of the fittable sections: name → (value, unit, spec metadata)."""
    rows = {}
    for section in FITTABLE_SECTIONS:
        part = getattr(rig, section)
        for f in dataclasses.fields(part):
            value = getattr(part, f.name)
            if "unit" in f.metadata and isinstance(value, float):
                rows[f"{section}.{f.name}"] = (value, f.metadata["unit"], dict(f.metadata))
    return rows


def fittable_names(rig: RigParams | None = None) -> list[str]:
    """Names of the fields :func:`make_fields` accepts."""
    rig = RigParams() if rig is None else rig
    return [name for name in _numeric_rows(rig) if name not in NOT_FITTABLE]


def rig_field_names() -> list[str]:
    """Every rig field as ``pneuservo rig show`` names it (``section.field``, or a top-level key)."""
    from ..params import describe

    return [row[0] for row in describe(RigParams())]


def rig_file_keys(data: dict, prefix: str = "") -> set[str]:
    """The dotted keys a rig TOML file sets (its tables flattened): ``{"mechanics.moving_mass", …}``.

    ``data`` is the file as :func:`pneuservo.params.load_toml` reads it.
    """
    keys: set[str] = set()
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            keys |= rig_file_keys(value, f"{name}.")
        else:
            keys.add(name)
    return keys


@dataclass(frozen=True)
class FieldChoice:
    """Which fields a fit changes, which it holds and why (:func:`fit_fields`).

    Attributes
    ----------
    fit : tuple of str
        The fields fitted (in the basic model structure).
    held : dict
        Field → why it is held at its start value (``"given in --start"``, ``"--fix"``,
        ``"not named in --fit"``): the default and extended-structure fields not fitted, and
        every field named by ``--fix``.
    extension : tuple of str
        The :data:`EXTENDED_FIELDS` the extended structure may free (not fitted already, not held).
        (Its transport-delay search runs unless ``held`` has :data:`DELAY_FIELD`: set by the
        ``--start`` file or ``--fix``.)
    """

    fit: tuple[str, ...]
    held: dict[str, str]
    extension: tuple[str, ...]


def _not_held(names: Sequence[str], fix: Sequence[str], start_keys: set[str], held: dict[str, str]) -> list[str]:
    """Of ``names``, those to fit: neither in ``fix`` nor set by the start file (``start_keys``); each one held
    goes into ``held`` with the reason (``"--fix"``, ``"given in --start"``)."""
    free = []
    for name in names:
        if name in fix:
            held[name] = "--fix"
        elif name in start_keys:
            held[name] = "given in --start"
        else:
            free.append(name)
    return free


def fit_fields(start_keys: set[str] | list[str] | tuple[str, ...] = (), fit: list[str] | tuple[str, ...] | None = None,
               fix: list[str] | tuple[str, ...] | None = None) -> FieldChoice:
    """The fields to fit from what the user said: the keys of the ``--start`` file, ``--fit`` and ``--fix``.

    * without ``fit``: :data:`DEFAULT_FIELDS` less those the start file sets (the user knows
      them) and those in ``fix``; a start file that sets every default field is a complete
      rig file (a saved or fitted rig): it is only where the fit starts and holds nothing;
    * with ``fit``: exactly those (explicit beats implicit: a field the start file sets is
      fitted when named here);
    * the extended structure (:data:`EXTENDED_FIELDS`) never frees a field that is in
      ``fix`` or set by the start file unless ``fit`` names it.

    Parameters
    ----------
    start_keys : collection of str
        Dotted keys the start rig file sets (:func:`rig_file_keys`); empty without a file.
    fit, fix : sequence of str, optional
        Field names (``section.field``) of ``--fit`` and ``--fix``.

    Raises
    ------
    ParameterError
        A ``fix`` name that is not a rig field, a field both in ``fit`` and ``fix``, or nothing
        left to fit. (``fit`` names are checked by :func:`make_fields`.)
    """
    start_keys = set(start_keys)
    if start_keys.issuperset(DEFAULT_FIELDS):
        # a file that sets every default field is a complete rig (one `rig show`, `identify` or
        # `save_rig` wrote): where the fit starts, not what the user measured; --fix holds fields
        start_keys = set()
    fix = list(dict.fromkeys(fix or ()))
    known = rig_field_names()
    for name in fix:
        if name not in known:
            raise ParameterError(f"--fix {name}: not a rig field; the fields a fit may change: "
                                 f"{', '.join(fittable_names())}")
    both = [name for name in fix if name in (fit or ())]
    if both:
        raise ParameterError(f"--fix {both[0]}: also named by --fit; a field is either fitted or held")
    held: dict[str, str] = {}
    if fit:
        names = tuple(dict.fromkeys(fit))
        for name in DEFAULT_FIELDS:
            if name not in names:
                held[name] = "--fix" if name in fix else "not named in --fit"
    else:
        names = tuple(_not_held(DEFAULT_FIELDS, fix, start_keys, held))
        if not names:
            raise ParameterError("nothing left to fit: the --start file and --fix together hold every "
                                 "default field (" + ", ".join(DEFAULT_FIELDS) + "); name the fields to fit with "
                                 "--fit FIELD")
    extension = _not_held([name for name in EXTENDED_FIELDS if name not in names], fix, start_keys, held)
    if DELAY_FIELD in start_keys and DELAY_FIELD not in fix:
        held[DELAY_FIELD] = "given in --start"  # the lines are known: no transport-delay search
    for name in fix:
        held.setdefault(name, "--fix")
    return FieldChoice(names, held, tuple(extension))


def make_fields(names: tuple[str, ...] | list[str], start: RigParams) -> list[FitField]:
    """The :class:`FitField` of each name, searched from ``start``.

    Raises
    ------
    ParameterError
        An unknown, repeated or not-fittable name (the message lists the allowed ones).
    """
    rows = _numeric_rows(start)
    if not names:
        raise ParameterError("--fit: name at least one rig field to fit")
    out = []
    seen = set()
    for name in names:
        if name in NOT_FITTABLE:
            raise ParameterError(f"--fit {name}: not fitted ({NOT_FITTABLE[name]})")
        if name not in rows:
            allowed = ", ".join(fittable_names(start))
            raise ParameterError(f"--fit {name}: not a numeric rig field; allowed: {allowed}")
        if name in seen:
            raise ParameterError(f"--fit {name}: named twice")
        seen.add(name)
        value, unit, meta = rows[name]
        out.append(_field(name, value, unit, meta))
    return out


def _field(name: str, start: float, unit: str, meta: dict) -> FitField:
    key = name.split(".", 1)[1]
    lo, hi = float(meta["lo"]), float(meta["hi"])
    # open ends of a range are kept off by a relative hair (the dataclass rejects the end itself)
    lo_eff = lo + (abs(lo) * 1e-9 + 1e-300 if meta["lo_open"] else 0.0)
    hi_eff = hi - (abs(hi) * 1e-9 if meta["hi_open"] else 0.0)
    use_log = key not in _LINEAR_BY_FIELD and start > 0.0 and lo >= 0.0
    if use_log:
        floor = max(lo_eff, start * _LOG_FLOOR)
        top = min(hi_eff, start / _LOG_FLOOR)
        bounds = (math.log(floor / start), math.log(top / start))
        half = math.log(_LOG_BOX_FACTOR.get(key, _LOG_BOX_DEFAULT))
        box = (max(-half, bounds[0]), min(half, bounds[1]))
        return FitField(name, unit, start, True, 1.0, bounds, box, (lo, hi))
    scale, width = _LINEAR_BY_FIELD.get(key, (_LINEAR_BY_UNIT.get(unit, 1.0), 3.0))
    scale = max(scale, 0.2 * abs(start))
    lo_phi = (lo_eff - start) / scale if math.isfinite(lo_eff) else -1e6
    hi_phi = (hi_eff - start) / scale if math.isfinite(hi_eff) else 1e6
    bounds = (lo_phi, hi_phi)
    box = (max(-width, lo_phi), min(width, hi_phi))
    return FitField(name, unit, start, False, scale, bounds, box, (lo, hi))


def apply_values(rig: RigParams, fields: list[FitField], values: np.ndarray | list[float]) -> RigParams:
    """``rig`` with each field set to its value (validated like any rig).

    Coulomb friction carries the static friction with it when the two are equal in
    ``rig`` and static friction is not fitted itself (no Stribeck peak: the rig stays a
    rig the vectorised block can run, ``plant/block.py``).

    Raises
    ------
    ParameterError
        The values make an invalid rig (e.g. a rod as wide as the bore).
    """
    return with_field_values(rig, {f.name: float(v) for f, v in zip(fields, values)})


def with_transport_delay(rig: RigParams, periods: int, add_volume: bool = False) -> RigParams:
    """``rig`` with lines whose transport delay is ``periods`` whole control periods.

    The lines' length is ``periods · control_period · speed_of_sound`` (the rig's speed of
    sound, 343 m/s by default). Their volume:

    * ``add_volume=False`` (a fit of the dead volumes, which has found the lines' volume in
      them: a lumped line and a dead volume are the same to the plant, docs/plant.md): none of
      their own, ``inner_diameter = 0``; any volume ``rig``'s lines had is moved into the dead
      volumes, so each chamber's volume (:attr:`RigParams.dead_volumes`) is unchanged;
    * ``add_volume=True`` (the dead volumes are known, the cylinder's own): lines of ``rig``'s
      inner diameter (4 mm by default), their volume π d² L / 4 added to each chamber.

    Raises
    ------
    ParameterError
        ``periods`` not a whole number in 0 … :data:`~pneuservo.plant.lines.MAX_LINE_DELAY_PERIODS`.
    """
    from ..plant.lines import MAX_LINE_DELAY_PERIODS

    periods = check_count("transport delay", periods, 0, MAX_LINE_DELAY_PERIODS, "control periods")
    length = periods * rig.control_period * rig.lines.speed_of_sound
    if add_volume:
        return dataclasses.replace(rig, lines=dataclasses.replace(rig.lines, length=length))
    total_base, total_rod = rig.dead_volumes
    cylinder = dataclasses.replace(rig.cylinder, dead_volume_base=total_base, dead_volume_rod=total_rod)
    return dataclasses.replace(rig, cylinder=cylinder,
                               lines=dataclasses.replace(rig.lines, length=length, inner_diameter=0.0))
