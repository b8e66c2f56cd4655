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
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from ..files import write_text
from ..params import ParameterError, to_dict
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

    d_n: float
    d_p: float
    b0: float

    def __post_init__(self) -> None:
        for name in ("d_n", "d_p", "b0"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise CalibrationError(f"ValveDeadband.{name} = {v!r}: expected a finite number of volts")
        if self.d_n <= 0 or self.d_p <= 0:
            raise CalibrationError(f"ValveDeadband: d_n = {self.d_n!r}, d_p = {self.d_p!r} V must be positive")


@dataclass(frozen=True)
class DeadbandCalibration:
    """A learned deadband for both valves with its provenance."""

    rig_id: str
    spline_power: int
    valve1: ValveDeadband
    valve2: ValveDeadband
    created: str = ""
    note: str = ""
    cylinder: dict = field(default_factory=dict)
    gains: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.spline_power not in _db.POWERS:
            raise CalibrationError(f"spline_power = {self.spline_power!r}: must be one of {_db.POWERS}")

    def to_toml(self) -> str:
        """TOML text of this calibration (schema version :data:`SCHEMA_VERSION`)."""
        doc: dict[str, Any] = {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "rig_id": self.rig_id,
            "created": self.created,
            "spline_power": self.spline_power,
            "note": self.note,
            "valve1": {"d_n": float(self.valve1.d_n), "d_p": float(self.valve1.d_p), "b0": float(self.valve1.b0)},
            "valve2": {"d_n": float(self.valve2.d_n), "d_p": float(self.valve2.d_p), "b0": float(self.valve2.b0)},
            "cylinder": self.cylinder,
            "gains": self.gains,
            "settings": self.settings,
        }
        return tomli_w.dumps(doc)

    @classmethod
    def from_toml(cls, text: str, source: str = "<string>") -> "DeadbandCalibration":
        """Parse and check calibration TOML; raise :class:`CalibrationError` naming the problem."""
        try:
            doc = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{source}: not a valid TOML calibration file ({exc})") from None
        if doc.get("schema") != SCHEMA:
            raise CalibrationError(f"{source}: schema = {doc.get('schema')!r}, expected {SCHEMA!r}")
        ver = doc.get("schema_version")
        if ver != SCHEMA_VERSION:
            raise CalibrationError(f"{source}: schema_version = {ver!r}; this pneuservo reads version {SCHEMA_VERSION}")
        for key, typ in (("rig_id", str), ("spline_power", int), ("valve1", dict), ("valve2", dict)):
            if key not in doc:
                raise CalibrationError(f"{source}: missing key {key!r}")
            if not isinstance(doc[key], typ) or isinstance(doc[key], bool):
                raise CalibrationError(f"{source}: {key} = {doc[key]!r}: expected {typ.__name__}")
        valves = []
        for key in ("valve1", "valve2"):
            tab = doc[key]
            extra = sorted(set(tab) - {"d_n", "d_p", "b0"})
            missing = sorted({"d_n", "d_p", "b0"} - set(tab))
            if extra or missing:
                raise CalibrationError(f"{source}: [{key}] needs exactly d_n, d_p, b0 (missing {missing}, unknown {extra})")
            try:
                valves.append(ValveDeadband(**tab))
            except CalibrationError as exc:
                raise CalibrationError(f"{source}: [{key}] {exc}") from None
        try:
            return cls(rig_id=doc["rig_id"], spline_power=doc["spline_power"], valve1=valves[0], valve2=valves[1],
                       created=str(doc.get("created", "")), note=str(doc.get("note", "")),
                       cylinder=dict(doc.get("cylinder", {})), gains=dict(doc.get("gains", {})),
                       settings=dict(doc.get("settings", {})))
        except CalibrationError as exc:
            raise CalibrationError(f"{source}: {exc}") from None


def calibration_from_controller(ctrl, note: str = "") -> DeadbandCalibration:
    """Snapshot the deadband estimates of an :class:`~pneuservo.control.apc.AdaptiveController`."""
    v1 = ValveDeadband(*ctrl.deadband(1))
    v2 = ValveDeadband(*ctrl.deadband(2))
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
            f"calibration rig_id {cal.rig_id!r} does not match this controller's cylinder {rig_id(ctrl.cylinder)!r}"
        )
    # b0 is an offset flow under "constant" and a leak conductance scaling ℓ(p) under "pressure"
    # (docs/controller.md §11): a value learned under one law is wrong under the other. Files written
    # before the option existed record settings without it and were learned with the constant law.
    learned = cal.settings.get("leakage_model", "constant" if cal.settings else None)
    used = ctrl.settings.leakage_model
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
    """Read and check a calibration file (see :meth:`DeadbandCalibration.from_toml`)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise CalibrationError(f"{p}: not a UTF-8 text file") from None
    return DeadbandCalibration.from_toml(text, source=str(p))
