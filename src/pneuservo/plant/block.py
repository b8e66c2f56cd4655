"""A block of rigs advanced together, vectorised across rigs (SIMD).

:data:`LANES` rigs — one per closed-loop run of a batch — keep their state, inputs and
parameters in one flat float64 array in *structure-of-arrays* order: row ``r`` holds
quantity ``r`` of every rig, so lane ``j``'s value is at ``r * LANES + j``
(:func:`lane_rows`). :func:`block_substep` advances every lane by one RK4 substep with
the single-rig step :func:`~pneuservo.plant.rig._rk4_tuple` (the same plant equations,
written once); because every row sits at a constant offset, LLVM turns the loop over
lanes into SIMD instructions (4 lanes per AVX2 instruction). Each lane's arithmetic is
the scalar one, operation for operation, so a block reproduces single runs bit for bit.

Two plant options would put a libm call in the lane loop and stop the vectoriser:
a subsonic index m ≠ 0.5 (``pow`` instead of ``sqrt``) and a Stribeck peak
(``exp``). The loaders substitute the constants those parameters equal in a block
(m = 0.5, F_s = F_c), so LLVM deletes the two branches at compile time;
:func:`block_incompatibility` says when a rig cannot join a block (the batch then runs
it alone). Measured speed: docs/performance.md.
"""

from __future__ import annotations

import numpy as np

from .._jit import simd_inline, simd_kernel
from ..layouts import N_INPUT, N_STATE
from .rig import _rk4_tuple
from .rig_params import N_PARAM, RigParam
from .valve import ValveParam

__all__ = ["LANES", "ROW_STATE", "ROW_INPUT", "ROW_PARAM", "N_ROWS", "BLOCK_SIZE", "lane_rows",
           "block_incompatibility", "block_substep"]

#: rigs per block: two AVX2 vectors of 4 doubles (more lanes only add register spills)
LANES = 8
ROW_STATE = 0  #: first row of the state (layout layouts.RigState)
ROW_INPUT = N_STATE  #: first row of the inputs (layout layouts.RigInputIndex)
ROW_PARAM = N_STATE + N_INPUT  #: first row of the packed parameters (layout rig_params.RigParamIndex)
N_ROWS = ROW_PARAM + N_PARAM
#: floats in one block
BLOCK_SIZE = N_ROWS * LANES

# parameters a block holds at fixed values (row in the parameter vector → expression)
_M1 = RigParam.VALVE1 + ValveParam.M
_M2 = RigParam.VALVE2 + ValveParam.M
_FIXED_PARAMS = {_M1: "0.5", _M2: "0.5", RigParam.F_STATIC: f"W[j + {(ROW_PARAM + RigParam.F_COULOMB) * LANES}]"}


def lane_rows(row0: int, n: int, lane: int) -> slice:
    """The slice of a block holding rows ``row0`` … ``row0 + n - 1`` of lane ``lane``."""
    return slice(row0 * LANES + lane, (row0 + n) * LANES, LANES)


def block_incompatibility(plant_p: np.ndarray) -> str | None:
    """Why a rig (packed parameters) cannot run in a block, or None if it can."""
    for name, row in (("valve_base", _M1), ("valve_rod", _M2)):
        if plant_p[row] != 0.5:
            return f"{name}.subsonic_index = {plant_p[row]:g} (blocks need 0.5)"
    if plant_p[RigParam.F_STATIC] != plant_p[RigParam.F_COULOMB]:
        return "mechanics.static_friction != coulomb_friction (blocks have no Stribeck peak)"
    return None


def _tuple_loader(name: str, row0: int, n: int, fixed: dict[int, str] | None = None):
    """A compiled ``f(W, j)`` returning rows row0 … row0+n-1 of lane j as a tuple.

    Written out element by element (generated source) so that every load is at a
    constant offset from ``W + j``: the form LLVM's loop vectoriser needs. A strided view
    (``W[row0 * LANES + j::LANES]``) or Numba's ``to_fixed_tuple`` would load through a
    computed index and leave the lane loop scalar.
    """
    fixed = fixed or {}
    items = ", ".join(fixed.get(i, f"W[j + {(row0 + i) * LANES}]") for i in range(n))
    source = f"def {name}(W, j):\n    return ({items},)\n"
    namespace: dict = {}
    exec(compile(source, f"<pneuservo.plant.block.{name}>", "exec"), namespace)  # noqa: S102 - our own template
    return simd_inline(namespace[name])


_load_state = _tuple_loader("_load_state", ROW_STATE, N_STATE)
_load_inputs = _tuple_loader("_load_inputs", ROW_INPUT, N_INPUT)
_load_params = _tuple_loader("_load_params", ROW_PARAM, N_PARAM, _FIXED_PARAMS)


@simd_kernel
def block_substep(W, h):
    """Advance every lane of the block ``W`` (float64[BLOCK_SIZE]) by one RK4 substep of h s."""
    for j in range(LANES):
        xn = _rk4_tuple(_load_state(W, j), _load_inputs(W, j), _load_params(W, j), h)
        W[j] = xn[0]
        W[j + LANES] = xn[1]
        W[j + 2 * LANES] = xn[2]
        W[j + 3 * LANES] = xn[3]
        W[j + 4 * LANES] = xn[4]
        W[j + 5 * LANES] = xn[5]
        W[j + 6 * LANES] = xn[6]
        W[j + 7 * LANES] = xn[7]
        W[j + 8 * LANES] = xn[8]
        W[j + 9 * LANES] = xn[9]
