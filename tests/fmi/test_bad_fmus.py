"""A file that is not a usable FMU, or a map that does not fit it: one line, exit code 2, before the run."""

from __future__ import annotations

import zipfile

import pytest

pytest.importorskip("fmpy", reason="the FMI tests need fmpy (pip install 'pneuservo[fmi]')")
pytest.importorskip("pythonfmu", reason="the FMI tests need pythonfmu (pip install 'pneuservo[fmi]')")

from cli_runner import run_cli  # noqa: E402

from .helpers import CYLINDER_MAP, build_cylinder_fmu, one_line, write_io  # noqa: E402


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    return build_cylinder_fmu(tmp_path_factory.mktemp("bad") / "build")


def run_on(io, tmp_path):
    return run_cli(["run", "position_adaptive", "--io", io, "--set", "calibration=none", "--set", "duration=0.2",
                    "--set", "metrics_start=0.1", "--out", tmp_path / "out", "--no-status"])


def model_exchange_only(fmu, out):
    """``fmu`` with its co-simulation interface declared as model exchange instead."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                start = text.index("<CoSimulation")
                end = text.index(">", start) + 1
                data = (text[:start] + '<ModelExchange modelIdentifier="TestCylinder"/>' + text[end:]).encode()
            dst.writestr(item, data)
    return out


@pytest.mark.parametrize("case, words", [
    ("not_zip", "not an FMU (an FMU is a zip archive with a modelDescription.xml)"),
    ("zip_without_description", "not an FMU (the zip archive has no modelDescription.xml)"),
    ("missing", "no such FMU file"),
    ("folder", "a folder, not an FMU file (give the .fmu archive)"),
    ("model_exchange", "a model-exchange-only FMU; pneuservo runs co-simulation FMUs"),
])
def test_a_file_that_is_not_a_co_simulation_fmu_is_one_line(cylinder, tmp_path, case, words):
    fmu = tmp_path / "plant.fmu"
    if case == "not_zip":
        fmu.write_text("not a zip")
    elif case == "zip_without_description":
        with zipfile.ZipFile(fmu, "w") as z:
            z.writestr("readme.txt", "hello")
    elif case == "model_exchange":
        model_exchange_only(cylinder, fmu)
    elif case == "folder":  # an FMU unzipped into its folder
        fmu.mkdir()
        with zipfile.ZipFile(cylinder) as z:
            z.extractall(fmu)
    res = run_on(write_io(tmp_path, fmu), tmp_path)
    assert res.exit_code == 2 and words in one_line(res.stderr)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("change, words", [
    (('x = "rod.s"', 'x = "rod.position"'), "the FMU has no variable 'rod.position' (signal x)"),
    (('u1 = "valve_a.u"', 'u1 = "rod.v"'), "'rod.v' (signal u1) has causality 'output'; pneuservo writes it"),
    (('x = "rod.s"', 'x = "valve_a.u"'), "x and u1 both name 'valve_a.u'"),
    (('x = "mm"', 'x = "inch"'), "x is in 'inch'; allowed units for it: m, cm, mm"),
    (('p1 = "kPa"', 'p1 = "barg"'), "a gauge pressure"),
    (('[units]', '[unit]'), "unknown table [unit]; allowed: variables, units, parameters"),
    (('clamp = "clamped"', 'clamp = "load.f"\nf_ext = "rod.v"'), "(signal f_ext) has causality 'output'"),
])
def test_a_map_that_does_not_fit_the_fmu_is_one_line(cylinder, tmp_path, change, words):
    if "f_ext" in change[1]:
        text = CYLINDER_MAP.replace('f_ext = "load.f"\n', "").replace(*change)
    else:
        text = CYLINDER_MAP.replace(*change)
    assert text != CYLINDER_MAP
    res = run_on(write_io(tmp_path, cylinder, text), tmp_path)
    assert res.exit_code == 2 and words in one_line(res.stderr)


def test_an_fmu_failing_fmpys_validation_is_refused(cylinder, tmp_path):
    """A description fmpy's validation rejects (an output without its InitialUnknowns entry) is one line."""
    fmu = tmp_path / "invalid.fmu"
    with zipfile.ZipFile(cylinder) as src, zipfile.ZipFile(fmu, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'initial="exact"', b'initial="calculated"', 1)
            dst.writestr(item, data)
    res = run_on(write_io(tmp_path, fmu), tmp_path)
    assert res.exit_code == 2 and "fails fmpy's validation" in one_line(res.stderr)


def test_the_fmu_table_needs_a_path(tmp_path):
    io = tmp_path / "io.toml"
    io.write_text('[io]\nbackend = "fmu"\n')
    res = run_on(io, tmp_path)
    assert res.exit_code == 2 and "io.fmu.path: required with backend = 'fmu'" in one_line(res.stderr)
