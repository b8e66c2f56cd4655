"""Rig samplers, seeded: the robustness study's uniform ranges, and the rigs a fit leaves plausible.

* :func:`sample_rigs` draws rigs uniformly from :class:`RobustnessRanges` (the robustness study,
  :mod:`pneuservo.experiments.robustness`); :meth:`RobustnessRanges.around` moves the default
  ranges to another rig (same spread of overlaps and leakage, supply and payload as shares of the
  rig's own, friction and load with its force scale).
* :func:`rigs_around` is robust tuning's set for a rig without a fit (docs/tuning.md): the rig
  itself first, then rigs drawn from those ranges with each spool overlap perturbed about its own
  value (a rig's asymmetric overlaps stay asymmetric).
* :func:`plausible_rigs` is the set for a rig fitted by ``pneuservo identify``: the fitted rig
  first, then rigs drawn from the fit's (inflated) covariance, the ``plausible`` table of the
  fit's ``<rig>.report.json`` (:func:`check_plausible` describes it).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import ParameterError, check_count, check_number

__all__ = ["RobustnessRanges", "sample_rigs", "rig_from_sample", "SAMPLE_KEYS", "rigs_around", "plausible_rigs",
           "check_plausible", "OVERLAP_KEYS", "MAX_REDRAWS"]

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
        Each of the four spool overlaps, V (default rig 0.295–0.452 V, from which the
        calibration learns paper Eq. 32's 0.35–0.55 V; the range adds valve-to-valve spread
        and wear).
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
            if not (isinstance(value, (tuple, list)) and len(value) == 2):
                raise ParameterError(f"RobustnessRanges.{name} = {value!r}: expected (low, high), two finite numbers")
            lo, hi = (check_number(f"RobustnessRanges.{name}[{k}]", v, lo_lim, hi_lim) for k, v in enumerate(value))
            if lo > hi:
                raise ParameterError(f"RobustnessRanges.{name} = {value!r}: low must not exceed high")

    @classmethod
    def around(cls, rig: Any) -> "RobustnessRanges":
        """The default ranges moved from the paper's rig to ``rig``.

        Overlaps keep their spread about the rig's mean overlap (−0.130/+0.320 V), leakage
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
    n = check_count("sample_rigs: n", n, 1, math.inf)
    seed = check_count("sample_rigs: seed", seed, 0, math.inf)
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


#: the four spool overlaps of a sample and where each sits in a rig: (sample key, valve section, field)
OVERLAP_KEYS: tuple[tuple[str, str, str], ...] = (
    ("overlap_neg_1", "valve_base", "overlap_negative"), ("overlap_pos_1", "valve_base", "overlap_positive"),
    ("overlap_neg_2", "valve_rod", "overlap_negative"), ("overlap_pos_2", "valve_rod", "overlap_positive"),
)

#: draws tried per plausible rig before a covariance that keeps making invalid rigs is refused
MAX_REDRAWS = 50


def _mean_overlap(rig: Any) -> float:
    return 0.25 * sum(getattr(getattr(rig, sec), name) for _, sec, name in OVERLAP_KEYS)


def rigs_around(rig: Any, n: int, seed: int = 0) -> tuple:
    """``n`` rigs for robust tuning without a fit: ``rig`` itself first, then ``n − 1`` drawn around it.

    The draws are :func:`sample_rigs` from :meth:`RobustnessRanges.around` (leakage, supply,
    payload, friction and load), except the four spool overlaps: each is perturbed about the rig's
    own value by the ranges' spread (−0.130 … +0.320 V on the paper's rig), clipped at 0 V below and
    4.5 V above, so a rig whose valves have unequal overlaps keeps them unequal. Same seed, same
    rigs; the first rigs do not depend on ``n``.

    Parameters
    ----------
    rig : RigParams
        The rig (kept as rig 0).
    n : int
        How many rigs in all, ≥ 1 (1: the rig alone).
    seed : int
        Seed of the draws, ≥ 0.
    """
    n = check_count("rigs_around: n", n, 1, math.inf)  # the rig itself counts
    if n == 1:
        return (rig,)
    mean = _mean_overlap(rig)
    out = [rig]
    for s in sample_rigs(int(n) - 1, seed, RobustnessRanges.around(rig)):
        s = dict(s)
        for key, sec, name in OVERLAP_KEYS:
            # the sample's offset from the rig's mean overlap, applied to this overlap's own value
            s[key] = float(min(max(getattr(getattr(rig, sec), name) + s[key] - mean, 0.0), 4.5))
        out.append(rig_from_sample(s, base=rig))
    return tuple(out)


def _field_meta(rig: Any, dotted: str) -> tuple[str, str, dict]:
    """(section, field, spec metadata) of a dotted RigParams field name; ParameterError if it is none."""
    parts = dotted.split(".") if isinstance(dotted, str) else []
    sections = {f.name for f in dataclasses.fields(rig)}
    if len(parts) != 2 or parts[0] not in sections:
        raise ParameterError(f"plausible.fields: {dotted!r} is not a rig field (section.field, as `pneuservo rig show` "
                             "prints them)")
    section = getattr(rig, parts[0])
    metas = {f.name: f.metadata for f in dataclasses.fields(section) if "unit" in f.metadata}
    if parts[1] not in metas or isinstance(getattr(section, parts[1]), (bool, np.bool_)) \
            or not isinstance(getattr(section, parts[1]), (int, float)):
        raise ParameterError(f"plausible.fields: {dotted!r} is not a numeric rig field (section.field, as "
                             "`pneuservo rig show` prints them)")
    return parts[0], parts[1], metas[parts[1]]


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_plausible(plausible: Any, rig: Any) -> tuple[list[dict], np.ndarray]:
    """Check a fit's ``plausible`` table against ``rig``; return its fields and covariance.

    The table (written by ``pneuservo identify`` into ``<rig>.report.json``)::

        {"fields": [{"name": "valve_base.sonic_conductance", "value": 2.6e-8, "log": true,
                     "lo": 0.0, "hi": 1e-5, "determined": true}, ...],
         "covariance": [[...], ...],   # n × n
         "inflation": 3.2, "note": "..."}

    ``name`` a dotted :class:`~pneuservo.plant.rig_params.RigParams` field, ``value`` its fitted
    value (the rig's own, within 1e-6 relative: a report of another fit is refused), ``log`` whether
    its coordinate is ``ln(value)`` (else ``value``), ``lo``/``hi`` its allowed range (null: no bound
    on that side). Other keys of a field (``determined``, ``status``) are information only. The
    covariance is of those coordinates (already inflated by ``inflation``), symmetric, positive
    semi-definite, finite. ``inflation`` and ``note`` are information only.

    Raises
    ------
    ParameterError
        One line naming what is wrong.
    """
    if not isinstance(plausible, dict):
        raise ParameterError(f"plausible: expected a table with 'fields' and 'covariance', got {type(plausible).__name__}")
    fields, cov = plausible.get("fields"), plausible.get("covariance")
    if not isinstance(fields, list) or not fields:
        raise ParameterError("plausible.fields: expected a non-empty list of fields")
    out, seen = [], set()
    for i, f in enumerate(fields):
        if not isinstance(f, dict):
            raise ParameterError(f"plausible.fields[{i}]: expected a table with name, value, log, lo, hi")
        name = f.get("name")
        sec, key, meta = _field_meta(rig, name)
        if name in seen:
            raise ParameterError(f"plausible.fields: {name} is listed twice")
        seen.add(name)
        if not _number(f.get("value")):
            raise ParameterError(f"plausible.fields[{i}] ({name}).value = {f.get('value')!r}: expected a finite number")
        for k in ("lo", "hi"):  # null: unbounded on that side (strict JSON has no infinity)
            if k not in f or not (f[k] is None or _number(f[k])):
                raise ParameterError(f"plausible.fields[{i}] ({name}).{k} = {f.get(k)!r}: expected a finite number, "
                                     "or null for no bound")
        if not isinstance(f.get("log"), bool):
            raise ParameterError(f"plausible.fields[{i}] ({name}).log = {f.get('log')!r}: expected true or false")
        value = float(f["value"])
        lo = -math.inf if f["lo"] is None else float(f["lo"])
        hi = math.inf if f["hi"] is None else float(f["hi"])
        if lo > hi or not lo <= value <= hi:
            raise ParameterError(f"plausible.fields[{i}] ({name}): value {value:g} must lie in lo..hi = "
                                 f"{lo:g}..{hi:g}")
        if f["log"] and value <= 0.0:
            raise ParameterError(f"plausible.fields[{i}] ({name}): a log field needs value > 0, got {value:g}")
        own = float(getattr(getattr(rig, sec), key))
        if not math.isclose(own, value, rel_tol=1e-6, abs_tol=1e-12 * max(abs(own), 1e-300)):
            raise ParameterError(f"plausible.fields[{i}] ({name}) = {value:g} but the rig has {own:g}: the report "
                                 "belongs to another fit of the rig (fit it again, or leave the report out)")
        out.append({"name": name, "section": sec, "key": key, "value": own, "log": f["log"],
                    "lo": max(lo, float(meta["lo"])), "hi": min(hi, float(meta["hi"])),
                    "lo_open": bool(meta["lo_open"]) and max(lo, float(meta["lo"])) == float(meta["lo"]),
                    "hi_open": bool(meta["hi_open"]) and min(hi, float(meta["hi"])) == float(meta["hi"])})
    n = len(out)
    ok = (isinstance(cov, list) and len(cov) == n
          and all(isinstance(r, list) and len(r) == n and all(_number(x) for x in r) for r in cov))
    if not ok:
        raise ParameterError(f"plausible.covariance: expected a {n} x {n} table of finite numbers (one row and column "
                             "per field)")
    c = np.asarray(cov, dtype=float)
    scale = max(float(np.max(np.abs(c))), 1e-300)
    if not np.allclose(c, c.T, rtol=1e-6, atol=1e-9 * scale):
        raise ParameterError("plausible.covariance: must be symmetric")
    unit = c / scale  # entries in [-1, 1]: near-float-max variances cannot overflow the check
    try:
        lowest = float(np.linalg.eigvalsh(0.5 * (unit + unit.T)).min())
    except np.linalg.LinAlgError as exc:
        raise ParameterError(f"plausible.covariance: its eigenvalues cannot be computed ({exc})") from None
    if lowest < -1e-8:
        raise ParameterError("plausible.covariance: must be positive semi-definite (a variance cannot be negative)")
    return out, c


def _inside(value: float, f: dict) -> float:
    """``value`` clipped into the field's range (an open end: the nearest float inside it)."""
    lo, hi = f["lo"], f["hi"]
    v = min(max(value, lo), hi)
    if f["lo_open"] and v <= lo:
        v = float(np.nextafter(lo, math.inf))
    if f["hi_open"] and v >= hi:
        v = float(np.nextafter(hi, -math.inf))
    return float(v)


def _with_values(rig: Any, fields: list[dict], values: np.ndarray) -> Any:
    """``rig`` with each field set (per section); Coulomb friction carries an equal static friction with it."""
    from ..plant.rig_params import with_field_values

    return with_field_values(rig, {f"{f['section']}.{f['key']}": float(v) for f, v in zip(fields, values)})


def plausible_rigs(rig: Any, plausible: dict, n: int, seed: int = 0) -> tuple:
    """``n`` rigs a fit leaves plausible: the fitted ``rig`` first, then ``n − 1`` drawn from the fit.

    The draws come in mirrored pairs (antithetic: rigs 1 and 2 at centre ± δ₁, 3 and 4 at
    centre ± δ₂, …), each δ multivariate normal in the fit's coordinates (``ln(value)`` for a
    log field, ``value`` for a linear one) with the table's covariance
    (:func:`check_plausible`), mapped back to values and each value clipped into its field's
    allowed range (the table's ``lo``..``hi`` within the field's own range; an open end: the nearest
    value inside). Fields not in the table keep the fitted rig's values; static friction follows a
    changed Coulomb friction where the rig has them equal. A draw that still makes an invalid rig
    (a :class:`~pneuservo.params.ParameterError` of the rig's own checks, e.g. dead volumes that
    leave no chamber) is drawn again, up to :data:`MAX_REDRAWS` times per rig. Each rig draws from
    its own stream spawned off ``seed``: same seed, same rigs, and the first rigs do not depend on ``n``.
    Why mirrored: a few rigs from one side of the fit would make a predicted range that only reaches
    one way from the fitted rig's figure (measured on the plants of ``tests/transfer``: with three
    independent draws the fitted rig was the worst of four in three of four scenarios, and the real
    plant 12–17 % worse still).

    Parameters
    ----------
    rig : RigParams
        The fitted rig (rig 0; its values are the table's ``value``).
    plausible : dict
        The ``plausible`` table of the fit's report.
    n : int
        How many rigs in all, ≥ 1 (1: the fitted rig alone).
    seed : int
        Seed of the draws, ≥ 0.

    Raises
    ------
    ParameterError
        A malformed table (one line naming it), or a covariance that keeps making invalid rigs.
    """
    n = check_count("plausible_rigs: n", n, 1, math.inf)  # the fitted rig counts
    seed = check_count("plausible_rigs: seed", seed, 0, math.inf)
    fields, cov = check_plausible(plausible, rig)
    centre = np.array([math.log(f["value"]) if f["log"] else f["value"] for f in fields])
    # a square root of the covariance that tolerates a singular one (a field the data do not move)
    w, v = np.linalg.eigh(0.5 * cov + 0.5 * cov.T)  # halves first: variances near the float maximum do not overflow
    root = v * np.sqrt(np.clip(w, 0.0, None))
    def rig_at(c: np.ndarray) -> Any:
        values = [_inside(math.exp(min(ci, 700.0)) if f["log"] else ci, f) for ci, f in zip(c, fields)]
        return _with_values(rig, fields, np.asarray(values))

    out = [rig]
    for stream in np.random.SeedSequence(int(seed)).spawn(int(n) // 2):
        gen = np.random.default_rng(stream)
        last = ""
        for _ in range(MAX_REDRAWS):
            step = root @ gen.standard_normal(len(fields))
            try:
                pair = [rig_at(centre + step), rig_at(centre - step)]  # both valid, so rig i does not depend on n
                break
            except ParameterError as exc:
                last = str(exc)
        else:
            raise ParameterError(f"plausible rigs: {MAX_REDRAWS} draws in a row made an invalid rig (last: {last}); "
                                 "the report's covariance is too wide for this rig")
        out.extend(pair[: int(n) - len(out)])
    return tuple(out)
