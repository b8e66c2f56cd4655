"""A run's record table as a :class:`~pneuservo.sim.result.SimResult`: names, units, derived signals, metadata.

The compiled loops record the plant's and the controller's columns
(:data:`~pneuservo.sim.closed_loop.PLANT_COLUMNS`, the controller's ``record``);
:func:`result_from_parts` names and units them and adds the references, the chamber
forces ``f = p·A`` and the net force (Eq. 1, :func:`pneuservo.plant.cylinder.net_force`),
each computed when first read (:class:`~pneuservo.sim.result.LazySignals`), and the run's
metadata (scenario, rig, controller, version) when first read.
"""

from __future__ import annotations

import copy
import functools
import json
from typing import Any, Callable

import numpy as np

from .. import __version__
from ..layouts import Ref
from ..params import to_dict
from ..plant.cylinder import atmospheric_force, net_force
from ..plant.rig_params import RigParams
from .caches import CACHES
from .closed_loop import N_COL, PLANT_COLUMNS
from .result import LazySignals, SimResult
from .scenario import Mode, Scenario

__all__ = ["result_from_parts"]


def _rig_dict(rig: RigParams) -> dict:
    """``to_dict(rig)`` for result metadata: memoised per rig (as JSON), a fresh copy each time."""
    return json.loads(_rig_json(rig))


def _rig_json(rig: RigParams) -> str:
    return CACHES.record_json.cached(rig, lambda: json.dumps(to_dict(rig)))


def result_from_parts(sc: Scenario, rig: RigParams, t: np.ndarray, ref: np.ndarray, record: tuple, description: dict,
                      rec: np.ndarray) -> SimResult:
    """:func:`result_from_record` from the parts of a setup it reads: scenario, rig, sample
    times (s), reference table, the controller's recorded ``(name, unit, index)`` and its
    description. The result has its own copy of ``t`` (a batch's runs share theirs)."""
    t = t.copy()
    a1, a2 = rig.cylinder.area_base, rig.cylinder.area_rod
    signals = LazySignals(rec.shape[0], {})
    units: dict[str, str] = {}

    def add(name: str, unit: str, make: Callable[..., np.ndarray], *args: Any) -> None:
        signals.add(name, functools.partial(make, *args))
        units[name] = unit

    for j, (name, unit) in enumerate(PLANT_COLUMNS):
        add(name, unit, _column, rec, j)
    for j, (name, unit, _) in enumerate(record):
        add(name, unit, _column, rec, N_COL + j)
    if sc.mode is Mode.POSITION:
        for name, col, unit in (("x_d", Ref.X_D, "m"), ("v_d", Ref.V_D, "m/s"), ("a_d", Ref.A_D, "m/s²")):
            add(name, unit, _column_copy, ref, col)
        add("e_x", "m", _difference, signals, "x", "x_d")
    elif sc.mode is Mode.FORCE_CHAMBER and "f1_d" not in signals:
        add("f1_d", "N", _column_copy, ref, Ref.F1_D)
        add("f2_d", "N", _column_copy, ref, Ref.F2_D)
    elif sc.mode is Mode.FORCE_NET:
        add("FN_ref", "N", _column_copy, ref, Ref.FN_D)
    add("f1", "N", _scaled, signals, "p1", a1)
    add("f2", "N", _scaled, signals, "p2", a2)
    add("F", "N", _net, signals, atmospheric_force(a1, a2, rig.supply.atmospheric_pressure))
    if "f1_d" in signals:
        add("f1_err", "N", _difference, signals, "f1", "f1_d")
        add("f2_err", "N", _difference, signals, "f2", "f2_d")
    return SimResult.lazy(t, signals, units, functools.partial(_result_metadata, sc, rig, description))


# the signals of result_from_record, each what the table held or one array operation on them
def _column(rec: np.ndarray, j: int) -> np.ndarray:
    return rec[:, j]


def _column_copy(table: np.ndarray, j: int) -> np.ndarray:
    return table[:, j].copy()


def _difference(signals: Any, a: str, b: str) -> np.ndarray:
    return signals[a] - signals[b]


def _scaled(signals: Any, name: str, factor: float) -> np.ndarray:
    return signals[name] * factor


def _net(signals: Any, f_atm: float) -> np.ndarray:
    return net_force(signals["f1"], signals["f2"], f_atm)


def _result_metadata(sc: Scenario, rig: RigParams, description: dict) -> dict:
    from .scenario import scenario_to_dict

    return {
        "pneuservo_version": __version__,
        "scenario": scenario_to_dict(sc),
        "rig": _rig_dict(rig),
        "controller": copy.deepcopy(description),
        "mode": sc.mode.value,
        "title": f"{sc.name} — {sc.controller.value}" + (f" (paper {sc.paper_figure})" if sc.paper_figure else ""),
    }
