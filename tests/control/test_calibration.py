"""Calibration file: round trip, corrupt or mismatched files, no silent overwrite; the convergence check."""

import pytest

from pneuservo.control import AdaptiveController, ApcSettings
from pneuservo.control.calibration import (
    BOUND_TOLERANCE,
    RUNAWAY_FORCE_ERROR_SHARE,
    CalibrationError,
    DeadbandCalibration,
    ValveDeadband,
    calibration_problems,
    load_calibration,
    rejected_path,
    rig_id,
    save_calibration,
    unconverged_message,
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


# ------------------------------------------------------------------ did the learning converge?
def _with(valve: int, **values):
    """The learned calibration of :func:`_learned` with some values of one valve changed."""
    cal = _learned().calibration()
    name = f"valve{valve}"
    old = getattr(cal, name)
    new = ValveDeadband(**{"d_n": old.d_n, "d_p": old.d_p, "b0": old.b0, **values})
    return DeadbandCalibration(**{**{f: getattr(cal, f) for f in ("rig_id", "spline_power", "valve1", "valve2",
                                                                  "cylinder", "gains", "settings")}, name: new})


def test_a_calibration_inside_the_box_has_no_problem():
    assert calibration_problems(_learned().calibration()) == []
    assert calibration_problems(_learned().calibration(), ApcSettings(), (3.0, 2.9), 67.5) == []


@pytest.mark.parametrize("valve, values, expected", [
    (1, {"d_n": 2.0}, "valve1 (base chamber) d_n = 2.000 V at the projection bound d_max = 2 V"),
    (2, {"d_p": 2.0 - 0.5 * BOUND_TOLERANCE}, "valve2 (rod chamber) d_p = 1.995 V at the projection bound d_max"),
    (1, {"d_p": 0.05}, "valve1 (base chamber) d_p = 0.050 V at the projection bound d_min = 0.05 V"),
    (2, {"b0": -1.0}, "valve2 (rod chamber) b0 = -1.000 V at the projection bound ±b0_max = ±1 V"),
    (1, {"b0": 1.0}, "valve1 (base chamber) b0 = +1.000 V"),
])
def test_a_value_at_a_projection_bound_is_flagged(valve, values, expected):
    problems = calibration_problems(_with(valve, **values))
    assert len(problems) == 1 and problems[0].startswith(expected)


def test_a_value_just_off_the_bound_is_not_flagged():
    assert calibration_problems(_with(1, d_n=2.0 - 2 * BOUND_TOLERANCE, b0=-1.0 + 2 * BOUND_TOLERANCE)) == []


def test_the_bounds_are_those_the_calibration_was_learned_under():
    # a calibration records its settings: d_max = 1.5 there makes 1.5 V the bound, not the default 2 V
    ctrl = AdaptiveController(settings=ApcSettings(d_max=1.5))
    ctrl.set_deadband(1, 1.5, 0.4, 0.0)
    cal = ctrl.calibration()
    assert "d_max = 1.5 V" in calibration_problems(cal)[0]
    assert calibration_problems(cal, ApcSettings(d_max=1.8)) == []  # explicit settings win


def test_a_limit_cycling_final_force_error_is_flagged():
    cal = _learned().calibration()
    limit = RUNAWAY_FORCE_ERROR_SHARE * 67.5
    assert calibration_problems(cal, None, (0.9 * limit, 0.9 * limit), 67.5) == []
    problems = calibration_problems(cal, None, (0.9 * limit, 1.1 * limit), 67.5)
    assert len(problems) == 1 and problems[0].startswith("valve2 (rod chamber): RMS force error")
    assert calibration_problems(cal, None, (float("nan"), float("nan")), 67.5) == []  # no samples: no verdict
    assert calibration_problems(cal, None, (1e3, 1e3), None) == []  # no amplitude: no verdict


def test_the_message_names_the_value_the_causes_and_the_remedy():
    problems = calibration_problems(_with(1, d_n=2.0, d_p=2.0))
    msg = unconverged_message(problems)
    assert "\n" not in msg and "valve1 (base chamber) d_n = 2.000 V" in msg and "(and 1 more)" in msg
    for words in ("long lines", "slow spool", "leaky valve", "g_f", "--gains", "pneuservo tune", "docs/tuning.md"):
        assert words in msg


def test_rejected_values_go_beside_the_file_under_a_name_that_says_so(tmp_path):
    assert rejected_path(tmp_path / "rig" / "deadband.toml") == tmp_path / "rig" / "deadband.rejected.toml"
    assert rejected_path("cal") == rejected_path("cal").with_name("cal.rejected.toml")
