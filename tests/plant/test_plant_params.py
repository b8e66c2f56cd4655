"""Rig parameters: validation, packing, TOML round trip, clear errors."""

import dataclasses
import math

import numpy as np
import pytest

from pneuservo.files import OutputExistsError
from pneuservo.params import ParameterError
from pneuservo.plant import (
    N_PARAM,
    CylinderParams,
    RigParam,
    RigParams,
    SupplyParams,
    ValveParams,
    default_rig,
    load_rig,
    load_rigs,
    save_rig,
    save_rigs,
    supply_pressure_series,
)
from pneuservo.plant.valve import N_VALVE_PARAM, ValveParam


def test_default_rig_is_the_papers_hardware():
    rp = default_rig()
    assert rp == RigParams()
    assert rp.supply.pressure == 620e3
    assert rp.substep == pytest.approx(1e-4)
    # the overlaps that make the calibration learn paper Eq. 32 (docs/plant.md, "Valve overlaps")
    assert (rp.valve_base.overlap_negative, rp.valve_base.overlap_positive) == (0.436, 0.295)
    assert (rp.valve_rod.overlap_negative, rp.valve_rod.overlap_positive) == (0.336, 0.452)
    assert rp.cylinder.area_base == pytest.approx(math.pi / 4 * 0.026988**2)


def test_pack_layout():
    rp = default_rig()
    p = rp.pack()
    assert p.shape == (N_PARAM,) and np.all(np.isfinite(p))
    assert RigParam.VALVE2 == RigParam.VALVE1 + N_VALVE_PARAM
    assert p[RigParam.VALVE2 + ValveParam.OVL_POS] == 0.452 and p[RigParam.VALVE1 + ValveParam.OVL_POS] == 0.295
    assert p[RigParam.A1] == rp.cylinder.area_base and p[RigParam.MASS] == 0.1


@pytest.mark.parametrize(
    "make,field",
    [
        (lambda: CylinderParams(bore=-0.01), "bore"),
        (lambda: CylinderParams(stroke=0.0), "stroke"),
        (lambda: CylinderParams(stroke=-1.0), "stroke"),
        (lambda: CylinderParams(dead_volume_base=float("nan")), "dead_volume_base"),
        (lambda: ValveParams(critical_ratio=1.0), "critical_ratio"),
        (lambda: ValveParams(critical_ratio=0.0), "critical_ratio"),
        (lambda: ValveParams(critical_ratio=1.2), "critical_ratio"),
        (lambda: ValveParams(sonic_conductance=-1e-8), "sonic_conductance"),
        (lambda: ValveParams(laminar_ratio=0.3), "laminar_ratio"),
        (lambda: SupplyParams(pressure=90e3), "pressure"),
        (lambda: SupplyParams(pressure=float("nan")), "pressure"),
        (lambda: ValveParams(damping_ratio=float("nan")), "damping_ratio"),
    ],
)
def test_bad_parameters_name_the_field(make, field):
    with pytest.raises(ParameterError, match=field):
        make()


def test_blocked_position_outside_stroke():
    rp = default_rig()
    with pytest.raises(ParameterError, match="blocked_position"):
        dataclasses.replace(rp, mechanics=dataclasses.replace(rp.mechanics, blocked_position=0.06))


def test_toml_round_trip(tmp_path):
    rp = dataclasses.replace(default_rig(), valve_rod=ValveParams(overlap_negative=0.3), substeps=20)
    path = save_rig(rp, tmp_path / "rig.toml")
    assert load_rig(path) == rp
    with pytest.raises(OutputExistsError):
        save_rig(rp, path)
    save_rig(default_rig(), path, overwrite=True)
    assert load_rig(path) == default_rig()


def test_several_rigs_round_trip_in_order_and_a_bad_one_is_named_by_its_place(tmp_path):
    rigs = (default_rig(), dataclasses.replace(default_rig(), valve_rod=ValveParams(overlap_negative=0.3)))
    path = save_rigs(rigs, tmp_path / "rigs.toml")
    assert load_rigs(path) == rigs
    with pytest.raises(OutputExistsError):
        save_rigs(rigs, path)
    path.write_text(path.read_text() + "\n[[rig]]\n[rig.cylinder]\nstroke = -0.05\n")
    with pytest.raises(ParameterError, match=r"rigs\.toml.*rig\[2\]\.cylinder\.stroke"):
        load_rigs(path)
    (tmp_path / "flat.toml").write_text("rig = 3\n")
    with pytest.raises(ParameterError, match=r"flat\.toml: 'rig' must be an array of rig tables"):
        load_rigs(tmp_path / "flat.toml")


def test_partial_toml_takes_defaults(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('[supply]\npressure = 500e3\n[mechanics]\norientation = "rod_up"\npayload_mass = 1.723\n')
    rp = load_rig(f)
    assert rp.supply.pressure == 500e3 and rp.mechanics.orientation.value == "rod_up"
    assert rp.cylinder == CylinderParams()


def test_partial_valve_table_keeps_that_valves_own_defaults(tmp_path):
    # the rod-side valve has its own overlaps (rig_params._rod_valve); a file that sets only its
    # flow capacity must not reset them to the base valve's
    f = tmp_path / "r.toml"
    f.write_text("[valve_rod]\nsonic_conductance = 2e-8\n")
    rp = load_rig(f)
    assert rp.valve_rod.sonic_conductance == 2e-8
    assert (rp.valve_rod.overlap_negative, rp.valve_rod.overlap_positive) == (
        default_rig().valve_rod.overlap_negative, default_rig().valve_rod.overlap_positive)
    assert rp.valve_rod.overlap_negative != rp.valve_base.overlap_negative


@pytest.mark.parametrize(
    "text,needle",
    [
        ("[valve_base]\ncritical_ratio = 1.5\n", r"valve_base.*critical_ratio"),
        ("[cylinder]\nstroke = -0.05\n", "stroke"),
        ("[cylinder]\nbore = 'big'\n", "cylinder.bore"),
        ("[cylinder]\nbroe = 0.02\n", "broe"),
        ("[supply]\npressure = 50e3\n", "pressure"),
        ("[mechanics]\norientation = 'sideways'\n", "orientation"),
        ("[cylinder\nbore = 1\n", "invalid TOML"),
    ],
)
def test_bad_toml_names_field_value_and_range(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParameterError, match=needle) as info:
        load_rig(f)
    assert "bad.toml" in str(info.value)


def test_bad_toml_message_has_value_and_range(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[valve_base]\ncritical_ratio = 1.5\n")
    with pytest.raises(ParameterError, match=r"1\.5.*\(0, 1\)"):
        load_rig(f)


def test_missing_file():
    with pytest.raises(ParameterError, match="no such rig file"):
        load_rig("/nonexistent/rig.toml")


def test_supply_series():
    sup = SupplyParams(ripple_amplitude=10e3, ripple_frequency=5.0)
    t = np.arange(0, 0.2, 1e-3)
    ps = supply_pressure_series(sup, t)
    assert ps.max() == pytest.approx(630e3, rel=1e-4) and ps.min() == pytest.approx(610e3, rel=1e-4)
