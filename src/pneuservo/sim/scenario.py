"""Typed scenarios: what one closed-loop run is, loadable from TOML, overridable.

A :class:`Scenario` names the rig (overrides of the default rig), the controller and
its settings, the reference, the disturbances, the duration and the seed. It loads
from a TOML file (:func:`load_scenario`), and any field can be overridden with dotted
``key=value`` pairs (:func:`apply_overrides`, the CLI's ``--set``). Unknown keys, wrong
types and out-of-range values are errors that name the key.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from ..params import ParameterError, from_dict, load_toml, rename_error, spec, tagged_from_dict, to_dict, validate
from .disturbances import disturbance_from_dict

__all__ = [
    "Mode",
    "ControllerKind",
    "reference_from_dict",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "apply_overrides",
    "parse_override",
    "builtin_scenario",
    "builtin_scenario_names",
    "resolve_scenario",
    "with_gains",
]


class Mode(str, Enum):
    """What the controller tracks."""

    POSITION = "position"            #: rod position, compliance set by f0
    FORCE_CHAMBER = "force_chamber"  #: each chamber's absolute force f_i = p_i a_i
    FORCE_NET = "force_net"          #: net force F (Eq. 1) with both chambers above f0


class ControllerKind(str, Enum):
    """Which controller runs the rig."""

    APC = "apc"                    #: the paper's adaptive pneumatic controller
    PID = "pid"                    #: PID position control, no deadband compensation
    PID_DEADBAND = "pid_deadband"  #: PID with a fixed (nominal) deadband inverse
    SMC = "smc"                    #: sliding-mode position control


class Calibration(str, Enum):
    """Where the deadband used by the paper's controller comes from."""

    NONE = "none"    #: the controller's initial deadband guess (adaptation as set)
    LEARN = "learn"  #: run the deadband-learning calibration first, then freeze (paper §4.1)
    FILE = "file"    #: load ``calibration_file``


def _reference_kinds() -> dict[str, type]:
    from . import references as refs

    return {cls.kind: cls for cls in (refs.SineRef, refs.SquareRef, refs.SawtoothRef, refs.SequenceRef, refs.ConstantRef, refs.ArrayRef)}


def reference_from_dict(data: dict[str, Any], path: str = "reference") -> Any:
    """Build a reference (:mod:`pneuservo.sim.references`) from a TOML table with a ``kind``."""
    return tagged_from_dict(_reference_kinds(), data, path)


def _default_reference() -> Any:
    from .references import SineRef

    return SineRef(amplitude=0.019, offset=0.0254, frequency=1.0)


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run, fully specified.

    ``rig`` holds overrides of :func:`pneuservo.plant.rig.default_rig` as a nested table
    (for example ``{"mechanics": {"vertical": true}}``); ``apc`` overrides of the paper's
    controller (``{"gains": {...}, "settings": {...}}``); ``baseline`` overrides of the
    chosen baseline's gains.
    """

    name: str = "custom"
    description: str = ""
    paper_figure: str = ""
    mode: Mode = Mode.POSITION
    controller: ControllerKind = ControllerKind.APC
    duration: float = spec(10.0, "s", 0.0, 36000.0, "simulated time", lo_open=True)
    seed: int = spec(0, "-", 0, 2**63 - 1, "seed of the run's random numbers (sensor noise)")
    reference: Any = field(default_factory=_default_reference)
    rod_reference_phase: float = spec(0.0, "rad", -10.0, 10.0, "force_chamber mode: phase of the rod-side force reference relative to the base side")
    disturbances: tuple = ()
    rig: dict = field(default_factory=dict)
    apc: dict = field(default_factory=dict)
    baseline: dict = field(default_factory=dict)
    calibration: Calibration = Calibration.NONE
    calibration_file: str = ""
    adapt_b0: bool = True
    adapt_deadband: bool = False
    adapt_theta: bool = True
    computation_delay: bool = spec(False, "-", doc="apply each command one sample late, as on a real rig")
    metrics_start: float = spec(2.0, "s", 0.0, 36000.0, "start of the steady-state window for metrics")

    def __post_init__(self) -> None:
        validate(self)
        for name in ("rig", "apc", "baseline"):
            table = getattr(self, name)
            if not isinstance(table, dict):
                raise ParameterError(f"Scenario.{name} = {table!r}: expected a table (dict)")
            # its own copy: a frozen scenario must not change when the caller's dict does
            object.__setattr__(self, name, copy.deepcopy(table))
        for name in ("name", "description", "paper_figure", "calibration_file"):
            if not isinstance(getattr(self, name), str):
                raise ParameterError(f"Scenario.{name} = {getattr(self, name)!r}: expected a string")
        if not _NAME.fullmatch(self.name):
            # the name is the stem of every output file: it must never reach outside the --out folder
            raise ParameterError(
                f"Scenario.name = {self.name!r}: must be 1-100 letters, digits, '_', '-' or '.', starting with a letter "
                "or digit (it names the output files; no folders, no path separators)"
            )
        for i, d in enumerate(self.disturbances):
            for attr, value in _disturbance_times(d):
                if not 0.0 <= value < self.duration:
                    raise ParameterError(
                        f"Scenario.disturbances[{i}] ({d.kind}).{attr} = {value!r} s: must lie inside the run "
                        f"[0, {self.duration:g}) s"
                    )
        if self.metrics_start >= self.duration:
            raise ParameterError(
                f"Scenario.metrics_start = {self.metrics_start!r} s: must be smaller than duration = {self.duration!r} s"
            )
        if self.calibration is Calibration.FILE and not self.calibration_file:
            raise ParameterError("Scenario.calibration_file: required when calibration = 'file'")
        if self.controller is not ControllerKind.APC and self.mode is not Mode.POSITION:
            raise ParameterError(
                f"Scenario.controller = {self.controller.value!r}: the baselines are position controllers; "
                f"mode must be 'position', not {self.mode.value!r}"
            )

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed (validated)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ParameterError(f"Scenario.replace: no field {unknown[0]!r}; the fields are "
                                 f"{', '.join(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)


#: an allowed scenario name (it is the stem of the output files)
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}")


def _disturbance_times(d: Any) -> list[tuple[str, float]]:
    """The times (s) at which a disturbance acts: ``(field, value)`` pairs."""
    out: list[tuple[str, float]] = []
    for attr in ("time", "start"):
        if hasattr(d, attr):
            out.append((attr, float(getattr(d, attr))))
    for i, t in enumerate(getattr(d, "times", ())):
        out.append((f"times[{i}]", float(t)))
    return out


def scenario_from_dict(data: dict[str, Any], path: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a nested dictionary (TOML form)."""
    if not isinstance(data, dict):
        raise ParameterError(f"{path}: expected a table")
    body = copy.deepcopy(data)
    dists = body.pop("disturbances", [])
    if not isinstance(dists, list):
        raise ParameterError(f"{path}.disturbances: expected an array of tables ([[disturbances]])")
    built = tuple(disturbance_from_dict(d, path=f"{path}.disturbances[{i}]") for i, d in enumerate(dists))
    ref = reference_from_dict(body.pop("reference"), path=f"{path}.reference") if "reference" in body else _default_reference()
    scenario = from_dict(Scenario, body, path=path)
    try:
        return dataclasses.replace(scenario, disturbances=built, reference=ref)
    except ParameterError as exc:  # a check across fields (a disturbance time against the duration)
        raise rename_error(exc, "Scenario", path) from None


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The TOML form of a scenario (round-trips through :func:`scenario_from_dict`)."""
    out = to_dict(scenario)
    out["disturbances"] = [{"kind": d.kind, **to_dict(d)} for d in scenario.disturbances]
    out["reference"] = {"kind": scenario.reference.kind, **to_dict(scenario.reference)}
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file (:func:`pneuservo.params.load_toml`); errors name the file and the key."""
    data = load_toml(path, "scenario file")
    if "kind" in data:  # a scenario has no top-level kind: a programme file (its kind misspelled, perhaps)
        from .programme import PROGRAMME_KIND

        if data["kind"] == PROGRAMME_KIND:
            raise ParameterError(f"{path}: a valve-command programme, not a scenario: play it open loop with "
                                 f"`pneuservo run {path} --io IO.toml` (docs/identify.md)")
        raise ParameterError(f"{path}: kind = {data['kind']!r}: a valve-command programme file has kind = "
                             f"{PROGRAMME_KIND!r}; a scenario file has no top-level kind")
    if not data:
        raise ParameterError(f"{path}: the scenario file is empty (give at least its reference or a name; "
                             "`pneuservo scenarios` lists the built-in ones)")
    try:
        scenario = scenario_from_dict(data, path="scenario")
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    file = Path(scenario.calibration_file)
    if scenario.calibration_file and not file.is_absolute():  # as an I/O file's paths: from the file's own folder
        scenario = scenario.replace(calibration_file=str(Path(path).parent / file))
    return scenario


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b.c=value`` into the key path and a TOML-parsed value.

    The value is read as a TOML value (numbers, booleans, strings in quotes, arrays);
    a bare word that is not valid TOML is taken as a string.
    """
    if "=" not in text:
        raise ParameterError(f"--set {text!r}: expected key=value, for example reference.frequency=2")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ParameterError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(scenario: Scenario, overrides: list[str]) -> Scenario:
    """Apply ``key=value`` overrides (dotted paths into the TOML form) and re-validate."""
    data = scenario_to_dict(scenario)
    for text in overrides:
        keys, value = parse_override(text)
        node: Any = data
        for i, k in enumerate(keys[:-1]):
            if isinstance(node, list):
                try:
                    node = node[int(k)]
                except (ValueError, IndexError):
                    raise ParameterError(f"--set {text!r}: {'.'.join(keys[: i + 1])} is not a valid list index") from None
            else:
                if k not in node:
                    if keys[0] in ("rig", "apc", "baseline"):
                        node[k] = {}  # free-form override tables, validated when the run is built
                    else:
                        raise ParameterError(f"--set {text!r}: unknown key {'.'.join(keys[: i + 1])!r}")
                node = node[k]
            if not isinstance(node, (dict, list)):
                raise ParameterError(f"--set {text!r}: {'.'.join(keys[: i + 1])} is a value, not a table")
        last = keys[-1]
        if isinstance(node, dict) and last not in node and keys[0] not in ("rig", "apc", "baseline"):
            allowed = ", ".join(node)
            raise ParameterError(f"--set {text!r}: unknown key {'.'.join(keys)!r}; allowed here: {allowed}")
        if isinstance(node, list):
            try:
                node[int(last)] = value
            except (ValueError, IndexError):
                raise ParameterError(f"--set {text!r}: {'.'.join(keys)} is not a valid list index "
                                     f"(the list has {len(node)} entries)") from None
        else:
            node[last] = value
    scenario = scenario_from_dict(data)
    for text in overrides:  # a table the scenario's controller never reads: most likely another controller meant
        table = parse_override(text)[0][0]
        apc = scenario.controller is ControllerKind.APC
        if (table == "apc" and not apc) or (table == "baseline" and apc):
            reader = "the paper's controller (apc)" if table == "apc" else "the baselines (pid, pid_deadband, smc)"
            raise ParameterError(f"--set {text!r}: the {scenario.controller.value} controller would ignore it "
                                 f"([{table}] is read by {reader} only); set controller, or leave it out")
    return scenario


def builtin_scenario_names() -> list[str]:
    """Names of the built-in scenarios (the paper's experiment catalogue), sorted."""
    from importlib import resources

    root = resources.files("pneuservo") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def builtin_scenario(name: str) -> Scenario:
    """A built-in scenario by name (see :func:`builtin_scenario_names`)."""
    from importlib import resources

    names = builtin_scenario_names()
    if name not in names:
        raise ParameterError(f"no built-in scenario {name!r}; available: {', '.join(names)}")
    text = (resources.files("pneuservo") / "scenarios" / f"{name}.toml").read_text(encoding="utf-8")
    return scenario_from_dict(tomllib.loads(text), path=name)


def resolve_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario name, or the path of a scenario TOML file."""
    if name_or_path.endswith(".toml") or Path(name_or_path).exists():
        return load_scenario(name_or_path)
    return builtin_scenario(name_or_path)


def with_gains(scenario: Scenario, gains: Any) -> Scenario:
    """``scenario`` with the gains of a gains file (:class:`~pneuservo.control.gains_file.GainsFile`).

    Raises
    ------
    ParameterError
        The file is for another controller than the scenario runs.
    """
    from ..params import deep_merge

    if gains.controller != scenario.controller.value:
        raise ParameterError(f"the gains file is for controller {gains.controller!r} but scenario {scenario.name!r} "
                             f"runs {scenario.controller.value!r}")
    over = gains.overrides()
    if "apc" in over:
        return scenario.replace(apc=deep_merge(scenario.apc, over["apc"]))
    return scenario.replace(baseline=deep_merge(scenario.baseline, over["baseline"]))
