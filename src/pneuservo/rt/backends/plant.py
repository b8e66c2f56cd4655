"""``plant``: the user's own plant, written in Python, behind the runtime (docs/realtime.md, "Your own plant").

``[io.plant] target`` names a callable (``"my_plant.py:make_plant"``, a file relative to the
I/O file's folder, or ``"package.module:make_plant"``); called with ``[io.plant] options``
as keyword arguments it returns an object with the :class:`UserPlant` interface. The
backend is free-running like the ``sim`` backend: the loop does not wait, each
:meth:`~PlantBackend.write` hands the plant the period's valve commands and advances it one
control period, so a run takes as long as the plant's Python takes.

At the start of each run the plant is reset: at rest, with its rod free, or clamped at
mid-stroke (``clamped=True``) for the runs that need a blocked rod: the deadband learning
(``RunContext.learning``), force scenarios and clamped-rod valve programmes (the run's rig
has ``mechanics.blocked``, as the ``sim`` backend's plant is clamped).

Checks: the target imports, is callable and returns an object with ``reset``, ``read`` and
``write``; its optional ``period`` equals the rig's ``control_period``; its first reading
(after the reset) is three finite numbers. These fail before the run, as a
:class:`~pneuservo.params.ParameterError` (one line, exit code 2). During the run an
exception of the plant, or a reading that is not three finite numbers, is a
:class:`~pneuservo.rt.io.BackendError` naming the plant (one line): the safe state, as for
any backend.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import sys
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from ...constants import SAFE_COMMAND
from ...params import ParameterError
from ..config import plant_target_parts
from ..io import PERIOD_TOLERANCE, BackendError, RunContext, SteppedPlantBackend, describe_error

__all__ = ["UserPlant", "PlantBackend", "load_plant_factory", "PERIOD_TOLERANCE"]


@runtime_checkable
class UserPlant(Protocol):
    """The interface of a plant behind the ``plant`` backend (only ``reset``, ``read``, ``write`` are required).

    Attributes
    ----------
    period : float, optional
        Its control period, s; when present it must equal the rig's ``control_period``
        within 1e-12 s.
    """

    def reset(self, clamped: bool) -> None:
        """Start of a run: the plant at rest; ``clamped=True``: its rod clamped at mid-stroke (the deadband
        learning, force scenarios and clamped-rod programmes)."""

    def read(self) -> tuple[float, float, float]:
        """The measurement of the current sample: rod position x (m), chamber pressures p1, p2 (Pa absolute).
        Called once per period, before :meth:`write`."""

    def write(self, u1: float, u2: float) -> None:
        """Apply the valve commands ``u1``, ``u2`` (V, already clipped to 0-10; 5 V centres the spools) for one
        control period and advance the plant by that period."""


def _load_file(path: Path, target: str) -> Any:
    if not path.is_file():
        raise ParameterError(f"io.plant.target = {target!r}: no such file {path}")
    name = f"pneuservo_user_plant_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ParameterError(f"io.plant.target = {target!r}: {path} cannot be imported as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up by name
    folder = str(path.parent)
    sys.path.insert(0, folder)  # the file may import its neighbours, as a script would
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        sys.modules.pop(name, None)
        raise ParameterError(f"io.plant.target = {target!r}: importing {path} raised {describe_error(exc)}") from None
    finally:
        try:
            sys.path.remove(folder)
        except ValueError:  # the module removed it itself
            pass
    return module


def load_plant_factory(target: str) -> Any:
    """The callable ``target`` names (``"FILE.py:callable"`` or ``"package.module:callable"``), imported now.

    Raises
    ------
    ParameterError
        The file or module cannot be imported, has no such name, or the name is not callable.
    """
    where, name, is_file = plant_target_parts(target)
    if is_file:
        module = _load_file(Path(where), target)
    else:
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise ParameterError(f"io.plant.target = {target!r}: cannot import {where} "
                                 f"({describe_error(exc)})") from None
    factory = getattr(module, name, None)
    if factory is None:
        raise ParameterError(f"io.plant.target = {target!r}: {where} has no {name!r}")
    if not callable(factory):
        raise ParameterError(f"io.plant.target = {target!r}: {name!r} is a {type(factory).__name__}, not a callable")
    return factory


class PlantBackend(SteppedPlantBackend):
    """The user's plant of ``[io.plant]`` (see the module docstring)."""

    name = "plant"

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        cfg = config.plant
        self.target = cfg.target
        self.options = dict(cfg.options)
        self.label = f"plant {Path(self.target.rpartition(':')[0]).name}:{self.target.rpartition(':')[2]}"
        factory = load_plant_factory(self.target)
        try:
            plant = factory(**self.options)
        except Exception as exc:
            raise ParameterError(f"io.plant.target = {self.target!r}: calling it with options {self.options!r} "
                                 f"raised {describe_error(exc)}") from None
        missing = [m for m in ("reset", "read", "write") if not callable(getattr(plant, m, None))]
        if missing:
            raise ParameterError(f"io.plant.target = {self.target!r}: it returned a {type(plant).__name__} without "
                                 f"{', '.join(m + '()' for m in missing)}; a plant needs reset(clamped), read() and "
                                 "write(u1, u2) (pneuservo.rt.UserPlant)")
        period = getattr(plant, "period", None)
        if period is not None:
            if isinstance(period, bool) or not isinstance(period, (int, float)) or not math.isfinite(period) \
                    or abs(period - self.rig_period) > PERIOD_TOLERANCE:
                raise ParameterError(f"{self.label}: period = {period!r} s differs from the rig's control_period "
                                     f"{self.rig_period!r} s ([io] rig); the plant must advance one control period "
                                     "per write")
        self.plant = plant
        self._read = plant.read
        self._write = plant.write
        self._first: tuple[float, float, float] | None = None

    def _reading(self, value: Any, when: str) -> tuple[float, float, float]:
        """``value`` as three finite floats, or the reason it is not (raises ValueError)."""
        try:
            x, p1, p2 = value
            x, p1, p2 = float(x), float(p1), float(p2)
        except (TypeError, ValueError):
            raise ValueError(f"read() returned {value!r} {when}: expected (x, p1, p2), three numbers (m, Pa abs, "
                             "Pa abs)") from None
        if not (math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)):
            raise ValueError(f"read() returned a non-finite measurement {when} (x = {x!r} m, p1 = {p1!r} Pa, "
                             f"p2 = {p2!r} Pa)")
        return x, p1, p2

    def open(self) -> None:
        self._held = (SAFE_COMMAND, SAFE_COMMAND)
        self.k = 0
        try:
            self.plant.reset(self.clamped)
        except (Exception, SystemExit) as exc:  # a plant's sys.exit() too: the safe state, one line
            raise BackendError(f"{self.label}: reset(clamped={self.clamped}) raised {describe_error(exc)}") from None
        try:
            value = self._read()
        except (Exception, SystemExit) as exc:  # a plant's sys.exit() too: the safe state, one line
            raise BackendError(f"{self.label}: read() raised {describe_error(exc)} after reset") from None
        try:  # before the run: the user's to fix
            self._first = self._reading(value, "after reset")
        except ValueError as exc:
            raise ParameterError(f"{self.label}: {exc}") from None

    def _advance(self, u1: float, u2: float) -> None:
        try:
            self._write(u1, u2)
        except (Exception, SystemExit) as exc:  # a plant's sys.exit() too: the safe state, one line
            raise BackendError(f"{self.label}: write({u1:.4g}, {u2:.4g}) raised {describe_error(exc)} at sample "
                               f"{self.k}") from None
        self.k += 1
        self._first = None  # the reading open() checked is sample 0's only

    def _measurement(self) -> tuple[float, float, float]:
        if self._first is not None:  # sample 0: the reading open() checked
            first, self._first = self._first, None
            return first
        try:
            value = self._read()
        except (Exception, SystemExit) as exc:  # a plant's sys.exit() too: the safe state, one line
            raise BackendError(f"{self.label}: read() raised {describe_error(exc)} at sample {self.k}") from None
        try:
            return self._reading(value, f"at sample {self.k}")
        except ValueError as exc:
            raise BackendError(f"{self.label}: {exc}") from None

    def _release(self) -> None:
        close = getattr(self.plant, "close", None)
        if callable(close):
            close()

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "target": self.target, "options": self.options, "clamped": self.clamped,
                "plant": f"{type(self.plant).__module__}.{type(self.plant).__qualname__} (the user's, in process)"}
