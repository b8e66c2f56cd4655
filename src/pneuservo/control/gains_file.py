"""Tuned gains as a file: what ``pneuservo tune`` writes and ``--gains FILE`` reads.

:func:`load_gains`, :func:`save_gains` and :class:`GainsFile` are exported by
:mod:`pneuservo.control`; ``pneuservo.sim.own_loop.controller_from_files`` builds a run's
controller from a gains file (with the rig and the calibration) for one's own loop.

Layout (TOML)::

    schema = "pneuservo.gains"
    schema_version = 1
    controller = "apc"            # apc | pid | pid_deadband | smc
    note = "tuned by pneuservo tune, study 'my-rig', trial 143"
    [gains]                       # ApcGains fields (the paper's controller)
    k = 4.1
    [settings]                    # chosen ApcSettings fields
    theta_leakage = 0.3
    [baseline]                    # the baseline's gains (pid, pid_deadband, smc)

Every table is checked against its dataclass when the file is read (names, types, ranges),
so a bad file fails before any run, with a message naming the field.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..params import ParameterError, from_dict, load_toml, to_dict

__all__ = ["GainsFile", "load_gains", "save_gains", "GAINS_SCHEMA", "GAINS_CONTROLLERS"]

GAINS_SCHEMA = "pneuservo.gains"
GAINS_CONTROLLERS = ("apc", "pid", "pid_deadband", "smc")


@dataclass(frozen=True)
class GainsFile:
    """Gains (and chosen settings) of one controller, as a scenario's overrides."""

    controller: str
    gains: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    baseline: dict = field(default_factory=dict)
    note: str = ""
    schema: str = GAINS_SCHEMA
    schema_version: int = 1

    def __post_init__(self) -> None:
        from . import ApcGains, ApcSettings
        from .baselines import BASELINE_GAINS

        if self.schema != GAINS_SCHEMA:
            raise ParameterError(f"gains.schema = {self.schema!r}: expected {GAINS_SCHEMA!r} (a file of pneuservo tune)")
        if isinstance(self.schema_version, bool) or self.schema_version != 1:
            raise ParameterError(f"gains.schema_version = {self.schema_version!r}: this pneuservo reads version 1")
        if self.controller not in GAINS_CONTROLLERS:
            raise ParameterError(f"gains.controller = {self.controller!r}: allowed values are "
                                 f"{', '.join(GAINS_CONTROLLERS)}")
        if self.controller == "apc":
            if self.baseline:
                raise ParameterError("gains.baseline: a file for the paper's controller (controller = 'apc') has "
                                     "[gains] and [settings], not [baseline]")
            from_dict(ApcGains, dict(self.gains), path="gains.gains")  # names, types and ranges
            from_dict(ApcSettings, dict(self.settings), path="gains.settings")
        else:
            if self.gains or self.settings:
                raise ParameterError(f"gains: a file for {self.controller!r} has a [baseline] table, not [gains] or "
                                     "[settings]")
            from_dict(BASELINE_GAINS[self.controller], dict(self.baseline), path="gains.baseline")

    def overrides(self) -> dict[str, Any]:
        """The scenario tables these gains override: ``{"apc": {...}}`` or ``{"baseline": {...}}``."""
        if self.controller == "apc":
            apc = {k: dict(v) for k, v in (("gains", self.gains), ("settings", self.settings)) if v}
            return {"apc": apc}
        return {"baseline": dict(self.baseline)}

    def to_toml(self) -> str:
        import tomli_w

        doc = {"schema": self.schema, "schema_version": self.schema_version, "controller": self.controller,
               "note": self.note}
        for name in ("gains", "settings", "baseline"):
            if getattr(self, name):
                doc[name] = dict(getattr(self, name))
        return tomli_w.dumps(doc)

    @classmethod
    def from_gains(cls, controller: str, gains: Any = None, settings: dict | None = None, note: str = "") -> "GainsFile":
        """From a gains dataclass (``ApcGains`` or a baseline's) and chosen settings."""
        table = {} if gains is None else to_dict(gains) if dataclasses.is_dataclass(gains) else dict(gains)
        if controller == "apc":
            return cls("apc", gains=table, settings=dict(settings or {}), note=note)
        return cls(controller, baseline=table, note=note)


def load_gains(path: str | os.PathLike) -> GainsFile:
    """Read and check a gains file (:func:`pneuservo.params.load_toml`); errors name the file and the field."""
    data = load_toml(path, "gains file")
    if "schema" not in data:
        raise ParameterError(f"{path}: missing key 'schema'; not a pneuservo gains file (written by pneuservo tune)")
    try:
        return from_dict(GainsFile, data, path="gains")
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def save_gains(gains: GainsFile, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Atomically write ``gains`` (never replacing a file unless ``overwrite``)."""
    from ..files import write_text

    return write_text(path, gains.to_toml(), overwrite=overwrite)
