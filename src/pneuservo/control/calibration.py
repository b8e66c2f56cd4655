"""Save and load the learned valve deadband (TOML calibration file).

File layout (schema version 1)::

    schema = "pneuservo.deadband-calibration"
    schema_version = 1
    rig_id = "cyl-3f2a…"          # hash of the cylinder geometry the model was learned on
    created = "2025-01-01T12:00:00+00:00"
    spline_power = 5
    note = ""
    [valve1]  d_n = 0.515  d_p = 0.354  b0 = 0.01     # volts
    [valve2]  d_n = 0.389  d_p = 0.549  b0 = -0.02
    [cylinder] …   [gains] …   [settings] …           # what it was learned under

Loading checks the schema, version, types and ranges and raises
:class:`CalibrationError` (a :class:`~pneuservo.params.ParameterError`) naming the
problem; applying it to a controller checks the rig identifier, the leakage model
(``settings.leakage_model``: b0 means a different thing under each) and the spline power.
Saving is atomic and never replaces an existing file unless ``overwrite=True``
(:mod:`pneuservo.files`).

:func:`calibration_problems` says whether a learned calibration converged: a boundary held at
a projection bound, a leakage offset at ±b0_max, or a final force error of limit-cycle size
mean the learning ran away (docs/controller.md §9); ``pneuservo calibrate`` then refuses to
write the file (:data:`EXIT_UNCONVERGED`).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from ..files import write_text
from ..params import ParameterError, from_dict, load_toml, spec, to_dict, validate
from ..plant.cylinder import CylinderParams
from . import deadband as _db

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "CalibrationError",
    "ValveDeadband",
    "DeadbandCalibration",
    "rig_id",
    "calibration_from_controller",
    "apply_calibration",
    "save_calibration",
    "load_calibration",
    "calibration_problems",
    "unconverged_message",
    "rejected_path",
    "BOUND_TOLERANCE",
    "RUNAWAY_FORCE_ERROR_SHARE",
    "EXIT_UNCONVERGED",
]

SCHEMA = "pneuservo.deadband-calibration"
SCHEMA_VERSION = 1


class CalibrationError(ParameterError):
    """A calibration file is corrupt, of another schema/version, or does not fit the controller."""


def rig_id(cylinder: CylinderParams) -> str:
    """Stable identifier of a cylinder geometry: ``"cyl-"`` + 16 hex digits of SHA-256."""
    blob = json.dumps(to_dict(cylinder), sort_keys=True, separators=(",", ":")).encode()
    return "cyl-" + hashlib.sha256(blob).hexdigest()[:16]


@dataclass(frozen=True)
class ValveDeadband:
    """Deadband estimate of one valve, volts: boundaries ``d_n``, ``d_p`` (> 0) and leakage ``b0``."""

    d_n: float = spec(0.45, "V", 0.0, 5.0, "negative boundary magnitude d_n", lo_open=True)
    d_p: float = spec(0.45, "V", 0.0, 5.0, "positive boundary d_p", lo_open=True)
    b0: float = spec(0.0, "V", -5.0, 5.0, "leakage offset b0")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class DeadbandCalibration:
    """A learned deadband for both valves with its provenance (the file's TOML form, schema version 1)."""

    rig_id: str
    spline_power: int
    valve1: ValveDeadband
    valve2: ValveDeadband
    created: str = ""
    note: str = ""
    cylinder: dict = field(default_factory=dict)
    gains: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    schema: str = SCHEMA
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if self.schema != SCHEMA:
            raise CalibrationError(f"schema = {self.schema!r}, expected {SCHEMA!r}")
        if isinstance(self.schema_version, bool) or self.schema_version != SCHEMA_VERSION \
                or not isinstance(self.schema_version, int):
            raise CalibrationError(f"schema_version = {self.schema_version!r}; this pneuservo reads version "
                                   f"{SCHEMA_VERSION}")
        if isinstance(self.spline_power, bool) or self.spline_power not in _db.POWERS:
            raise CalibrationError(f"spline_power = {self.spline_power!r}: must be one of {_db.POWERS}")

    def to_toml(self) -> str:
        """TOML text of this calibration (schema version :data:`SCHEMA_VERSION`)."""
        doc: dict[str, Any] = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION}
        doc.update({k: v for k, v in to_dict(self).items() if k not in doc})
        return tomli_w.dumps(doc)

    @classmethod
    def from_dict(cls, data: Any, source: str = "calibration") -> "DeadbandCalibration":
        """Build and check a calibration from its TOML form; raise :class:`CalibrationError` naming the field."""
        if not isinstance(data, dict):
            raise CalibrationError(f"{source}: expected a table")
        for key in ("schema", "schema_version"):  # the schema first: a file of another kind gets that message
            if key not in data:
                raise CalibrationError(f"{source}: missing key {key!r}; not a pneuservo deadband calibration file")
        for valve in ("valve1", "valve2"):  # a learned value never comes from a default
            table = data.get(valve)
            if isinstance(table, dict):
                missing = [k for k in ("d_n", "d_p", "b0") if k not in table]
                if missing:
                    raise CalibrationError(f"{source}: calibration.{valve}.{missing[0]}: missing; every value of "
                                           "[valve1] and [valve2] is required (d_n, d_p in (0, 5] V, b0 in [-5, 5] V)")
        try:
            return from_dict(cls, data, path="calibration")
        except ParameterError as exc:
            raise CalibrationError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, text: str, source: str = "<string>") -> "DeadbandCalibration":
        """Parse and check calibration TOML text (see :meth:`from_dict`)."""
        try:
            doc = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, RecursionError) as exc:
            raise CalibrationError(f"{source}: not a valid TOML calibration file ({exc})") from None
        return cls.from_dict(doc, source)


def calibration_from_controller(ctrl, note: str = "") -> DeadbandCalibration:
    """Snapshot the deadband estimates of an :class:`~pneuservo.control.apc.AdaptiveController`."""
    v1 = ValveDeadband(*ctrl.deadband(1))
    v2 = ValveDeadband(*ctrl.deadband(2))  # deadband() returns (d_n, d_p, b0), the field order
    return DeadbandCalibration(
        rig_id=rig_id(ctrl.cylinder), spline_power=ctrl.settings.spline_power, valve1=v1, valve2=v2,
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), note=note,
        cylinder=to_dict(ctrl.cylinder), gains=to_dict(ctrl.gains), settings=to_dict(ctrl.settings),
    )


def apply_calibration(ctrl, cal: DeadbandCalibration, check_rig: bool = True) -> None:
    """Write a calibration's deadband into both valves of ``ctrl``.

    Raises
    ------
    CalibrationError
        If the rig identifier, the leakage model (``cal.settings["leakage_model"]``; missing in a
        file from before the option: ``"constant"``; no settings at all: refused) or the spline power
        differ from the controller's, or a value lies outside the controller's projection box.
    """
    if check_rig and cal.rig_id != rig_id(ctrl.cylinder):
        raise CalibrationError(
            f"calibration rig_id {cal.rig_id!r} does not match this controller's cylinder {rig_id(ctrl.cylinder)!r}: "
            "the deadband was learned on another cylinder; learn it on this rig (the deadband learning of paper "
            "§4.1; docs/controller.md §8)"
        )
    # b0 is an offset flow under "constant" and a leak conductance scaling ℓ(p) under "pressure"
    # (docs/controller.md §11): a value learned under one law is wrong under the other. Files written
    # before the option existed record settings without it and were learned with the constant law.
    learned = cal.settings.get("leakage_model", "constant" if cal.settings else None)
    used = ctrl.settings.leakage_model.value
    if learned is None:
        raise CalibrationError(
            "calibration records no settings, so its leakage_model (the meaning of b0) is unknown; "
            f"the controller uses leakage_model = {used!r}"
        )
    if learned != used:
        raise CalibrationError(
            f"calibration was learned with leakage_model = {learned!r} but the controller uses {used!r}: "
            "b0 means a different thing under each law (docs/controller.md §11); re-learn the deadband, "
            f"or build the controller with ApcSettings(leakage_model={learned!r})"
        )
    if cal.spline_power != ctrl.settings.spline_power:
        raise CalibrationError(
            f"calibration spline_power = {cal.spline_power} but the controller uses {ctrl.settings.spline_power}"
        )
    st = ctrl.settings
    for i, v in ((1, cal.valve1), (2, cal.valve2)):  # check both before changing either
        if not (st.d_min <= v.d_n <= st.d_max and st.d_min <= v.d_p <= st.d_max and abs(v.b0) <= st.b0_max):
            raise CalibrationError(
                f"valve{i}: d_n = {v.d_n}, d_p = {v.d_p}, b0 = {v.b0} V outside the controller's projection box "
                f"(d in [{st.d_min}, {st.d_max}] V, |b0| <= {st.b0_max} V)"
            )
    for i, v in ((1, cal.valve1), (2, cal.valve2)):
        ctrl.set_deadband(i, v.d_n, v.d_p, v.b0)


def save_calibration(cal: DeadbandCalibration, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Atomically write ``cal`` as TOML; an existing file is replaced only with ``overwrite=True``."""
    return write_text(path, cal.to_toml(), overwrite=overwrite)


def load_calibration(path: str | os.PathLike) -> DeadbandCalibration:
    """Read and check a calibration file (:func:`pneuservo.params.load_toml`, then :meth:`DeadbandCalibration.from_dict`)."""
    try:
        data = load_toml(path, "calibration file")
    except ParameterError as exc:
        raise CalibrationError(str(exc)) from None
    return DeadbandCalibration.from_dict(data, source=str(path))


#: How close to a projection bound (V) a learned d_n, d_p or |b0| counts as held there. The
#: projection (docs/controller.md §6) stops a runaway estimate exactly at the bound (measured:
#: 2.000 V, b0 = −1.000 V), while a converged boundary still moves by 0.03–0.45 V over the final
#: 1 Hz segment; 10 mV is being held by the projection, not a coincidence.
BOUND_TOLERANCE = 0.01
#: A final-segment RMS force error above this share of the reference amplitude is a limit cycle,
#: not tracking: runaways on the simulated rig measured 1.0–1.5 × the amplitude, converged
#: calibrations at most 0.08 × (the default rig, examples/rigs/*.toml, the plants of
#: tests/transfer; docs/controller.md §9), a factor of about 3 on both sides. A slow runaway
#: (the long-line plant: 0.17 ×) is caught by its boundaries at d_max instead.
RUNAWAY_FORCE_ERROR_SHARE = 0.25
#: Exit code of ``pneuservo calibrate`` whose learning run completed but did not converge: no
#: usable calibration (2 is bad input, 3 a safety stop, 1 a failure).
EXIT_UNCONVERGED = 4

_VALVE_NAMES = {1: "valve1 (base chamber)", 2: "valve2 (rod chamber)"}


def _bounds(cal: DeadbandCalibration, settings: Any) -> tuple[float, float, float]:
    """(d_min, d_max, b0_max) in V: of ``settings`` (an ApcSettings), else those the calibration
    records, else the defaults."""
    from .apc_config import ApcSettings

    if settings is None:
        default = ApcSettings()
        rec = cal.settings or {}
        return (float(rec.get("d_min", default.d_min)), float(rec.get("d_max", default.d_max)),
                float(rec.get("b0_max", default.b0_max)))
    return float(settings.d_min), float(settings.d_max), float(settings.b0_max)


def calibration_problems(cal: DeadbandCalibration, settings: Any = None,
                         final_force_error: tuple[float, float] | None = None,
                         force_amplitude: float | None = None) -> list[str]:
    """What is wrong with a learned calibration: one sentence per problem, empty if none.

    Rules (docs/controller.md §9): a boundary ``d_n`` or ``d_p`` within :data:`BOUND_TOLERANCE`
    of the projection bound ``d_max`` or ``d_min``; ``|b0|`` within it of ``b0_max``; with the
    learning run's figures, a final-segment RMS force error of a chamber above
    :data:`RUNAWAY_FORCE_ERROR_SHARE` × the reference amplitude. Each means the learning ran
    away (a limit-cycling force loop), not that it converged.

    Parameters
    ----------
    cal : DeadbandCalibration
        The learned deadband, V.
    settings : ApcSettings, optional
        The controller settings it was learned under (default: those ``cal`` records).
    final_force_error : (float, float), optional
        RMS force error of chamber 1 (base, valve1) and chamber 2 (rod, valve2) over the
        learning run's final segment, N.
    force_amplitude : float, optional
        Amplitude of the learning run's force reference, N (needed with ``final_force_error``).
    """
    d_min, d_max, b0_max = _bounds(cal, settings)
    problems: list[str] = []
    for i, v in ((1, cal.valve1), (2, cal.valve2)):
        name = _VALVE_NAMES[i]
        for field_name, d in (("d_n", v.d_n), ("d_p", v.d_p)):
            if d >= d_max - BOUND_TOLERANCE:
                problems.append(f"{name} {field_name} = {d:.3f} V at the projection bound d_max = {d_max:g} V")
            elif d <= d_min + BOUND_TOLERANCE:
                problems.append(f"{name} {field_name} = {d:.3f} V at the projection bound d_min = {d_min:g} V")
        if abs(v.b0) >= b0_max - BOUND_TOLERANCE:
            problems.append(f"{name} b0 = {v.b0:+.3f} V at the projection bound ±b0_max = ±{b0_max:g} V")
    if final_force_error is not None and force_amplitude is not None and force_amplitude > 0:
        limit = RUNAWAY_FORCE_ERROR_SHARE * force_amplitude
        for i, e in zip((1, 2), final_force_error):
            if e > limit:  # NaN (no samples) compares False: no judgement without data
                problems.append(f"{_VALVE_NAMES[i]}: RMS force error {e:.1f} N over the final segment, above "
                                f"{RUNAWAY_FORCE_ERROR_SHARE:g} × the {force_amplitude:g} N amplitude (a limit cycle)")
    return problems


def unconverged_message(problems: list[str]) -> str:
    """One line for a user: what did not converge, the likely causes, what to do."""
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return (f"the deadband learning did not converge: {problems[0]}{more}. Likely causes: too much force-loop "
            "gain for the rig (a delay between valve and cylinder such as long lines, a slow spool) or a leaky "
            "valve. Lower the force-loop gain g_f and calibrate again with --gains FILE (e.g. gains.toml of "
            "`pneuservo tune`; docs/tuning.md, the force loop's cliff)")


def rejected_path(path: str | os.PathLike) -> Path:
    """Where the learned values of a calibration that did not converge go, beside ``path``:
    ``deadband.toml`` → ``deadband.rejected.toml``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.rejected{p.suffix or '.toml'}")
