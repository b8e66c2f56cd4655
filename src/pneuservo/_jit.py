"""The few Numba compile-option sets of pneuservo, in one place (docs/performance.md, "Compile options").

* :data:`kernel` — a compiled entry point that allocates nothing: it reads and writes the
  caller's arrays and returns scalars or tuples of scalars;
* :data:`inline` — a helper of such kernels, inlined by LLVM (``forceinline``: typed and
  compiled once, its machine code inlined into each caller);
* :data:`inline_ir` — a small helper copied into its callers before they are typed (Numba-IR
  inlining, ``inline="always"``): no compilation of its own. Each Numba compilation costs
  ≈ 35 ms beyond its body (typing set-up, lowering, wrappers, LLVM passes, machine code,
  cache entry); a small helper retyped in a caller costs a few ms, a large one called from
  several places more than that, so those stay :data:`inline` (docs/performance.md,
  "Compile time");
* :data:`allocating` — a kernel that allocates (scratch arrays, array results): it needs
  Numba's reference counting; :data:`allocating_nogil` the same, releasing Python's global
  interpreter lock while it runs, for kernels called from several threads at once (the
  replays of ``identify``, ``identify/replay.py``);
* :data:`simd_kernel` / :data:`simd_inline` — as :data:`kernel` / :data:`inline` without
  bounds checks, for the vectorised batch kernel (a bounds check stops LLVM's vectoriser);
  ``simd_inline`` is for generated source, which cannot be cached.

:func:`fma` is the fused multiply-add ``a·b + c`` rounded once, written where the plant's
RK4 substep waits on a product and a sum in a row (docs/performance.md). It is explicit
rather than a compiler option (``fastmath={"contract"}``): the compiler fuses only inside
one basic block, so a branchy scalar run and the if-converted vectorised block would fuse
differently and stop being bit-identical; an explicit ``fma`` is the same operation in both.

Every set uses ``error_model="numpy"`` (a zero divisor gives inf or NaN instead of raising;
callers validate their divisors, and the runs check for non-finite states) and all but
:data:`allocating` the private Numba option ``_nrt=False``: without it each inlined helper
brackets its array uses with reference-count calls, opaque to LLVM, after which every
parameter is reloaded (≈ 80 ns of a 170 ns controller step, docs/performance.md).
``_nrt`` is private, so :func:`check_private_options` verifies at import that the installed
Numba still has it (pyproject.toml bounds numba to the versions checked). Importing this
module also removes cached kernels of pneuservo's own that are stale (:mod:`pneuservo._numba_cache`).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numba
from numba import types
from numba.extending import intrinsic, overload

from . import _numba_cache

__all__ = ["kernel", "inline", "inline_ir", "allocating", "allocating_nogil", "simd_kernel", "simd_inline", "wide_vectors", "fma",
           "check_private_options", "python_function"]


def check_private_options() -> None:
    """Raise ImportError if the installed Numba lacks the private ``_nrt`` option pneuservo relies on."""
    from numba.core.cpu import CPUTargetOptions

    if not hasattr(CPUTargetOptions, "_nrt"):
        raise ImportError(
            f"numba {numba.__version__} has no '_nrt' compile option; pneuservo's kernels need it "
            "(install a numba version allowed by pneuservo's pyproject.toml)"
        )


check_private_options()
_numba_cache.remove_stale()  # before the first cached kernel of the package loads

@intrinsic
def wide_vectors(typingctx):
    """Called first in a kernel: LLVM may vectorise that function with the widest registers the
    CPU has (on AVX-512, 8 doubles instead of the 4 it prefers by default). A code-generation
    hint only: each lane computes the same IEEE operations (the vectorised batch block,
    docs/performance.md)."""

    def codegen(context, builder, signature, args):
        # string attributes (llvmlite checks only the names it knows; LLVM reads these)
        for attribute in ('"prefer-vector-width"="512"', '"min-legal-vector-width"="512"'):
            set.add(builder.function.attributes, attribute)
        return context.get_dummy_value()

    return types.none(), codegen


def python_function(compiled):
    """The Python function a compiled kernel was made from (the kernel itself when Numba's JIT
    is off, ``NUMBA_DISABLE_JIT=1``): for callers that want Python's numbers and arrays."""
    return getattr(compiled, "py_func", compiled)


def fma(a: float, b: float, c: float) -> float:
    """``a·b + c`` with one rounding (IEEE 754 fusedMultiplyAdd); compiled kernels get the
    CPU's instruction (LLVM ``llvm.fma``), Python callers the same value computed exactly."""
    a, b, c = float(a), float(b), float(c)
    if not (math.isfinite(a) and math.isfinite(b)):
        return a * b + c  # an infinite or NaN product: IEEE's inf/NaN rules, nothing to round
    if not math.isfinite(c):
        return c  # a finite exact product does not change an infinite or NaN c (a·b may overflow)
    exact = Fraction(a) * Fraction(b) + Fraction(c)
    if exact == 0:
        # IEEE 754 §6.3: an exact zero sum is −0 only if both addends are −0 (a·b is a signed
        # zero only if a or b is zero); otherwise +0 (round to nearest)
        negative = (a == 0.0 or b == 0.0) and c == 0.0 and (math.copysign(1.0, a) * math.copysign(1.0, b) < 0.0
                                                             and math.copysign(1.0, c) < 0.0)
        return -0.0 if negative else 0.0
    try:
        return float(exact)  # rounded once, to nearest
    except OverflowError:  # beyond the largest double after rounding: ±inf, as the instruction gives
        return math.inf if exact > 0 else -math.inf


@intrinsic
def _fma_f64(typingctx, a, b, c):
    if not all(isinstance(t, types.Float) for t in (a, b, c)):
        return None
    sig = types.float64(a, b, c)

    def codegen(context, builder, signature, args):
        x, y, z = (context.cast(builder, v, t, types.float64) for v, t in zip(args, signature.args))
        return builder.fma(x, y, z)

    return sig, codegen


@overload(fma, inline="always")
def _fma_overload(a, b, c):
    if all(isinstance(t, types.Float) for t in (a, b, c)):
        return lambda a, b, c: _fma_f64(a, b, c)
    if all(isinstance(t, (types.Float, types.Integer)) for t in (a, b, c)):
        return lambda a, b, c: _fma_f64(float(a), float(b), float(c))
    return None


kernel = numba.njit(cache=True, error_model="numpy", _nrt=False)
inline = numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
inline_ir = numba.njit(cache=True, inline="always", error_model="numpy", _nrt=False)
allocating = numba.njit(cache=True, error_model="numpy")
allocating_nogil = numba.njit(cache=True, error_model="numpy", nogil=True)
simd_kernel = numba.njit(cache=True, error_model="numpy", _nrt=False, boundscheck=False)
simd_inline = numba.njit(cache=False, forceinline=True, error_model="numpy", _nrt=False, boundscheck=False)
