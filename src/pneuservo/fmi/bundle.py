"""What an exported FMU carries in its ``resources/`` folder, and reading it back inside the FMU.

An FMU pneuservo exports holds the files the controller or the rig is built from, exactly as a
run builds them (``sim/own_loop.py``, ``sim/run.py``):

=====================  ==========================================================================
``pneuservo.json``     the manifest: kind (``controller`` or ``rig``), control period (s), the
                       pneuservo version it was exported with, whether a reference table is included
``scenario.toml``      the run's scenario as the simulator has it (already moved to the rig, with
                       the gains file's tables): controller, mode, adaptation flags, seed, loads
``rig.toml``           the rig (absent: the paper's rig)
``calibration.toml``   the learned deadband (controller, paper's controller only; optional)
``reference.npy``      the scenario's reference table, float64 (n, N_REF) in the layout of
                       :class:`~pneuservo.layouts.Ref` (controller exported with a scenario)
=====================  ==========================================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Bundle", "write_bundle", "read_bundle", "MANIFEST", "MANIFEST_SCHEMA"]

MANIFEST = "pneuservo.json"
MANIFEST_SCHEMA = "pneuservo.fmu"


@dataclass
class Bundle:
    """The contents of an FMU's resources, read back.

    Attributes
    ----------
    kind : str
        ``"controller"`` or ``"rig"``.
    period : float
        The rig's control period, s (the FMU's communication step).
    scenario : Scenario
        The run's scenario (on the rig, with the gains applied).
    rig : RigParams or None
        The rig file's parameters (None: the paper's rig).
    calibration : DeadbandCalibration or None
        The learned deadband (controller only).
    reference : ndarray or None
        The scenario's reference table (n, N_REF), or None (the reference comes from the inputs).
    version : str
        The pneuservo version that exported the FMU.
    """

    kind: str
    period: float
    scenario: Any
    rig: Any
    calibration: Any
    reference: np.ndarray | None
    version: str


def write_bundle(folder: Path, kind: str, scenario: Any, rig: Any = None, calibration: Any = None,
                 reference: np.ndarray | None = None) -> list[Path]:
    """Write the resource files of an FMU into ``folder``; returns the files written."""
    import tomli_w

    from .. import __version__
    from ..control.calibration import save_calibration
    from ..plant.rig_params import save_rig
    from ..sim.run import build_rig
    from ..sim.scenario import scenario_to_dict

    folder.mkdir(parents=True, exist_ok=True)
    files = [folder / MANIFEST, folder / "scenario.toml"]
    manifest = {"schema": MANIFEST_SCHEMA, "schema_version": 1, "kind": kind, "pneuservo": __version__,
                "period": build_rig(scenario, rig).control_period, "reference": reference is not None,
                "rig": rig is not None, "calibration": calibration is not None}
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2), encoding="utf-8")
    (folder / "scenario.toml").write_text(tomli_w.dumps(scenario_to_dict(scenario)), encoding="utf-8")
    if rig is not None:
        files.append(save_rig(rig, folder / "rig.toml"))
    if calibration is not None:
        files.append(save_calibration(calibration, folder / "calibration.toml"))
    if reference is not None:
        np.save(folder / "reference.npy", np.ascontiguousarray(reference, dtype=np.float64))
        files.append(folder / "reference.npy")
    return files


def read_bundle(resources: str | Path, kind: str) -> Bundle:
    """The bundle in an FMU's ``resources`` folder (inside the FMU, at instantiation).

    Raises
    ------
    ValueError
        The folder holds no pneuservo manifest, or one of another kind or schema.
    """
    from .. import __version__
    from ..control.calibration import load_calibration
    from ..params import load_toml
    from ..plant.rig_params import load_rig
    from ..sim.scenario import scenario_from_dict

    folder = Path(resources)
    path = folder / MANIFEST
    if not path.is_file():
        raise ValueError(f"{folder}: no {MANIFEST}; not an FMU exported by pneuservo")
    manifest = json.loads(path.read_text(encoding="utf-8"))
    if manifest.get("schema") != MANIFEST_SCHEMA or manifest.get("schema_version") != 1:
        raise ValueError(f"{path}: schema {manifest.get('schema')!r} version {manifest.get('schema_version')!r}; "
                         f"this pneuservo {__version__} reads {MANIFEST_SCHEMA!r} version 1")
    if manifest.get("kind") != kind:
        raise ValueError(f"{path}: an FMU of kind {manifest.get('kind')!r}, not {kind!r}")
    scenario = scenario_from_dict(load_toml(folder / "scenario.toml", "scenario file"))
    rig = load_rig(folder / "rig.toml") if manifest.get("rig") else None
    cal = load_calibration(folder / "calibration.toml") if manifest.get("calibration") else None
    ref = np.load(folder / "reference.npy") if manifest.get("reference") else None
    return Bundle(kind, float(manifest["period"]), scenario, rig, cal, ref, str(manifest.get("pneuservo", "")))
