"""Calibration file: round trip, corrupt or mismatched files, no silent overwrite."""

import pytest

from pneuservo.control import AdaptiveController, ApcSettings
from pneuservo.control.calibration import (
    CalibrationError,
    DeadbandCalibration,
    load_calibration,
    rig_id,
    save_calibration,
)
from pneuservo.files import OutputExistsError
from pneuservo.plant.cylinder import CylinderParams


def _learned():
    ctrl = AdaptiveController()
    ctrl.set_deadband(1, 0.515, 0.354, 0.012)
    ctrl.set_deadband(2, 0.389, 0.549, -0.02)
    return ctrl


def test_round_trip(tmp_path):
    ctrl = _learned()
    path = save_calibration(ctrl.calibration(note="blocked rod, 1 Hz"), tmp_path / "db.toml")
    cal = load_calibration(path)
    assert cal.rig_id == rig_id(ctrl.cylinder)
    assert cal.spline_power == 5 and cal.note == "blocked rod, 1 Hz" and cal.created
    assert cal.settings["spline_power"] == 5 and cal.gains["k"] == ctrl.gains.k
    fresh = AdaptiveController()
    fresh.apply_calibration(cal)
    assert fresh.deadband(1) == ctrl.deadband(1)
    assert fresh.deadband(2) == ctrl.deadband(2)


def test_no_silent_overwrite(tmp_path):
    ctrl = _learned()
    p = tmp_path / "db.toml"
    save_calibration(ctrl.calibration(), p)
    first = p.read_text()
    ctrl.set_deadband(1, 0.6, 0.6, 0.0)
    with pytest.raises(OutputExistsError):
        save_calibration(ctrl.calibration(), p)
    assert p.read_text() == first
    save_calibration(ctrl.calibration(), p, overwrite=True)
    assert load_calibration(p).valve1.d_n == 0.6


@pytest.mark.parametrize("mutate, match", [
    (lambda s: s[: len(s) // 2] + "\x00[[[", "invalid TOML"),
    (lambda s: s.replace('schema_version = 1', 'schema_version = 7'), "schema_version"),
    (lambda s: s.replace('schema = "pneuservo.deadband-calibration"', 'schema = "other"'), "schema"),
    (lambda s: s.replace("[valve2]", "[valveX]"), "valve2"),
    (lambda s: s.replace("d_n = 0.515", "d_n = -0.515"), r"valve1\.d_n = -0\.515 V: allowed range is \(0, 5\]"),
    (lambda s: s.replace("d_n = 0.515", 'd_n = "wide"'), r"valve1\.d_n = 'wide': expected a number"),
    (lambda s: s.replace("spline_power = 5", "spline_power = 4"), "spline_power"),
])
def test_corrupt_file_gives_clear_error(tmp_path, mutate, match):
    p = tmp_path / "db.toml"
    save_calibration(_learned().calibration(), p)
    p.write_text(mutate(p.read_text()))
    with pytest.raises(CalibrationError, match=match):
        load_calibration(p)


def test_binary_garbage(tmp_path):
    p = tmp_path / "db.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError):
        load_calibration(p)


def test_mismatched_rig_or_power_is_rejected(tmp_path):
    cal = _learned().calibration()
    other = AdaptiveController(cylinder=CylinderParams(stroke=0.1))
    with pytest.raises(CalibrationError, match="rig_id"):
        other.apply_calibration(cal)
    p7 = AdaptiveController(settings=ApcSettings(spline_power=7))
    with pytest.raises(CalibrationError, match="spline_power"):
        p7.apply_calibration(cal)
    narrow = AdaptiveController(settings=ApcSettings(d_max=0.53))
    with pytest.raises(CalibrationError, match="valve2"):  # valve 1 fits, valve 2 (d_p 0.549) does not
        narrow.apply_calibration(cal)
    assert narrow.deadband(1) == (0.45, 0.45, 0.0)  # nothing applied


def test_rig_id_depends_on_geometry():
    assert rig_id(CylinderParams()) == rig_id(CylinderParams())
    assert rig_id(CylinderParams()) != rig_id(CylinderParams(dead_volume_rod=4e-6))
    assert isinstance(DeadbandCalibration.from_toml(_learned().calibration().to_toml()), DeadbandCalibration)


def test_calibration_records_the_leakage_model(tmp_path):
    p = save_calibration(_learned().calibration(), tmp_path / "db.toml")
    assert ApcSettings().leakage_model == "pressure"  # the default (docs/controller.md §11)
    assert load_calibration(p).settings["leakage_model"] == "pressure"
    const = AdaptiveController(settings=ApcSettings(leakage_model="constant"))
    const.set_deadband(1, 0.6, 0.5, 0.05)
    assert const.calibration().settings["leakage_model"] == "constant"


@pytest.mark.parametrize("learned, used", [("pressure", "constant"), ("constant", "pressure")])
def test_calibration_from_the_other_leakage_model_is_refused(learned, used):
    # b0 is an offset flow under "constant" and a leak conductance under "pressure": never mixed
    src = AdaptiveController(settings=ApcSettings(leakage_model=learned))
    src.set_deadband(1, 0.6, 0.5, 0.3)
    cal = src.calibration()
    dst = AdaptiveController(settings=ApcSettings(leakage_model=used))
    with pytest.raises(CalibrationError, match=f"learned with leakage_model = '{learned}'.*uses '{used}'"):
        dst.apply_calibration(cal)
    assert dst.deadband(1) == (0.45, 0.45, 0.0)  # nothing applied
    same = AdaptiveController(settings=ApcSettings(leakage_model=learned))
    same.apply_calibration(cal)
    assert same.deadband(1) == (0.6, 0.5, 0.3)


def test_calibration_without_a_recorded_leakage_model(tmp_path):
    # a file written before the option existed: settings without leakage_model were learned with the constant law
    p = save_calibration(_learned().calibration(), tmp_path / "db.toml")
    old = p.read_text().replace('leakage_model = "pressure"\n', "")
    assert "leakage_model" not in old
    cal = DeadbandCalibration.from_toml(old)
    with pytest.raises(CalibrationError, match="leakage_model = 'constant'"):
        AdaptiveController().apply_calibration(cal)
    AdaptiveController(settings=ApcSettings(leakage_model="constant")).apply_calibration(cal)
    # no settings at all: the meaning of b0 is unknown
    bare = DeadbandCalibration(rig_id=cal.rig_id, spline_power=5, valve1=cal.valve1, valve2=cal.valve2)
    with pytest.raises(CalibrationError, match="unknown"):
        AdaptiveController().apply_calibration(bare)
