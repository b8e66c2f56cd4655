"""Which fields a fit changes: the --start file's keys, --fit and --fix (identify/fields.py, fit_fields)."""

import pytest

from pneuservo.identify.fields import DEFAULT_FIELDS, EXTENDED_FIELDS, fit_fields, rig_file_keys
from pneuservo.params import ParameterError


def test_rig_file_keys_flatten_the_tables():
    data = {"control_period": 0.001, "mechanics": {"moving_mass": 0.25, "payload_mass": 0.1},
            "cylinder": {"bore": 0.032}}
    assert rig_file_keys(data) == {"control_period", "mechanics.moving_mass", "mechanics.payload_mass", "cylinder.bore"}


def test_fields_the_start_file_sets_are_held_and_say_why():
    choice = fit_fields({"mechanics.moving_mass", "cylinder.dead_volume_rod", "cylinder.bore"})
    assert choice.fit == tuple(f for f in DEFAULT_FIELDS if f not in ("mechanics.moving_mass", "cylinder.dead_volume_rod"))
    assert choice.held == {"mechanics.moving_mass": "given in --start", "cylinder.dead_volume_rod": "given in --start"}
    assert choice.extension == EXTENDED_FIELDS


def test_fit_beats_the_start_file_and_fix_removes():
    choice = fit_fields({"mechanics.moving_mass"}, fit=["mechanics.moving_mass", "valve_base.overlap_positive"])
    assert choice.fit == ("mechanics.moving_mass", "valve_base.overlap_positive")
    assert choice.held["valve_rod.sonic_conductance"] == "not named in --fit"
    choice = fit_fields(set(), fix=["mechanics.coulomb_friction", "valve_rod.critical_ratio", "gas.gas_constant"])
    assert "mechanics.coulomb_friction" not in choice.fit and len(choice.fit) == len(DEFAULT_FIELDS) - 1
    assert choice.held == {"mechanics.coulomb_friction": "--fix", "valve_rod.critical_ratio": "--fix",
                           "gas.gas_constant": "--fix"}
    assert "valve_rod.critical_ratio" not in choice.extension and len(choice.extension) == len(EXTENDED_FIELDS) - 1


def test_the_extended_structure_never_frees_a_field_the_user_gave():
    choice = fit_fields({"valve_base.critical_ratio", "valve_rod.natural_frequency"})
    assert choice.held == {"valve_base.critical_ratio": "given in --start", "valve_rod.natural_frequency": "given in --start"}
    assert set(choice.extension) == set(EXTENDED_FIELDS) - set(choice.held)
    # unless --fit names it: then it is fitted in every structure
    choice = fit_fields({"valve_base.critical_ratio"}, fit=["valve_base.critical_ratio"])
    assert choice.fit == ("valve_base.critical_ratio",) and "valve_base.critical_ratio" not in choice.extension


def test_bad_choices_are_one_line_errors():
    with pytest.raises(ParameterError, match=r"^--fix valve_base\.overlap: not a rig field; .*valve_base\.overlap_positive"):
        fit_fields(set(), fix=["valve_base.overlap"])
    with pytest.raises(ParameterError, match=r"^--fix mechanics\.moving_mass: also named by --fit"):
        fit_fields(set(), fit=["mechanics.moving_mass"], fix=["mechanics.moving_mass"])
    with pytest.raises(ParameterError, match="nothing left to fit.*--fit FIELD"):
        fit_fields(set(DEFAULT_FIELDS[:5]), fix=list(DEFAULT_FIELDS[5:]))


def test_a_complete_rig_file_is_a_starting_point_that_holds_nothing():
    # a saved or fitted rig sets every field: it says where to start, not what was measured
    everything = set(DEFAULT_FIELDS) | {"cylinder.bore", "mechanics.payload_mass"}
    choice = fit_fields(everything)
    assert choice.fit == DEFAULT_FIELDS and not any(why == "given in --start" for why in choice.held.values())
    assert fit_fields(everything, fix=["mechanics.moving_mass"]).held["mechanics.moving_mass"] == "--fix"
