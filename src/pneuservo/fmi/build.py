"""Packing a pneuservo slave into an FMU file with pythonfmu, and completing its modelDescription.

pythonfmu (0.7) provides the FMU's binary (which runs the slave class in Python) and the slave's
base class; the FMU's script is two lines, a subclass of pneuservo's slave
(:class:`~.controller_slave.ControllerSlave`, :class:`~.rig_slave.RigSlave`), and the files the
slave is built from go into ``resources/`` (:mod:`.bundle`). Two things pythonfmu leaves out
are added to the description afterwards, so that it passes fmpy's validation and a tool shows
the units: ``ModelStructure/InitialUnknowns`` (the outputs, computed at initialisation) and
the ``unit`` of each Real variable with its ``UnitDefinitions`` (SI base units).
The file is written whole or not at all (:func:`pneuservo.files.write_bytes`).
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

__all__ = ["build_fmu", "SI_BASE_UNITS", "import_pythonfmu"]

#: the units pneuservo's FMUs use, as exponents of the SI base units (FMI 2.0 BaseUnit attributes)
SI_BASE_UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "s": {"s": 1}, "kg": {"kg": 1},
    "Pa": {"kg": 1, "m": -1, "s": -2}, "N": {"kg": 1, "m": 1, "s": -2}, "N/s": {"kg": 1, "m": 1, "s": -3},
    "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "V/s": {"kg": 1, "m": 2, "s": -4, "A": -1},
}

_SCRIPT = '''"""pneuservo {kind} FMU: the model is pneuservo's own ({module}); pneuservo must be installed."""
import ctypes

from {module} import {base}

# pythonfmu 0.7's binary runs this script in its module's namespace at every fmi2Instantiate and then
# releases a reference to that namespace it never took: take one each time the script runs, so that
# the namespace outlives every instance (the second instance in a process would otherwise find it freed)
ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))


class {name}({base}):
    """{doc}"""
'''


def import_pythonfmu() -> Any:
    """The pythonfmu package, or a :class:`~pneuservo.params.ParameterError` saying how to install it."""
    from ..params import ParameterError

    try:
        import pythonfmu
        from pythonfmu import FmuBuilder  # noqa: F401
    except ImportError as exc:
        raise ParameterError(f"exporting an FMU needs pythonfmu ({exc}); install it with pip install "
                             "'pneuservo[fmi]'") from None
    return pythonfmu


def _complete_description(xml: bytes, units: dict[str, str], step: float, stop: float | None) -> bytes:
    """The modelDescription with InitialUnknowns, units and the default experiment's step."""
    root = ET.fromstring(xml)
    variables = root.find("ModelVariables")
    used: list[str] = []
    output_index: list[int] = []
    for i, sv in enumerate(variables.findall("ScalarVariable"), start=1):
        if sv.get("causality") == "output":
            output_index.append(i)
        unit = units.get(sv.get("name", ""))
        real = sv.find("Real")
        if unit is not None and real is not None:
            real.set("unit", unit)
            if unit not in used:
                used.append(unit)
    if used:
        defs = ET.Element("UnitDefinitions")
        for unit in used:
            u = ET.SubElement(defs, "Unit", {"name": unit})
            ET.SubElement(u, "BaseUnit", {k: str(v) for k, v in SI_BASE_UNITS[unit].items()})
        position = list(root).index(root.find("CoSimulation")) + 1
        root.insert(position, defs)
    experiment = root.find("DefaultExperiment")
    if experiment is None:
        experiment = ET.Element("DefaultExperiment")
        root.insert(list(root).index(variables), experiment)
    experiment.set("startTime", "0.0")
    experiment.set("stepSize", repr(float(step)))
    if stop is not None:
        experiment.set("stopTime", repr(float(stop)))
    structure = root.find("ModelStructure")
    if structure.find("InitialUnknowns") is None and output_index:
        initial = ET.SubElement(structure, "InitialUnknowns")
        for i in output_index:
            ET.SubElement(initial, "Unknown", {"index": str(i)})
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_fmu(kind: str, module: str, base: str, model_name: str, resources: list[Path], out: Path,
              units: dict[str, str], step: float, stop: float | None = None, overwrite: bool = False) -> Path:
    """Build the FMU of the slave class ``module:base`` with ``resources`` and write it to ``out``.

    The archive is laid out as pythonfmu's builder lays it out (its binaries renamed after the
    model, its Python files and ``slavemodule.txt`` in ``resources/``), but the description comes
    from an instance of the slave class itself, built on ``resources`` in this process (no import of
    the script by name, which would leave the script's folder on ``sys.path``).

    Parameters
    ----------
    kind : str
        ``"controller"`` or ``"rig"`` (for the script's docstring).
    module, base : str
        The slave class the FMU's script subclasses.
    model_name : str
        The FMU's model name and identifier (the subclass's name; the binary is named after it).
    resources : list of Path
        The files the slave reads from ``resources/``.
    out : Path
        The FMU file to write.
    units : dict
        Variable name → unit (keys of :data:`SI_BASE_UNITS`).
    step : float
        The communication step, s (the default experiment's ``stepSize``).
    stop : float, optional
        The default experiment's stop time, s.
    overwrite : bool
        Replace an existing ``out``.
    """
    import importlib

    from ..files import write_bytes

    pythonfmu = import_pythonfmu()
    package = Path(pythonfmu.__file__).parent
    folder = Path(resources[0]).parent
    slave = getattr(importlib.import_module(module), base)(instance_name="dummyInstance", resources=str(folder))
    slave.modelName = model_name
    xml = slave.to_xml({"needsExecutionTool": True, "canHandleVariableCommunicationStepSize": False})
    description = _complete_description(ET.tostring(xml, encoding="UTF-8"), units, step, stop)
    script = _SCRIPT.format(kind=kind, module=module, base=base, name=model_name, doc=f"pneuservo's {kind} (docs/fmi.md)")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", description)
        z.writestr(f"resources/{model_name}.py", script)
        z.writestr("resources/slavemodule.txt", model_name)
        for path in resources:
            z.write(path, f"resources/{Path(path).name}")
        for path in sorted(package.glob("*.py")):  # the slave's Python side, as pythonfmu's builder embeds it
            z.write(path, f"resources/pythonfmu/{path.name}")
        for path in sorted((package / "resources" / "binaries").glob("*/*")):
            if path.suffix in (".so", ".dll", ".dylib"):
                z.write(path, f"binaries/{path.parent.name}/{model_name}{path.suffix}")
    return write_bytes(out, buffer.getvalue(), overwrite=overwrite)
