"""The fused multiply-add of pneuservo._jit: one rounding, the same in compiled kernels and in Python."""

import math

import numba
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pneuservo._jit import fma


@numba.njit
def _compiled(a, b, c):
    return fma(a, b, c)


@numba.njit
def _compiled_loop(a, b, c, out):
    # a loop LLVM may vectorise: each lane must still be the fused operation
    for i in range(a.shape[0]):
        out[i] = fma(a[i], b[i], c[i])


def test_one_rounding_not_two():
    # 0.1 · 10 is 1 + 2⁻⁵⁴ exactly; rounded first it is 1.0 and the sum 0
    assert 0.1 * 10.0 - 1.0 == 0.0
    assert fma(0.1, 10.0, -1.0) == 2.0**-54  # 5.55e-17: the exact product minus 1
    assert _compiled(0.1, 10.0, -1.0) == fma(0.1, 10.0, -1.0)


finite = st.floats(min_value=-1e150, max_value=1e150, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(finite, finite, finite)
def test_compiled_equals_the_exact_python_value(a, b, c):
    assert _compiled(a, b, c) == fma(a, b, c)


def _same(x, y):
    """Equal as IEEE values, signed zeros told apart, any NaN equal to any NaN."""
    return (math.isnan(x) and math.isnan(y)) or (x == y and math.copysign(1.0, x) == math.copysign(1.0, y))


@settings(max_examples=1500, deadline=None)
@given(st.floats(), st.floats(), st.floats())
def test_compiled_equals_python_for_any_doubles(a, b, c):
    # every double: signed zeros, subnormals, overflow to ±inf, infinities, NaN
    assert _same(_compiled(a, b, c), fma(a, b, c)), (a, b, c)


def test_signed_zeros_an_infinite_addend_and_overflow():
    # an exact zero keeps the sign only when both addends are −0; c = ±inf wins over a finite
    # product that overflows in floating point; an exact result beyond the doubles is ±inf
    cases = [((-0.0, 1.0, -0.0), -0.0), ((-0.0, -1.0, -0.0), 0.0), ((1.0, -1.0, 1.0), 0.0),
             ((1e300, 1e300, -math.inf), -math.inf), ((-1e300, 1e300, math.inf), math.inf),
             ((1e308, 10.0, 0.0), math.inf), ((-1e308, 10.0, 0.0), -math.inf)]
    for args, expected in cases:
        assert _same(fma(*args), expected) and _same(_compiled(*args), expected), args


def test_vectorised_lanes_equal_scalar_calls():
    rng = np.random.default_rng(3)
    a, b, c = (rng.standard_normal(1003) * 10.0 ** rng.integers(-8, 8, 1003) for _ in range(3))
    out = np.empty_like(a)
    _compiled_loop(a, b, c, out)
    assert all(out[i] == fma(a[i], b[i], c[i]) for i in range(a.shape[0]))


def test_integers_and_non_finite_values():
    assert _compiled(2, 3, 1.0) == 7.0
    assert math.isnan(fma(math.inf, 0.0, 1.0)) and math.isnan(_compiled(math.inf, 0.0, 1.0))
    assert fma(math.inf, 2.0, 1.0) == math.inf == _compiled(math.inf, 2.0, 1.0)
