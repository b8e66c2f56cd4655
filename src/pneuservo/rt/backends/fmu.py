"""``fmu``: the user's plant as an FMI 2.0 co-simulation FMU behind the runtime (docs/fmi.md).

``[io.fmu] path`` names the FMU (a Modelica, Simulink/Simscape, Amesim or Python model of the
rig exported as an FMU), ``[io.fmu] map`` a small TOML file saying which of its variables are
pneuservo's signals and in which units (:class:`FmuMap`, like identify's CSV column map)::

    [variables]              # pneuservo signal = "the FMU's variable"
    x = "cylinder.s"         # outputs: rod position, chamber pressures (absolute)
    p1 = "cylinder.p_a"
    p2 = "cylinder.p_b"
    u1 = "valve_a.u"         # inputs: the two valve commands (0-10 V, 5 V centres the spool)
    u2 = "valve_b.u"
    f_ext = "load.f"         # optional input: the external force on the rod (N, positive extends)
    clamp = "rod_clamped"    # optional Boolean/Real parameter or input: the rod clamped at mid-stroke
    [units]                  # the FMU's units (default: the unit its modelDescription declares, else SI)
    x = "mm"
    p1 = "bar"
    [parameters]             # start values of the FMU's own parameters, in its units
    "supply.p" = 6.2e5

A signal the map does not name is the FMU's variable of the same name. Before anything runs,
fmpy validates the FMU against the standard (:func:`check_fmu`), then the FMU must be FMI 2.0
with co-simulation and a binary for this platform, and every mapped variable must exist with
the right type and causality; each problem is one :class:`~pneuservo.params.ParameterError`
line (exit code 2).

Free-running like the ``plant`` backend: each :meth:`~FmuBackend.write` sets the period's
commands and calls ``doStep`` over one control period (the rig's ``control_period``), so a
run takes as long as the FMU does. Each run instantiates the FMU afresh (at rest, in its
initial state), clamped when the run needs a blocked rod: the deadband learning, force
scenarios and clamped-rod programmes (a map without ``clamp`` is refused for those).
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...constants import SAFE_COMMAND
from ...params import ParameterError, check_distinct_targets, check_tables, load_toml
from ...units import unit_factor
from ..io import BackendError, RunContext, SteppedPlantBackend, describe_error

__all__ = ["FmuMap", "load_fmu_map", "check_fmu", "FmuSlave", "FmuBackend", "MAP_SIGNALS", "FMU_OUTPUTS",
           "FMU_INPUTS", "import_fmpy"]

#: the plant's outputs pneuservo reads, with their SI units
FMU_OUTPUTS = {"x": "m", "p1": "Pa", "p2": "Pa"}
#: the plant's inputs pneuservo writes (f_ext optional), with their SI units
FMU_INPUTS = {"u1": "V", "u2": "V", "f_ext": "N"}
#: every signal a map may name (clamp: no unit, true or 1 clamps the rod)
MAP_SIGNALS = (*FMU_OUTPUTS, *FMU_INPUTS, "clamp")
_OPTIONAL = ("f_ext", "clamp")


def import_fmpy() -> Any:
    """The fmpy package, or a :class:`ParameterError` saying how to install it."""
    try:
        import fmpy
        import fmpy.fmi2  # noqa: F401
        import fmpy.validation  # noqa: F401
    except ImportError as exc:
        raise ParameterError(f"FMUs need fmpy ({exc}); install it with pip install 'pneuservo[fmi]'") from None
    return fmpy


@dataclass(frozen=True)
class FmuMap:
    """Which FMU variable is which pneuservo signal, its unit, and start values of the FMU's parameters.

    Attributes
    ----------
    variables : dict
        Signal (:data:`MAP_SIGNALS`) → the FMU's variable name; a signal not named is looked up by its own name.
    units : dict
        Signal → the unit of the FMU's variable (``mm``, ``bar``, ``kPa``, ``mV``, …; absolute pressures
        only); default the unit the FMU declares, else SI.
    parameters : dict
        The FMU's parameter name → start value (a number or true/false), in the FMU's units.
    source : str
        The file it was read from (for messages).
    """

    variables: dict[str, str] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)
    source: str = "fmu map"

    def __post_init__(self) -> None:
        where = self.source
        for table in ("variables", "units"):
            for key, value in getattr(self, table).items():
                if key not in MAP_SIGNALS or (table == "units" and key == "clamp"):
                    allowed = MAP_SIGNALS if table == "variables" else MAP_SIGNALS[:-1]
                    raise ParameterError(f"{where}: [{table}] unknown signal {key!r}; allowed: {', '.join(allowed)}")
                if not isinstance(value, str) or not value:
                    raise ParameterError(f"{where}: [{table}].{key} = {value!r}: expected a non-empty string")
        for key, unit in self.units.items():
            unit_factor({**FMU_OUTPUTS, **FMU_INPUTS}[key], unit, key, where, needs="the fmu backend")
        check_distinct_targets(self.variables, f"{where}: [variables]", "")
        for key, value in self.parameters.items():
            if isinstance(value, bool):
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"{where}: [parameters].{key} = {value!r}: expected a finite number or "
                                     "true/false")

    def name(self, signal: str) -> str:
        """The FMU's variable of ``signal``."""
        return self.variables.get(signal, signal)


def load_fmu_map(path: str | os.PathLike) -> FmuMap:
    """Read an FMU variable map (TOML: ``[variables]``, ``[units]``, ``[parameters]``)."""
    data = load_toml(path, "FMU variable map")
    check_tables(data, path, ("variables", "units", "parameters"))
    return FmuMap(dict(data.get("variables", {})), dict(data.get("units", {})), dict(data.get("parameters", {})),
                  source=str(path))


# validation results by (path, size, mtime): tune --io opens the same FMU for every trial
_CHECKED: dict[tuple[str, int, int], Any] = {}


def check_fmu(path: str | os.PathLike, what: str = "io.fmu.path") -> Any:
    """fmpy's validation of the FMU at ``path``, then the checks pneuservo needs; returns its model description.

    Raises
    ------
    ParameterError
        Not a file, not a zip with a ``modelDescription.xml``, a problem fmpy's validation finds
        (the first, and how many), not FMI 2.0, no co-simulation interface, no binary for this
        platform (one line each).
    """
    fmpy = import_fmpy()
    from fmpy.validation import validate_fmu

    p = Path(path)
    if p.is_dir():  # an unzipped FMU's folder, say: fmpy and the backend read the .fmu archive
        raise ParameterError(f"{what} = {str(p)!r}: a folder, not an FMU file (give the .fmu archive)")
    if not p.is_file():
        raise ParameterError(f"{what} = {str(p)!r}: no such FMU file")
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key in _CHECKED:
        return _CHECKED[key]
    if not zipfile.is_zipfile(p):
        raise ParameterError(f"{what} = {str(p)!r}: not an FMU (an FMU is a zip archive with a modelDescription.xml)")
    with zipfile.ZipFile(p) as z:
        if "modelDescription.xml" not in z.namelist():
            raise ParameterError(f"{what} = {str(p)!r}: not an FMU (the zip archive has no modelDescription.xml)")
    try:
        problems = validate_fmu(str(p))
    except Exception as exc:  # noqa: BLE001 - fmpy raises many types for a broken archive
        problems = [f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"]
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ParameterError(f"{what} = {str(p)!r}: the FMU fails fmpy's validation: {problems[0].strip()}{more}")
    md = fmpy.read_model_description(str(p), validate=False)
    if md.fmiVersion != "2.0":
        raise ParameterError(f"{what} = {str(p)!r}: an FMI {md.fmiVersion} FMU; pneuservo runs FMI 2.0 "
                             "co-simulation FMUs (export FMI 2.0 CS from your tool)")
    if md.coSimulation is None:
        raise ParameterError(f"{what} = {str(p)!r}: a model-exchange-only FMU; pneuservo runs co-simulation FMUs "
                             "(export it with a co-simulation interface, its own solver inside)")
    platforms = fmpy.supported_platforms(str(p))
    if fmpy.platform not in platforms:
        raise ParameterError(f"{what} = {str(p)!r}: no binary for this platform ({fmpy.platform}); it has "
                             f"{', '.join(platforms) or 'none'}")
    _CHECKED[key] = md
    return md


def _variable(md: Any, name: str, signal: str, where: str) -> Any:
    for v in md.modelVariables:
        if v.name == name:
            return v
    raise ParameterError(f"{where}: the FMU has no variable {name!r} (signal {signal}); name it in the map's "
                         "[variables] table")


def _declared_unit(v: Any) -> str | None:
    unit = getattr(v, "unit", None)
    if unit is None and getattr(v, "declaredType", None) is not None:
        unit = getattr(v.declaredType, "unit", None)
    return unit or None


class FmuSlave:
    """One instance of a co-simulation FMU through fmpy, with value references by name and no allocation per step.

    Parameters
    ----------
    path : str or PathLike
        The FMU (already checked with :func:`check_fmu`).
    inputs, outputs : sequence of str
        The variables :meth:`set_inputs` writes and :meth:`get_outputs` reads (Real), in this order.
    model_description : optional
        fmpy's model description (read again when None).
    """

    def __init__(self, path: str | os.PathLike, inputs: Any, outputs: Any, model_description: Any = None):
        fmpy = import_fmpy()
        from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference

        self.path = str(path)
        self.md = model_description or fmpy.read_model_description(self.path, validate=False)
        self._by_name = {v.name: v for v in self.md.modelVariables}
        self._dir = _extracted(self.path)
        self._slave_class = FMU2Slave
        self._in_vr = (fmi2ValueReference * len(inputs))(*[self.vr(n) for n in inputs])
        self._out_vr = (fmi2ValueReference * len(outputs))(*[self.vr(n) for n in outputs])
        self.inputs = (fmi2Real * len(inputs))()
        self.outputs = (fmi2Real * len(outputs))()
        self._n_in, self._n_out = len(inputs), len(outputs)
        self.fmu: Any = None
        self._instances = 0

    def vr(self, name: str) -> int:
        """The value reference of the variable ``name``."""
        return self._by_name[name].valueReference

    def start(self, start_time: float = 0.0, stop_time: float | None = None, reals: dict | None = None,
              booleans: dict | None = None) -> None:
        """Instantiate afresh, set parameter start values (name → value), initialise."""
        self.stop()
        self._instances += 1
        fmu = self._slave_class(guid=self.md.guid, unzipDirectory=self._dir,
                                modelIdentifier=self.md.coSimulation.modelIdentifier,
                                instanceName=f"pneuservo{self._instances}")
        fmu.instantiate()
        self.fmu = fmu
        fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
        if reals:
            fmu.setReal([self.vr(n) for n in reals], [float(v) for v in reals.values()])
        if booleans:
            fmu.setBoolean([self.vr(n) for n in booleans], [bool(v) for v in booleans.values()])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._set = fmu.fmi2SetReal
        self._get = fmu.fmi2GetReal
        self._do = fmu.fmi2DoStep
        self._c = fmu.component

    def set_inputs(self) -> None:
        """Write :attr:`inputs` (filled by the caller) to the FMU."""
        self._set(self._c, self._in_vr, self._n_in, self.inputs)

    def get_outputs(self) -> Any:
        """Read the outputs into :attr:`outputs` and return it."""
        self._get(self._c, self._out_vr, self._n_out, self.outputs)
        return self.outputs

    def do_step(self, t: float, h: float) -> None:
        """One communication step from ``t`` over ``h`` s (raises fmpy's FMICallException on an error status)."""
        self._do(self._c, ctypes.c_double(t), ctypes.c_double(h), 1)

    def get_real(self, names: Any) -> list[float]:
        """Values of the Real variables ``names`` (for a few reads, not per step)."""
        return self.fmu.getReal([self.vr(n) for n in names])

    def stop(self) -> None:
        """Terminate and free the instance (if any). The FMU's library stays loaded: a library that embeds
        Python (pythonfmu's) leaves objects behind that the garbage collector still reaches."""
        fmu, self.fmu = self.fmu, None
        if fmu is not None:
            try:
                fmu.terminate()
            finally:
                fmu.fmi2FreeInstance(fmu.component)

    def close(self) -> None:
        """:meth:`stop` (the extracted files stay for the next instance, removed at exit)."""
        self.stop()


# extracted FMUs by (path, size, mtime): one folder (and one loaded library) per FMU file in a process
_EXTRACTED: dict[tuple[str, int, int], str] = {}


def _extracted(path: str) -> str:
    import atexit

    import fmpy

    st = os.stat(path)
    key = (os.path.realpath(path), st.st_size, st.st_mtime_ns)
    if key not in _EXTRACTED:
        folder = fmpy.extract(path)
        atexit.register(shutil.rmtree, folder, True)
        _EXTRACTED[key] = folder
    return _EXTRACTED[key]


class FmuBackend(SteppedPlantBackend):
    """The user's FMU of ``[io.fmu]`` (see the module docstring)."""

    name = "fmu"

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        cfg = config.fmu
        if not cfg.path:
            raise ParameterError("io.fmu.path: required with backend = 'fmu' (the FMU file, relative to the I/O file)")
        fmu_map = load_fmu_map(cfg.map) if cfg.map else FmuMap(source="io.fmu (no map: variables by pneuservo's names)")
        md = check_fmu(cfg.path)
        where = f"{cfg.path} with {fmu_map.source}"
        self.label = f"FMU {Path(cfg.path).name}"
        self.map = fmu_map
        factors: dict[str, float] = {}
        for signal, si in {**FMU_OUTPUTS, **FMU_INPUTS}.items():
            name = fmu_map.name(signal)
            if signal in _OPTIONAL and signal not in fmu_map.variables and name not in {v.name for v in md.modelVariables}:
                continue
            v = _variable(md, name, signal, where)
            if v.type != "Real":
                raise ParameterError(f"{where}: {name!r} (signal {signal}) is a {v.type} variable; it must be Real")
            want = "output" if signal in FMU_OUTPUTS else "input"
            if v.causality != want:
                raise ParameterError(f"{where}: {name!r} (signal {signal}) has causality {v.causality!r}; pneuservo "
                                     f"{'reads' if want == 'output' else 'writes'} it, so it must be an {want}")
            unit = fmu_map.units.get(signal) or _declared_unit(v) or si
            factors[signal] = unit_factor(si, unit, f"{signal} ({name!r})", where, needs="the fmu backend")
        self.factors = factors
        self.has_f_ext = "f_ext" in factors
        self.clamp_var = None
        clamp_name = fmu_map.name("clamp")
        if "clamp" in fmu_map.variables or clamp_name in {v.name for v in md.modelVariables}:
            v = _variable(md, clamp_name, "clamp", where)
            if v.type not in ("Boolean", "Real") or v.causality not in ("parameter", "input"):
                raise ParameterError(f"{where}: {clamp_name!r} (signal clamp) is a {v.type} {v.causality}; it must be "
                                     "a Boolean or Real parameter or input (true or 1: the rod clamped at mid-stroke)")
            self.clamp_var = v
        if self.clamped and self.clamp_var is None:
            raise ParameterError(f"{where}: this run needs the rod clamped (the deadband learning, a force scenario or "
                                 "a clamped-rod programme) and the map names no clamp variable ([variables] clamp = "
                                 "\"...\", a Boolean or Real parameter or input of the FMU)")
        self.reals: dict[str, float] = {}
        self.booleans: dict[str, bool] = {}
        for name, value in fmu_map.parameters.items():
            v = _variable(md, name, f"[parameters].{name}", where)
            if v.causality not in ("parameter", "input") or v.variability == "constant":
                raise ParameterError(f"{where}: [parameters].{name}: the FMU's {name!r} is a {v.variability} "
                                     f"{v.causality}, not a parameter that can be set")
            (self.booleans if v.type == "Boolean" else self.reals)[name] = value
        if self.clamp_var is not None:
            target = self.booleans if self.clamp_var.type == "Boolean" else self.reals
            target[self.clamp_var.name] = (self.clamped if self.clamp_var.type == "Boolean" else float(self.clamped))
        inputs = [fmu_map.name("u1"), fmu_map.name("u2")] + ([fmu_map.name("f_ext")] if self.has_f_ext else [])
        outputs = [fmu_map.name(s) for s in FMU_OUTPUTS]
        step = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
        self.slave = FmuSlave(cfg.path, inputs, outputs, md)
        self._scale_in = (1.0 / factors["u1"], 1.0 / factors["u2"], 1.0 / factors["f_ext"] if self.has_f_ext else 1.0)
        self._scale_out = (factors["x"], factors["p1"], factors["p2"])
        self.default_step = step
        # the scenario's external force (a step load, a weight) reaches the FMU through f_ext
        from ...sim.disturbances import DistColumn

        self._f_ext = context.setup.arrays.dist[:, DistColumn.F_EXT].copy()

    def open(self) -> None:
        self._held = (SAFE_COMMAND, SAFE_COMMAND)
        self.k = 0
        try:
            self.slave.start(0.0, None, self.reals, self.booleans)
        except Exception as exc:
            raise ParameterError(f"{self.label}: instantiating and initialising it failed "
                                 f"({describe_error(exc)})") from None
        x, p1, p2 = self._measure()
        if not (math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)):
            raise ParameterError(f"{self.label}: its first outputs are not finite (x = {x!r} m, p1 = {p1!r} Pa, "
                                 f"p2 = {p2!r} Pa)")

    def _measure(self) -> tuple[float, float, float]:
        out = self.slave.get_outputs()
        sx, s1, s2 = self._scale_out
        return out[0] * sx, out[1] * s1, out[2] * s2

    def _advance(self, u1: float, u2: float) -> None:
        inp = self.slave.inputs
        inp[0] = u1 * self._scale_in[0]
        inp[1] = u2 * self._scale_in[1]
        if self.has_f_ext:
            f = self._f_ext
            inp[2] = f[min(self.k, len(f) - 1)] * self._scale_in[2]
        try:
            self.slave.set_inputs()
            self.slave.do_step(self.k * self.rig_period, self.rig_period)
        except Exception as exc:
            raise BackendError(f"{self.label}: doStep at sample {self.k} failed ({describe_error(exc)})") from None
        self.k += 1

    def _measurement(self) -> tuple[float, float, float]:
        try:
            x, p1, p2 = self._measure()
        except Exception as exc:
            raise BackendError(f"{self.label}: reading its outputs at sample {self.k} failed "
                               f"({describe_error(exc)})") from None
        if not (math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)):
            raise BackendError(f"{self.label}: non-finite outputs at sample {self.k} (x = {x!r} m, p1 = {p1!r} Pa, "
                               f"p2 = {p2!r} Pa)")
        return x, p1, p2

    def _release(self) -> None:
        self.slave.close()

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "fmu": self.config.fmu.path, "map": self.config.fmu.map,
                "clamped": self.clamped, "model": self.slave.md.modelName,
                "generation_tool": self.slave.md.generationTool}
