"""The few Numba compile-option sets of pneuservo, in one place (docs/performance.md, "Compile options").

* :data:`kernel` — a compiled entry point that allocates nothing: it reads and writes the
  caller's arrays and returns scalars or tuples of scalars;
* :data:`inline` — a helper of such kernels, inlined by LLVM (``forceinline``: typed and
  compiled once, its machine code inlined into each caller);
* :data:`allocating` — a kernel that allocates (scratch arrays, array results): it needs
  Numba's reference counting;
* :data:`simd_kernel` / :data:`simd_inline` — as :data:`kernel` / :data:`inline` without
  bounds checks, for the vectorised batch kernel (a bounds check stops LLVM's vectoriser);
  ``simd_inline`` is for generated source, which cannot be cached.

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

import numba

from . import _numba_cache

__all__ = ["kernel", "inline", "allocating", "simd_kernel", "simd_inline", "check_private_options"]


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

kernel = numba.njit(cache=True, error_model="numpy", _nrt=False)
inline = numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
allocating = numba.njit(cache=True, error_model="numpy")
simd_kernel = numba.njit(cache=True, error_model="numpy", _nrt=False, boundscheck=False)
simd_inline = numba.njit(cache=False, forceinline=True, error_model="numpy", _nrt=False, boundscheck=False)
