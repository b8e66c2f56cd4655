"""A block of rigs advanced together, vectorised across rigs (SIMD).

:data:`LANES` rigs — one per closed-loop run of a batch — keep their state, inputs and
parameters in one flat float64 array in *structure-of-arrays* order: row ``r`` holds
quantity ``r`` of every rig, so lane ``j``'s value is at ``r * LANES + j``
(:func:`lane_rows`). :func:`block_substep` advances every lane by one RK4 substep with
the single-rig step :func:`~pneuservo.plant.rig._rk4_tuple` (the same plant equations,
written once); because every row sits at a constant offset, LLVM turns the loop over
lanes into SIMD instructions (4 lanes per AVX2 instruction). Each lane's arithmetic is
the scalar one, operation for operation, so a block reproduces single runs bit for bit.

:func:`block_advance` does the same for a whole control sample and runs each lane's
anti-alias filters (the sensors' biquads, :func:`pneuservo.dsp.biquad_step`) after every
substep in the same vectorised loop, their memories and coefficients held as rows too.

Three options would put a libm call in the lane loop and stop the vectoriser: a
subsonic index m ≠ 0.5 (``pow`` instead of ``sqrt``), a Stribeck peak (``exp``) and a
potentiometer bow (``sin``). The loaders substitute the constants those parameters equal
in a block (m = 0.5, F_s = F_c, no bow), so LLVM deletes the branches at compile time;
:func:`block_incompatibility` says when a rig cannot join a block (the batch then runs
it alone). Measured speed: docs/performance.md.
"""

from __future__ import annotations

import numpy as np

from .._jit import simd_inline, simd_kernel, wide_vectors
from ..dsp import biquad_step
from ..layouts import N_INPUT, N_STATE
from .rig import _rk4_tuple
from .rig_params import N_PARAM, RigParam
from .sensors import SensorParam, SensorState
from .valve import ValveParam

__all__ = ["LANES", "ROW_STATE", "ROW_INPUT", "ROW_PARAM", "ROW_FILTER", "N_FILTER", "ROW_FILTER_COEF", "N_FILTER_COEF",
           "FILTER_COEFS", "N_ROWS", "BLOCK_SIZE", "lane_rows", "block_incompatibility", "block_substep",
           "block_advance"]

#: rigs per block: one AVX-512 vector (two AVX2 vectors) of 8 doubles
LANES = 8
ROW_STATE = 0  #: first row of the state (layout layouts.RigState)
ROW_INPUT = N_STATE  #: first row of the inputs (layout layouts.RigInputIndex)
ROW_PARAM = N_STATE + N_INPUT  #: first row of the packed parameters (layout rig_params.RigParamIndex)
#: first row of the anti-alias filters' memories and outputs: sensor state X_W1 … P2_Y
ROW_FILTER = ROW_PARAM + N_PARAM
N_FILTER = SensorState.P2_Y + 1
#: first row of the anti-alias biquad's coefficients (the sensor parameters FILTER_COEFS)
ROW_FILTER_COEF = ROW_FILTER + N_FILTER
FILTER_COEFS = (SensorParam.B0, SensorParam.B1, SensorParam.B2, SensorParam.A1, SensorParam.A2)
N_FILTER_COEF = len(FILTER_COEFS)
N_ROWS = ROW_FILTER_COEF + N_FILTER_COEF
#: floats in one block
BLOCK_SIZE = N_ROWS * LANES

# parameters a block holds at fixed values (row in the parameter vector → expression)
_M1 = RigParam.VALVE1 + ValveParam.M
_M2 = RigParam.VALVE2 + ValveParam.M
# ... and linear openings (the opening shape's work drops out of the compiled block)
_S1 = RigParam.VALVE1 + ValveParam.SHAPE
_S2 = RigParam.VALVE2 + ValveParam.SHAPE
_FIXED_PARAMS = {_M1: "0.5", _M2: "0.5", _S1: "0.0", _S2: "0.0",
                 RigParam.F_STATIC: f"W[j + {(ROW_PARAM + RigParam.F_COULOMB) * LANES}]"}


def lane_rows(row0: int, n: int, lane: int) -> slice:
    """The slice of a block holding rows ``row0`` … ``row0 + n - 1`` of lane ``lane``."""
    return slice(row0 * LANES + lane, (row0 + n) * LANES, LANES)


def block_incompatibility(plant_p: np.ndarray, sensor_p: np.ndarray | None = None) -> str | None:
    """Why a rig (packed parameters; its packed sensor parameters too, if given) cannot run in a
    block, or None if it can."""
    for name, row in (("valve_base", _M1), ("valve_rod", _M2)):
        if plant_p[row] != 0.5:
            return f"{name}.subsonic_index = {plant_p[row]:g} (blocks need 0.5)"
    for name, row in (("valve_base", _S1), ("valve_rod", _S2)):
        if plant_p[row] != 0.0:
            return f"{name}.opening_shape = {plant_p[row]:g} (blocks need 0: a linear opening)"
    if plant_p[RigParam.F_STATIC] != plant_p[RigParam.F_COULOMB]:
        return "mechanics.static_friction != coulomb_friction (blocks have no Stribeck peak)"
    if sensor_p is not None and sensor_p[SensorParam.LIN_ERR] != 0.0:
        return "sensors.pot_linearity_error != 0 (blocks have no potentiometer bow)"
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


def _tuple_storer(name: str, row0: int, n: int):
    """A compiled ``f(W, j, values)`` writing the n-tuple ``values`` to rows row0 … row0+n-1 of
    lane j, element by element at constant offsets (as :func:`_tuple_loader`, for stores)."""
    lines = "".join(f"    W[j + {(row0 + i) * LANES}] = values[{i}]\n" for i in range(n))
    source = f"def {name}(W, j, values):\n{lines}"
    namespace: dict = {}
    exec(compile(source, f"<pneuservo.plant.block.{name}>", "exec"), namespace)  # noqa: S102 - our own template
    return simd_inline(namespace[name])


_load_state = _tuple_loader("_load_state", ROW_STATE, N_STATE)
_store_state = _tuple_storer("_store_state", ROW_STATE, N_STATE)
_load_inputs = _tuple_loader("_load_inputs", ROW_INPUT, N_INPUT)
_load_params = _tuple_loader("_load_params", ROW_PARAM, N_PARAM, _FIXED_PARAMS)
_load_filter = _tuple_loader("_load_filter", ROW_FILTER, N_FILTER)
_load_filter_coefs = _tuple_loader("_load_filter_coefs", ROW_FILTER_COEF, N_FILTER_COEF)


@simd_kernel
def block_substep(W, h):
    """Advance every lane of the block ``W`` (float64[BLOCK_SIZE]) by one RK4 substep of h s."""
    wide_vectors()  # AVX-512: all 8 lanes per instruction
    for j in range(LANES):
        xn = _rk4_tuple(_load_state(W, j), _load_inputs(W, j), _load_params(W, j), h)
        _store_state(W, j, xn)


# the sensor-state rows a filter step writes (memories 1 and 2, output) for x, p1, p2
_X1, _P11, _P21 = ROW_FILTER + SensorState.X_W1, ROW_FILTER + SensorState.P1_W1, ROW_FILTER + SensorState.P2_W1
_XY, _P1Y, _P2Y = ROW_FILTER + SensorState.X_Y, ROW_FILTER + SensorState.P1_Y, ROW_FILTER + SensorState.P2_Y


@simd_kernel
def block_advance(W, h, n_sub):
    """One control sample of every lane: ``n_sub`` RK4 substeps of h s, each followed by the
    anti-alias filters of position, p1 and p2 (:func:`pneuservo.plant.sensors._filters_step`
    without a potentiometer bow: the same biquad operations, here on the filter rows)."""
    wide_vectors()  # AVX-512: all 8 lanes per instruction
    for _ in range(n_sub):
        for j in range(LANES):
            xn = _rk4_tuple(_load_state(W, j), _load_inputs(W, j), _load_params(W, j), h)
            _store_state(W, j, xn)
            f = _load_filter(W, j)
            b0, b1, b2, a1, a2 = _load_filter_coefs(W, j)
            y, w1, w2 = biquad_step(xn[0], b0, b1, b2, a1, a2, f[0], f[1])
            W[j + _X1 * LANES] = w1
            W[j + (_X1 + 1) * LANES] = w2
            W[j + _XY * LANES] = y
            y, w1, w2 = biquad_step(xn[2], b0, b1, b2, a1, a2, f[2], f[3])
            W[j + _P11 * LANES] = w1
            W[j + (_P11 + 1) * LANES] = w2
            W[j + _P1Y * LANES] = y
            y, w1, w2 = biquad_step(xn[3], b0, b1, b2, a1, a2, f[4], f[5])
            W[j + _P21 * LANES] = w1
            W[j + (_P21 + 1) * LANES] = w2
            W[j + _P2Y * LANES] = y
