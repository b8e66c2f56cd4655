"""params.check_count: a whole number in a closed range, or one line naming the option, the value and the range."""

from __future__ import annotations

import numpy as np
import pytest

from pneuservo.params import ParameterError, check_count


@pytest.mark.parametrize("value", [1, 7, 10, np.int64(3)])
def test_a_count_in_range_is_returned_as_an_int(value):
    got = check_count("--n", value, 1, 10)
    assert got == int(value) and type(got) is int


@pytest.mark.parametrize("value", [0, 11, True, False, 2.0, "3", None, np.bool_(True)])
def test_anything_else_names_the_option_the_value_and_the_range(value):
    with pytest.raises(ParameterError) as err:
        check_count("serve --n", value, 1, 10, "periods")
    assert str(err.value) == f"serve --n {value!r}: allowed range is [1, 10] periods"
