"""params.check_number and check_flag (and check_count's field wording): a value of the right kind in its
range, or one line naming the field or option, the value and what is allowed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuservo.params import ParameterError, check_count, check_flag, check_number


@pytest.mark.parametrize("value", [0, 1, 0.25, 1.0, np.float64(0.5), np.int64(1), np.float32(0.75)])
def test_a_number_in_a_closed_range_is_returned_as_a_float(value):
    got = check_number("gain", value, 0, 1)
    assert got == float(value) and type(got) is float


@pytest.mark.parametrize("value", [True, False, np.bool_(True), "0.5", None, [0.5], 1j])
def test_what_is_not_a_real_number_is_refused_naming_the_range(value):
    with pytest.raises(ParameterError) as err:
        check_number("gain", value, 0, 1, "N/m")
    assert str(err.value) == f"gain = {value!r}: expected a number in [0, 1] N/m"


@pytest.mark.parametrize("text, shown", [("2024-01-01", "2024-01-01"), ("2024-01-01T08:30:00", "2024-01-01T08:30:00"),
                                         ("08:30:00", "08:30:00")])
def test_a_toml_date_is_shown_in_iso_8601_not_as_a_python_repr(tmp_path, text, shown):
    from pneuservo.plant import load_rig

    f = tmp_path / "rig.toml"
    f.write_text(f"[supply]\npressure = {text}\n")
    with pytest.raises(ParameterError) as err:
        load_rig(f)
    assert str(err.value).endswith(f"rig.supply.pressure = {shown}: expected a number")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, np.float64("nan")])
def test_nan_and_infinity_are_refused_even_in_an_unbounded_range(value):
    with pytest.raises(ParameterError) as err:
        check_number("offset", value, -math.inf, math.inf, "m")
    assert str(err.value) == f"offset = {value!r} m: must be a finite number in (-inf, inf)"


@pytest.mark.parametrize("lo_open, hi_open, value, ok", [
    (False, False, 0.0, True), (False, False, 2.0, True),
    (True, False, 0.0, False), (True, False, 1e-300, True),
    (False, True, 2.0, False), (False, True, 1.999999, True),
    (True, True, 0.0, False), (True, True, 2.0, False),
    (False, False, -1e-12, False), (False, False, 2.000001, False),
])
def test_each_bound_is_closed_unless_asked_open(lo_open, hi_open, value, ok):
    allowed = f"{'(' if lo_open else '['}0, 2{')' if hi_open else ']'}"
    if ok:
        assert check_number("dt", value, 0.0, 2.0, "s", lo_open=lo_open, hi_open=hi_open) == value
    else:
        with pytest.raises(ParameterError) as err:
            check_number("dt", value, 0.0, 2.0, "s", lo_open=lo_open, hi_open=hi_open)
        assert str(err.value) == f"dt = {value!r} s: allowed range is {allowed}"


def test_an_option_is_worded_as_typed_with_the_unit_after_the_range():
    with pytest.raises(ParameterError) as err:
        check_number("hil run --timeout", 20, 0.01, 10, "s")
    assert str(err.value) == "hil run --timeout 20: allowed range is [0.01, 10] s"


def test_a_dimensionless_unit_is_not_printed():
    with pytest.raises(ParameterError) as err:
        check_number("ratio", 3, 0, 1, "-")
    assert str(err.value) == "ratio = 3: allowed range is [0, 1]"


@pytest.mark.parametrize("value", [True, False, np.bool_(False)])
def test_a_flag_is_returned_as_a_bool(value):
    got = check_flag("blocked", value)
    assert got is bool(value)


@pytest.mark.parametrize("value", [0, 1, 1.0, "true", "no", "", None, np.int64(1)])
def test_a_flag_is_true_or_false_only(value):
    with pytest.raises(ParameterError) as err:
        check_flag("log.blocked", value)
    assert str(err.value) == f"log.blocked = {value!r}: expected true or false"


def test_a_flag_option_is_worded_as_typed():
    with pytest.raises(ParameterError) as err:
        check_flag("run --force", "yes")
    assert str(err.value) == "run --force 'yes': expected true or false"


def test_a_count_field_reads_as_an_assignment_and_may_have_no_upper_bound():
    assert check_count("rigs", 10**9, 1, math.inf) == 10**9
    with pytest.raises(ParameterError) as err:
        check_count("rigs", 0, 1, math.inf)
    assert str(err.value) == "rigs = 0: allowed range is [1, inf)"
    with pytest.raises(ParameterError) as err:
        check_count("delay", 2.5, 0, 8, "control periods")
    assert str(err.value) == "delay = 2.5 control periods: allowed range is [0, 8]"


def test_a_long_value_is_cut_to_one_short_line():
    with pytest.raises(ParameterError) as err:
        check_number("gain", "x" * 500, 0, 1)
    assert len(str(err.value)) < 120 and "\n" not in str(err.value)


def test_check_distinct_targets_names_the_two_signals_and_the_target():
    from pneuservo.params import check_distinct_targets

    check_distinct_targets({"x": "a", "p1": "b"}, "map:", "column ")  # distinct: nothing raised
    with pytest.raises(ParameterError, match=r"^map: x and p1 both name column 'a'; each signal needs its own column$"):
        check_distinct_targets({"x": "a", "p1": "a"}, "map:", "column ")
    with pytest.raises(ParameterError, match=r"both name 'v'; each signal needs its own variable$"):
        check_distinct_targets({"x": "v", "u1": "v"}, "m.fmu: [variables]", "")


def test_a_byte_order_mark_is_dropped_and_a_bad_byte_after_it_named_at_its_offset_in_the_file(tmp_path):
    from pneuservo.params import read_user_text

    f = tmp_path / "rig.toml"
    f.write_bytes(b"\xef\xbb\xbfab\xff")
    with pytest.raises(ParameterError, match=r"not UTF-8 text \(at byte offset 5\)"):
        read_user_text(f, "rig file", "rig.toml")
    f.write_bytes(b"\xef\xbb\xbf[supply]\n")
    assert read_user_text(f, "rig file", "rig.toml") == "[supply]\n"
