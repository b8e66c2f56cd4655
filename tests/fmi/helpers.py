"""Helpers of the FMI tests: a short scenario as a file, the test plant FMU (not pneuservo's), its map and io files."""

from __future__ import annotations

import shutil
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: the test plant's pythonfmu script (imports nothing of pneuservo)
CYLINDER_SCRIPT = HERE / "cylinder_plant.py"

#: the test plant's variables as pneuservo's signals, in its own units (mm, kPa)
CYLINDER_MAP = """[variables]
x = "rod.s"
p1 = "chamber_a.p"
p2 = "chamber_b.p"
u1 = "valve_a.u"
u2 = "valve_b.u"
f_ext = "load.f"
clamp = "clamped"
[units]
x = "mm"
p1 = "kPa"
p2 = "kPa"
"""


def write_scenario(path: Path, scenario) -> Path:
    """``scenario`` as a TOML file (what ``--scenario FILE`` reads)."""
    import tomli_w

    from pneuservo.sim.scenario import scenario_to_dict

    path.write_text(tomli_w.dumps(scenario_to_dict(scenario)))
    return path


def build_cylinder_fmu(folder: Path) -> Path:
    """The test plant built into an FMU with pythonfmu, as a user would build theirs."""
    from pythonfmu import FmuBuilder

    folder.mkdir(parents=True, exist_ok=True)
    script = folder / CYLINDER_SCRIPT.name
    shutil.copy(CYLINDER_SCRIPT, script)
    return Path(FmuBuilder.build_FMU(script, dest=folder / "cylinder.fmu"))


def write_io(folder: Path, fmu: Path, map_text: str | None = CYLINDER_MAP, name: str = "io.toml") -> Path:
    """An io file with ``backend = "fmu"`` beside a map file (relative paths: the io file's neighbours)."""
    lines = ['[io]', 'backend = "fmu"', '[io.fmu]', f'path = "{fmu}"']
    if map_text is not None:
        (folder / f"{Path(name).stem}_map.toml").write_text(map_text)
        lines.append(f'map = "{Path(name).stem}_map.toml"')
    path = folder / name
    path.write_text("\n".join(lines) + "\n")
    return path


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]
