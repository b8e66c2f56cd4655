"""A run, resolved once and frozen: :class:`RunPlan` and the ``prepare*`` constructors.

A plan says everything a run computes from, and nothing about how it is executed: the
scenario as it runs (moved to the rig, the gains file merged, the ``--set`` values
applied), the rig it builds, the controller (:class:`ControllerSpec`) and, when the
scenario's deadband is learned first (``calibration = "learn"``), the learning run as a
nested plan. It is frozen, picklable, compares by value and writes to a plain table
(:meth:`RunPlan.to_dict`, :meth:`RunPlan.from_dict`).

* :func:`prepare` a scenario (what ``pneuservo simulate NAME --rig R --gains G --set k=v``
  assembles);
* :func:`prepare_learning` the deadband-learning run on a rig (paper §4.1);
* :func:`prepare_programme` a valve-command programme (:class:`~pneuservo.sim.programme.Programme`);
* :func:`prepare_open_loop` given valve commands, open loop.

:func:`pneuservo.sim.instance.instantiate` turns a plan into the mutable set-up a run
advances in place; the plan itself is never written.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Sequence

import numpy as np

from ..params import ParameterError, check_count, check_flag, check_number, from_dict, to_dict
from ..plant.rig_params import RigParams
from .programme import Programme, Segment
from .scenario import ControllerKind, Mode, Scenario, scenario_from_dict, scenario_to_dict

__all__ = ["PlanKind", "ControllerSpec", "RunPlan", "prepare", "prepare_learning", "prepare_programme",
           "prepare_open_loop"]


class PlanKind(str, Enum):
    """What a plan runs."""

    CLOSED_LOOP = "closed_loop"  #: a scenario's controller on its rig
    LEARNING = "learning"        #: the deadband-learning calibration (paper §4.1) on a blocked, horizontal rod
    PROGRAMME = "programme"      #: a valve-command programme, open loop
    OPEN_LOOP = "open_loop"      #: given valve commands, open loop


@dataclass(frozen=True)
class ControllerSpec:
    """The controller of a closed-loop plan, resolved and checked once.

    Attributes
    ----------
    kind : ControllerKind
        The paper's controller or a baseline.
    mode : Mode
        What it tracks.
    gains : dataclass
        ``ApcGains`` (paper's controller) or the baseline's gains, with the scenario's tables merged.
    settings : ApcSettings or None
        The paper's controller's settings (control period s and supply pressure Pa from the rig); None for a baseline.
    calibration : DeadbandCalibration or None
        The deadband loaded into the paper's controller (None: its initial guess, or learned first
        when the plan has a ``learning`` plan); always None for a baseline, which uses none.
    """

    kind: ControllerKind
    mode: Mode
    gains: Any
    settings: Any = None
    calibration: Any = None

    def to_dict(self) -> dict[str, Any]:
        """Plain table (:meth:`from_dict` reads it back)."""
        return {"kind": self.kind.value, "mode": self.mode.value, "gains": to_dict(self.gains),
                "settings": None if self.settings is None else to_dict(self.settings),
                "calibration": None if self.calibration is None else to_dict(self.calibration)}

    @classmethod
    def from_dict(cls, data: Any, path: str = "plan.controller") -> "ControllerSpec":
        """The spec of a :meth:`to_dict` table."""
        from ..control import ApcGains, ApcSettings
        from ..control.baselines import BASELINE_GAINS
        from ..control.calibration import DeadbandCalibration

        table = _table(data, path, ("kind", "mode", "gains", "settings", "calibration"))
        kind = _enum(ControllerKind, table.get("kind"), f"{path}.kind")
        mode = _enum(Mode, table.get("mode"), f"{path}.mode")
        if kind is ControllerKind.APC:
            gains = from_dict(ApcGains, _table(table.get("gains"), f"{path}.gains"), path=f"{path}.gains")
            settings = from_dict(ApcSettings, _table(table.get("settings"), f"{path}.settings"), path=f"{path}.settings")
        else:
            gains = from_dict(BASELINE_GAINS[kind.value], _table(table.get("gains"), f"{path}.gains"),
                              path=f"{path}.gains")
            settings = None
        cal = table.get("calibration")
        cal = None if cal is None else DeadbandCalibration.from_dict(cal, source=f"{path}.calibration")
        return cls(kind, mode, gains, settings, cal)


def controller_spec(scenario: Scenario, rig: RigParams, calibration: Any = None) -> ControllerSpec:
    """The :class:`ControllerSpec` of ``scenario`` on the built ``rig`` (the gains and settings
    :func:`~pneuservo.sim.run.build_controller` gives the controller)."""
    from . import run as _run

    if scenario.controller is ControllerKind.APC:
        gains, settings = _run._apc_parts(scenario, rig)
        return ControllerSpec(scenario.controller, scenario.mode, gains, settings, calibration)
    from ..control.baselines import BASELINE_GAINS

    gains = from_dict(BASELINE_GAINS[scenario.controller.value], dict(scenario.baseline), path="baseline")
    return ControllerSpec(scenario.controller, scenario.mode, gains, None, None)


#: the fields of a plan
_FIELDS = ("kind", "scenario", "rig", "rig_base", "controller", "learning", "programme", "commands", "noise_seed",
           "noise", "io", "description")


@dataclass(frozen=True, eq=False)
class RunPlan:
    """One run, resolved: frozen, picklable, equal by value (build it with the ``prepare*`` functions).

    Attributes
    ----------
    kind : PlanKind
        What runs.
    scenario : Scenario or None
        Closed loop and learning: the scenario as it runs (moved to the rig, gains merged,
        ``--set`` applied); its seed and duration are the run's. None for the open-loop kinds.
    rig : RigParams
        The rig the run simulates: the scenario's rig changes applied to ``rig_base``
        (:func:`~pneuservo.sim.run.build_rig`), or the programme's clamp (:meth:`Programme.played_rig`).
    rig_base : RigParams or None
        What those changes were applied to (None: the paper's rig); open loop: None.
    controller : ControllerSpec or None
        Closed loop and learning only.
    learning : RunPlan or None
        The learning run whose deadband the controller takes (``calibration = "learn"``).
    programme : Programme or None
        The programme of a PROGRAMME plan.
    commands : (float64[n], float64[n]) or None
        Valve commands ``u1``, ``u2`` of an OPEN_LOOP plan, V, one per control sample (read-only arrays).
    noise_seed : int or None
        The open-loop kinds' sensor-noise seed (closed loop: ``scenario.seed``).
    noise : bool
        The open-loop kinds: add sensor noise.
    io : Any
        The runtime's I/O configuration (``rt.config.IoConfig``) of a run on a rig, or None (simulated here).
    description : dict
        Free columns that describe the run (a batch row's first columns); not part of what is computed.
    """

    kind: PlanKind
    scenario: Scenario | None
    rig: RigParams
    rig_base: RigParams | None = None
    controller: ControllerSpec | None = None
    learning: "RunPlan | None" = None
    programme: Programme | None = None
    commands: tuple | None = None
    noise_seed: int | None = None
    noise: bool = True
    io: Any = None
    description: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_plan(self)

    # -- derived, read-only -------------------------------------------------------------------
    @property
    def seed(self) -> int:
        """The seed of the run's random numbers (sensor noise)."""
        return self.scenario.seed if self.scenario is not None else int(self.noise_seed)

    @property
    def period(self) -> float:
        """Control period, s."""
        return self.rig.control_period

    @property
    def n_samples(self) -> int:
        """Control samples the run computes."""
        if self.scenario is not None:
            return int(round(self.scenario.duration / self.period))
        return len(self._open_loop_commands()[0])

    @property
    def duration(self) -> float:
        """Run length, s (closed loop: the scenario's; open loop: the commands' samples times the period)."""
        return self.scenario.duration if self.scenario is not None else self.n_samples * self.period

    def _open_loop_commands(self) -> tuple[np.ndarray, np.ndarray]:
        if self.kind is PlanKind.PROGRAMME:
            return self.programme.commands(self.rig_base.control_period)
        return self.commands

    # -- changes ------------------------------------------------------------------------------
    def replace(self, **changes: Any) -> "RunPlan":
        """A copy with some fields changed, checked again. A new ``scenario`` or ``rig_base``
        rebuilds ``rig`` and ``controller`` (keeping the calibration) unless they are given too."""
        unknown = sorted(set(changes) - set(_FIELDS))
        if unknown:
            raise ParameterError(f"RunPlan.replace: no field {unknown[0]!r}; the fields are {', '.join(_FIELDS)}")
        closed = self.kind in (PlanKind.CLOSED_LOOP, PlanKind.LEARNING)
        if closed and ({"scenario", "rig_base"} & set(changes)):
            from .run import build_rig, check_scenario

            sc = changes.get("scenario", self.scenario)
            base = changes.get("rig_base", self.rig_base)
            if not isinstance(sc, Scenario):
                raise ParameterError(f"RunPlan.scenario = {sc!r}: expected a Scenario")
            if "rig" not in changes:
                check_scenario(sc, base)
                changes["rig"] = build_rig(sc, base)
            if "controller" not in changes:
                cal = self.controller.calibration if self.controller is not None else None
                changes["controller"] = controller_spec(sc, changes["rig"], cal)
        elif self.kind is PlanKind.PROGRAMME and ({"programme", "rig_base"} & set(changes)) and "rig" not in changes:
            prog, base = changes.get("programme", self.programme), changes.get("rig_base", self.rig_base)
            if isinstance(prog, Programme) and isinstance(base, RigParams):
                changes["rig"] = prog.played_rig(base)
        return dataclasses.replace(self, **changes)

    def with_seed(self, seed: int) -> "RunPlan":
        """The same run with another noise seed (a learning plan it holds keeps its own; a ``seed`` column
        of the description follows)."""
        description = dict(self.description, seed=seed) if "seed" in self.description else self.description
        if self.scenario is not None:
            return self.replace(scenario=self.scenario.replace(seed=seed), description=description)
        return self.replace(noise_seed=seed, description=description)

    # -- equality, pickling ---------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RunPlan):
            return NotImplemented
        for name in _FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if name == "commands" and a is not None and b is not None:
                if not all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b)):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # its tables are dicts; memo keys are JSON text of :meth:`to_dict`, never a hash

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for arr in self.commands or ():
            arr.flags.writeable = False  # an unpickled array is writeable again

    # -- plain tables ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The plan as nested plain values (lists, numbers, strings, tables): files, HIL sessions.
        ``io`` is written as its table (``to_dict`` of a dataclass) and read back with
        ``from_dict(..., io_type=)``."""
        io = self.io
        if io is not None and dataclasses.is_dataclass(io):
            io = to_dict(io)
        return {
            "kind": self.kind.value,
            "scenario": None if self.scenario is None else scenario_to_dict(self.scenario),
            "rig": to_dict(self.rig),
            "rig_base": None if self.rig_base is None else to_dict(self.rig_base),
            "controller": None if self.controller is None else self.controller.to_dict(),
            "learning": None if self.learning is None else self.learning.to_dict(),
            "programme": None if self.programme is None else {
                "name": self.programme.name, "description": self.programme.description,
                "blocked": self.programme.blocked, "segments": [to_dict(s) for s in self.programme.segments]},
            "commands": None if self.commands is None else [a.tolist() for a in self.commands],
            "noise_seed": self.noise_seed,
            "noise": self.noise,
            "io": copy.deepcopy(io),
            "description": copy.deepcopy(self.description),
        }

    @classmethod
    def from_dict(cls, data: Any, io_type: type | None = None, path: str = "plan") -> "RunPlan":
        """The plan of a :meth:`to_dict` table, checked as a new plan is.

        Parameters
        ----------
        io_type : dataclass type, optional
            What ``io`` is rebuilt as (``rt.config.IoConfig``: this layer does not import the
            runtime); None leaves the table as it is.
        """
        table = _table(data, path, _FIELDS)
        kind = _enum(PlanKind, table.get("kind"), f"{path}.kind")
        sc = table.get("scenario")
        prog = table.get("programme")
        if prog is not None:
            p = _table(prog, f"{path}.programme", ("name", "description", "blocked", "segments"))
            segs = p.get("segments")
            if not isinstance(segs, list):
                raise ParameterError(f"{path}.programme.segments: expected a list of tables")
            prog = Programme(p.get("name", ""), p.get("description", ""), p.get("blocked"), tuple(
                from_dict(Segment, s, path=f"{path}.programme.segments[{i}]") for i, s in enumerate(segs)))
        commands = table.get("commands")
        if commands is not None:
            if not isinstance(commands, list) or len(commands) != 2:
                raise ParameterError(f"{path}.commands: expected two lists (u1, u2)")
            commands = tuple(np.array(c, dtype=np.float64) for c in commands)
        io = table.get("io")
        if io is not None and io_type is not None:
            io = from_dict(io_type, _table(io, f"{path}.io"), path=f"{path}.io")
        rig_base = table.get("rig_base")
        return cls(
            kind=kind,
            scenario=None if sc is None else scenario_from_dict(sc, path=f"{path}.scenario"),
            rig=from_dict(RigParams, _table(table.get("rig"), f"{path}.rig"), path=f"{path}.rig"),
            rig_base=None if rig_base is None else from_dict(RigParams, _table(rig_base, f"{path}.rig_base"),
                                                             path=f"{path}.rig_base"),
            controller=None if table.get("controller") is None else ControllerSpec.from_dict(
                table["controller"], f"{path}.controller"),
            learning=None if table.get("learning") is None else cls.from_dict(
                table["learning"], io_type, f"{path}.learning"),
            programme=prog, commands=commands, noise_seed=table.get("noise_seed"), noise=table.get("noise", True),
            io=io, description=table.get("description", {}))


def _table(data: Any, path: str, allowed: Sequence[str] | None = None) -> dict:
    if not isinstance(data, dict):
        raise ParameterError(f"{path}: expected a table, got {type(data).__name__}")
    if allowed is not None:
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise ParameterError(f"{path}: unknown key {unknown[0]!r}; allowed keys are {', '.join(allowed)}")
    return data


def _enum(cls: type[Enum], value: Any, path: str) -> Any:
    allowed = ", ".join(repr(m.value) for m in cls)
    if isinstance(value, cls):
        return value
    try:
        return cls(value)
    except ValueError:
        raise ParameterError(f"{path} = {value!r}: allowed values are {allowed}") from None


def _check_plan(plan: RunPlan) -> None:
    """Every field of ``plan`` against its kind; the derived ones against what they derive from."""
    if not isinstance(plan.kind, PlanKind):
        object.__setattr__(plan, "kind", _enum(PlanKind, plan.kind, "RunPlan.kind"))
    kind = plan.kind
    if not isinstance(plan.rig, RigParams):
        raise ParameterError(f"RunPlan.rig = {plan.rig!r}: expected RigParams")
    if plan.rig_base is not None and not isinstance(plan.rig_base, RigParams):
        raise ParameterError(f"RunPlan.rig_base = {plan.rig_base!r}: expected RigParams or None")
    if not isinstance(plan.description, dict):
        raise ParameterError(f"RunPlan.description = {plan.description!r}: expected a table (dict)")
    object.__setattr__(plan, "description", copy.deepcopy(plan.description))  # its own: frozen means frozen
    check_flag("RunPlan.noise", plan.noise)
    closed = kind in (PlanKind.CLOSED_LOOP, PlanKind.LEARNING)
    needed = {"scenario", "controller"} if closed else {"noise_seed"} | (
        {"programme", "rig_base"} if kind is PlanKind.PROGRAMME else {"commands"})
    for name in ("scenario", "controller", "learning", "programme", "commands", "noise_seed"):
        value = getattr(plan, name)
        if value is None and name in needed:
            raise ParameterError(f"RunPlan.{name}: required for a {kind.value} plan")
        if value is not None and name not in needed and name != "learning":
            raise ParameterError(f"RunPlan.{name}: a {kind.value} plan has none (it is for "
                                 f"{'open-loop' if name in ('programme', 'commands', 'noise_seed') else 'closed-loop'} plans)")
    if closed:
        _check_closed_loop(plan)
    else:
        if plan.learning is not None:
            raise ParameterError(f"RunPlan.learning: a {kind.value} plan has no controller to learn a deadband for")
        object.__setattr__(plan, "noise_seed", check_count("RunPlan.noise_seed", plan.noise_seed, 0, math.inf))
        if kind is PlanKind.PROGRAMME:
            if not isinstance(plan.programme, Programme):
                raise ParameterError(f"RunPlan.programme = {plan.programme!r}: expected a Programme")
            if plan.rig != plan.programme.played_rig(plan.rig_base):
                raise ParameterError("RunPlan.rig: not the programme's rig (Programme.played_rig of rig_base)")
        else:
            object.__setattr__(plan, "commands", _frozen_commands(plan.commands))


def _check_closed_loop(plan: RunPlan) -> None:
    from .run import build_rig, check_scenario

    sc = plan.scenario
    if not isinstance(sc, Scenario):
        raise ParameterError(f"RunPlan.scenario = {sc!r}: expected a Scenario")
    if not isinstance(plan.controller, ControllerSpec):
        raise ParameterError(f"RunPlan.controller = {plan.controller!r}: expected a ControllerSpec")
    check_scenario(sc, plan.rig_base)
    if plan.rig != build_rig(sc, plan.rig_base):
        raise ParameterError("RunPlan.rig: not the rig the scenario builds on rig_base (sim.run.build_rig); "
                             "change scenario or rig_base instead")
    if plan.controller != controller_spec(sc, plan.rig, plan.controller.calibration):
        raise ParameterError(f"RunPlan.controller: not the controller scenario {sc.name!r} gives on its rig "
                             "(its kind, mode, gains and settings come from the scenario)")
    if plan.kind is PlanKind.LEARNING:
        if sc.controller is not ControllerKind.APC or plan.controller.calibration is not None:
            raise ParameterError("RunPlan.scenario: a learning plan runs the paper's controller (controller = 'apc') "
                                 "from its initial deadband guess (no calibration)")
        if plan.learning is not None:
            raise ParameterError("RunPlan.learning: a learning plan learns its own deadband")
    elif plan.learning is not None:
        if not isinstance(plan.learning, RunPlan) or plan.learning.kind is not PlanKind.LEARNING:
            raise ParameterError("RunPlan.learning: expected a learning plan (prepare_learning)")
        if sc.controller is not ControllerKind.APC or plan.controller.calibration is not None:
            raise ParameterError("RunPlan.learning: only the paper's controller without a calibration learns one first")
    if plan.controller.calibration is not None:
        from ..control.calibration import DeadbandCalibration

        if not isinstance(plan.controller.calibration, DeadbandCalibration):
            raise ParameterError(f"RunPlan.controller.calibration = {plan.controller.calibration!r}: expected a "
                                 "DeadbandCalibration")


def _frozen_commands(commands: Any) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(commands, (tuple, list)) or len(commands) != 2:
        raise ParameterError("RunPlan.commands: expected (u1, u2), two arrays of one command per control sample, V")
    out = []
    for name, c in zip(("u1", "u2"), commands):
        arr = np.asarray(c, dtype=np.float64)
        if arr.ndim != 1 or arr.size < 1:
            raise ParameterError(f"RunPlan.commands.{name}: expected one value per control sample (1-D, at least one)")
        if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or np.any(arr > 10.0):
            raise ParameterError(f"RunPlan.commands.{name}: every command must lie in [0, 10] V")
        if arr.flags.writeable:
            arr = arr.copy()
            arr.flags.writeable = False
        out.append(arr)
    if out[0].shape != out[1].shape:
        raise ParameterError(f"RunPlan.commands: u1 has {out[0].size} samples, u2 {out[1].size}")
    return out[0], out[1]


# ---------------------------------------------------------------------------------------------------------- prepare
def prepare(scenario: Scenario | str | os.PathLike, *, rig: RigParams | str | os.PathLike | None = None,
            calibration: Any = None, gains: Any = None, overrides: Sequence[str] = (), io: Any = None,
            move: bool | None = None, rig_defaults: bool = True, description: dict | None = None) -> RunPlan:
    """The plan of a closed-loop run of ``scenario``: what ``pneuservo simulate SCENARIO --rig R
    --gains G --set k=v --calibration C`` runs.

    In order: the ``--set`` values; the move to ``rig``
    (:func:`~pneuservo.sim.rig_defaults.rig_scenario`: its starting gains and settings, with
    ``move`` the reference and loads as shares of stroke and force); the gains file's tables
    (:func:`~pneuservo.sim.scenario.with_gains`); the ``--set`` values again, as given (not scaled to
    the rig, not replaced by the gains file); every check that needs no run; the calibration
    (the given one, else the scenario's ``calibration_file``; ``calibration = "learn"`` becomes a
    nested :func:`prepare_learning` plan on the scenario's own rig — ``rig`` with the scenario's
    rig changes (:func:`~pneuservo.sim.run.build_rig`: its sensor noise, its ``rig`` table), blocked
    horizontally without payload, as the rig a run on hardware learns on — with ``rig``'s
    :func:`~pneuservo.sim.rig_defaults.calibration_scenario`, or without a rig the built-in programme).

    Parameters
    ----------
    scenario : Scenario, str or path
        A scenario, a built-in scenario name or a scenario TOML file.
    rig : RigParams or path, optional
        The rig to run on (a rig TOML file); None: the paper's rig, nothing moved.
    calibration : DeadbandCalibration or path, optional
        Deadband for the paper's controller (a calibration file of ``pneuservo calibrate``).
    gains : GainsFile or path, optional
        A gains file of ``pneuservo tune``, for the scenario's controller.
    overrides : sequence of str
        ``key=value`` scenario overrides (dotted keys, TOML values).
    io : Any, optional
        The runtime's I/O configuration of a run on a rig (kept in the plan, not read here).
    move : bool, optional
        Move the reference and loads to ``rig``; default: for a built-in scenario name or a
        Scenario object, not for a scenario file (written for its rig).
    rig_defaults : bool
        False: run the scenario exactly as written on ``rig`` (its overrides applied to it): no
        move, no starting gains or settings from the rig, and ``calibration = "learn"`` learns with
        the built-in programme on the scenario's rig.
    description : dict, optional
        Free columns that describe the run (a batch row's first columns; default: scenario and seed).

    Raises
    ------
    ParameterError
        Naming the field and the allowed range.
    """
    from .learning import needs_own_learning, resolve_calibration
    from .own_loop import as_calibration, as_gains_file, as_rig
    from .run import build_rig, check_scenario
    from .scenario import apply_overrides, builtin_scenario_names, resolve_scenario, with_gains

    if isinstance(scenario, Scenario):
        sc, catalogue = scenario, True
    elif isinstance(scenario, (str, os.PathLike)):
        text = os.fspath(scenario)
        sc, catalogue = resolve_scenario(text), isinstance(scenario, str) and text in builtin_scenario_names()
    else:
        raise ParameterError(f"scenario = {scenario!r}: expected a Scenario, a built-in scenario name or a scenario "
                             "TOML file")
    if isinstance(overrides, (str, bytes)) or not all(isinstance(o, str) for o in overrides):
        raise ParameterError(f"overrides = {overrides!r}: expected a list of key=value strings")
    if move is not None:
        check_flag("move", move)
    overrides = list(overrides)
    base, gains_file, cal = as_rig(rig), as_gains_file(gains), as_calibration(calibration)
    if overrides:
        sc = apply_overrides(sc, overrides)
    check_flag("rig_defaults", rig_defaults)
    if base is not None and rig_defaults:
        from .rig_defaults import rig_scenario

        sc = rig_scenario(sc, base, move=catalogue if move is None else move)
    if gains_file is not None:
        sc = with_gains(sc, gains_file)
    if overrides and ((base is not None and rig_defaults) or gains_file is not None):
        sc = apply_overrides(sc, overrides)
    check_scenario(sc, base)
    cal = resolve_calibration(sc, cal)
    learning = None
    if needs_own_learning(sc, cal):
        if base is not None and rig_defaults:
            from .rig_defaults import calibration_scenario

            learning = prepare_learning(build_rig(sc, base), calibration_scenario(base))
        else:
            learning = prepare_learning(build_rig(sc, base))
    built = build_rig(sc, base)
    if cal is not None and sc.controller is ControllerKind.APC:
        from .run import build_controller

        build_controller(sc, built, cal)  # a calibration of another rig or law: refused now, not as the run starts
    if description is None:
        description = {"scenario": sc.name, "seed": sc.seed}
    return RunPlan(PlanKind.CLOSED_LOOP, sc, built, base, controller_spec(sc, built, cal), learning=learning, io=io,
                   description=dict(description))


def prepare_learning(rig: RigParams | str | os.PathLike | None = None, scenario: Scenario | None = None) -> RunPlan:
    """The plan of the deadband-learning calibration (paper §4.1, Fig. 4) on ``rig``: the built-in
    ``deadband_learning`` scenario unless another is given, the rig's valves, supply and sensors
    kept, the rod blocked horizontally without payload (:func:`~pneuservo.sim.learning.learning_problems` judges what it learns)."""
    from .learning import _learning_run
    from .own_loop import as_rig
    from .run import build_rig, check_scenario

    if scenario is not None and not isinstance(scenario, Scenario):
        raise ParameterError(f"scenario = {scenario!r}: expected a Scenario (the learning programme) or None")
    sc, _, base = _learning_run(as_rig(rig), scenario)
    check_scenario(sc, base)
    built = build_rig(sc, base)
    return RunPlan(PlanKind.LEARNING, sc, built, base, controller_spec(sc, built, None))


def prepare_programme(programme: Programme, rig: RigParams | str | os.PathLike | None = None, seed: int = 0,
                      noise: bool = True) -> RunPlan:
    """The plan of ``programme`` played open loop on ``rig`` (clamped at mid-stroke if the programme
    says so; :func:`pneuservo.identify.excitation.simulate_programme`); ``seed``: sensor noise (≥ 0)."""
    from ..plant.rig_params import default_rig
    from .own_loop import as_rig

    if not isinstance(programme, Programme):
        raise ParameterError(f"programme = {programme!r}: expected a Programme (sim.programme.load_programme)")
    base = as_rig(rig) or default_rig()
    return RunPlan(PlanKind.PROGRAMME, None, programme.played_rig(base), base, programme=programme,
                   noise_seed=seed, noise=noise)


def prepare_open_loop(rig: RigParams | str | os.PathLike | None, u1: float | np.ndarray, u2: float | np.ndarray,
                      seed: int = 0, *, duration: float | None = None, noise: bool = True) -> RunPlan:
    """The plan of valve commands ``u1``, ``u2`` (V, 0–10; arrays of one per control sample, or
    constants held for ``duration`` s) applied open loop to ``rig`` (None: the paper's rig);
    ``seed``: sensor noise (≥ 0)."""
    from ..plant.rig_params import default_rig
    from .own_loop import as_rig

    base = as_rig(rig) or default_rig()
    scalar = [np.ndim(u) == 0 for u in (u1, u2)]
    if any(scalar):
        check_number("duration", duration, 0.0, math.inf, "s", lo_open=True, hi_open=True)
        n = max(int(round(duration / base.control_period)), 1)
        u1, u2 = (np.full(n, float(u)) if s else u for u, s in zip((u1, u2), scalar))
    elif duration is not None:
        raise ParameterError("duration: the commands' length sets it (one command per control sample)")
    return RunPlan(PlanKind.OPEN_LOOP, None, base, commands=(u1, u2), noise_seed=seed, noise=noise)
