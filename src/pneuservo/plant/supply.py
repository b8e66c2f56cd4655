"""A supply regulator that droops under flow: the supply pressure each control sample sees.

The paper's supply is an ideal pressure source (docs/plant.md). A real regulator's outlet
falls as flow is drawn from it (droop) and recovers with its own time constant. Like the
lines of ``plant/lines.py`` this acts at the level of the control sample, outside the RK4
kernels of ``plant/rig.py``: the supply pressure input of each sample is p_s − Δ, Δ
following droop · w_s through the regulator's first-order lag, w_s the mass flow both
valves' supply paths draw at the start of the sample (docs/plant.md, "Lines and supply
droop").

Kernels (SI units, no allocation): :func:`supply_mass_flow`, :func:`regulated_supply_pressure`.
"""

from __future__ import annotations

from .._jit import fma, inline, kernel
from ..layouts import RigState
from .chamber import _chamber_gas
from .cylinder import chamber_volumes_kernel
from .flow import _mass_flow
from .rig_params import RigParam
from .valve import ValveParam, _opening

__all__ = ["supply_mass_flow", "regulated_supply_pressure"]

@inline
def _supply_path_flow(z, p_ch, inv_p_ch, s2_ch, p_sup, inv_p_sup, s2_sup, p, base):
    """Mass flow supply → chamber (kg/s, negative when the chamber pushes air back) through the
    supply path of one valve at spool position z (V): the supply term of
    :func:`pneuservo.plant.valve._valve_chamber_inflow`, from the same pieces."""
    fs, _ = _opening(z, p[base + ValveParam.OVL_NEG], p[base + ValveParam.OVL_POS], p[base + ValveParam.INV_SPAN_NEG],
                     p[base + ValveParam.INV_SPAN_POS], p[base + ValveParam.SHAPE])
    c_leak = p[base + ValveParam.C_LEAK]
    c_span = p[base + ValveParam.C_MAX] - c_leak
    return _mass_flow(fma(c_span, fs, c_leak), p_sup, inv_p_sup, s2_sup, p_ch, inv_p_ch, s2_ch, p[base + ValveParam.B],
                      p[base + ValveParam.M], p[base + ValveParam.PR_LAM], p[base + ValveParam.INV_1MB],
                      p[base + ValveParam.LAM_SLOPE])


@kernel
def supply_mass_flow(x, p_supply, p):
    """Mass flow both valves draw from the supply at rig state ``x``, kg/s (positive: drawn).

    ``p_supply`` is the supply pressure at the valves, Pa abs; ``p`` the packed rig
    parameters (:meth:`~pneuservo.plant.rig_params.RigParams.pack`). The sum of both valves'
    supply-path flows (docs/plant.md, mass flow), signed: a chamber compressed above supply
    pushes air back.
    """
    vol1, vol2 = chamber_volumes_kernel(x[RigState.X], p[RigParam.A1], p[RigParam.A2], p[RigParam.STROKE], p[RigParam.V01],
                                  p[RigParam.V02])
    r_gas = p[RigParam.R_GAS]
    inv_p1, _, _, s2_1 = _chamber_gas(x[RigState.P1], x[RigState.M1], vol1, r_gas)
    inv_p2, _, _, s2_2 = _chamber_gas(x[RigState.P2], x[RigState.M2], vol2, r_gas)
    inv_p_sup = 1.0 / p_supply
    s2_sup = p[RigParam.S2_SUPPLY]
    w1 = _supply_path_flow(x[RigState.Z1], x[RigState.P1], inv_p1, s2_1, p_supply, inv_p_sup, s2_sup, p, RigParam.VALVE1)
    w2 = _supply_path_flow(x[RigState.Z2], x[RigState.P2], inv_p2, s2_2, p_supply, inv_p_sup, s2_sup, p, RigParam.VALVE2)
    return w1 + w2


@kernel
def regulated_supply_pressure(x, p_nominal, lag, droop, decay, p):
    """Supply pressure at the valves for the coming control sample, Pa abs: p_nominal − Δ.

    The droop Δ (Pa, kept in ``lag[0]`` from sample to sample, 0 at the start) follows
    ``droop`` · w_s (droop in Pa per kg/s) through the regulator's first-order lag, discretised
    exactly for w_s held over the sample: Δ ← decay·Δ + (1 − decay)·droop·w_s with
    decay = exp(−T / τ_r) (0: no lag). w_s is :func:`supply_mass_flow` at the state ``x`` at
    the start of the sample, at the previous sample's supply pressure.
    """
    w = supply_mass_flow(x, p_nominal - lag[0], p)
    lag[0] = decay * lag[0] + (1.0 - decay) * droop * w
    return p_nominal - lag[0]
