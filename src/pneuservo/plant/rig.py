"""The assembled rig's equations: derivative, RK4 step, one control sample; and :class:`Rig`.

The kernels here are the only definition of the plant equations (docs/plant.md):

* :func:`rig_deriv` ``(t, x, inp, p, dxdt)`` writes dx/dt;
* :func:`rig_step` ``(t, x, inp, p, h, n_sub)`` advances ``x`` in place by ``n_sub``
  RK4 substeps of ``h`` s;
* :func:`valve_flows` ``(x, inp, p, out2)`` mass flows into both chambers, kg/s;
* :func:`rig_advance_sample` one control sample of plant *and* anti-alias filters.

Layouts: state :class:`~pneuservo.layouts.RigState`, inputs
:data:`~pneuservo.layouts.RigInput`, parameters :data:`~pneuservo.plant.rig_params.RigParam`.
:class:`Rig` packs a :class:`~pneuservo.plant.rig_params.RigParams` and wraps the kernels.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import fma, inline, inline_ir, kernel
from ..layouts import N_INPUT, N_STATE, RigInput, RigState
from ..params import ParameterError
from .chamber import _chamber_gas, _chamber_rates
from .cylinder import atmospheric_force_kernel, chamber_volumes_kernel, net_force_kernel
from .mechanics import _end_stop_force, _friction_force
from .rig_params import RigParam, RigParams
from .sensors import SensorParam, SensorState, _filters_load, _filters_next, _filters_store
from .valve import SPOOL_TRAVEL, _spool_accel, _valve_chamber_inflow

__all__ = ["Rig", "rig_deriv", "rig_step", "rig_advance_sample", "valve_flows"]


# Inlining (docs/performance.md, "Compile time"): the pieces of the derivative and the RK4
# stage are ``forceinline=True`` (LLVM's alwaysinline: Numba types and compiles each once,
# LLVM inlines the machine-level copies), not ``inline="always"`` (Numba-IR inlining, which
# typed ~100 copies: 12–14 s of compilation). The inlined pieces that take arrays are
# compiled with ``_nrt=False``: they never allocate, and without it each inlined copy
# brackets its body with NRT_incref/NRT_decref calls on ``inp`` and ``p``, opaque calls
# after which LLVM must reload every parameter (≈ 50 ns per substep).


@inline_ir
def _chamber_inflows(pos, p1, p2, m1, m2, z1, z2, inp, p, inv_p_sup, inv_p_atm):
    """Both chambers' gas state and inflows through their valves at rod position ``pos`` (m).

    Returns ``(1/V1, 1/V2, w1, e1, w2, e2)``: reciprocal volumes (1/m³), mass inflows w (kg/s)
    and enthalpy inflows / c_p e (K·kg/s) of chambers 1 and 2, from the pressures (Pa), air
    masses (kg) and spool positions (V); the prelude of the derivative and of :func:`valve_flows`.
    """
    vol1, vol2 = chamber_volumes_kernel(pos, p[RigParam.A1], p[RigParam.A2], p[RigParam.STROKE], p[RigParam.V01],
                                  p[RigParam.V02])
    r_gas = p[RigParam.R_GAS]
    t_sup = p[RigParam.T_SUPPLY]
    t_amb = p[RigParam.T_AMBIENT]
    p_sup = inp[RigInput.P_SUPPLY]
    p_atm = p[RigParam.P_ATM]
    inv_p1, inv_vol1, temp1, s2_ch1 = _chamber_gas(p1, m1, vol1, r_gas)
    inv_p2, inv_vol2, temp2, s2_ch2 = _chamber_gas(p2, m2, vol2, r_gas)
    s2_sup = p[RigParam.S2_SUPPLY]
    s2_amb = p[RigParam.S2_AMBIENT]
    w1, e1 = _valve_chamber_inflow(z1, p1, inv_p1, temp1, s2_ch1, p_sup, inv_p_sup, t_sup, s2_sup, p_atm, inv_p_atm,
                                   t_amb, s2_amb, p, RigParam.VALVE1)
    w2, e2 = _valve_chamber_inflow(z2, p2, inv_p2, temp2, s2_ch2, p_sup, inv_p_sup, t_sup, s2_sup, p_atm, inv_p_atm,
                                   t_amb, s2_amb, p, RigParam.VALVE2)
    return inv_vol1, inv_vol2, w1, e1, w2, e2


@inline_ir
def _deriv_core(pos, vel, p1, p2, m1, m2, z1, zd1, z2, zd2, inp, p, inv_p_sup, inv_p_atm):
    """The plant equations on scalars; returns dx/dt as a 10-tuple in :class:`S` order.

    Scalars in and a tuple out keep the RK4 stages in registers (no array views, no
    allocation); :func:`rig_deriv` and :func:`rig_step` both call this one definition.
    ``inv_p_sup``, ``inv_p_atm`` are 1/p_supply and 1/p_atm (1/Pa), constant over a
    substep and so computed once per substep, not per stage.
    """
    a1 = p[RigParam.A1]
    a2 = p[RigParam.A2]
    blocked = p[RigParam.BLOCKED] != 0.0
    if blocked:
        vel = 0.0
    r_gas = p[RigParam.R_GAS]
    n = p[RigParam.N_POLY]
    p_atm = p[RigParam.P_ATM]
    inv_vol1, inv_vol2, w1, e1, w2, e2 = _chamber_inflows(pos, p1, p2, m1, m2, z1, z2, inp, p, inv_p_sup, inv_p_atm)
    dp1, dm1 = _chamber_rates(p1, inv_vol1, a1 * vel, w1, e1, n, r_gas)
    dp2, dm2 = _chamber_rates(p2, inv_vol2, -a2 * vel, w2, e2, n, r_gas)
    dzd1 = _spool_accel(inp[RigInput.U1], z1, zd1, p, RigParam.VALVE1)
    dzd2 = _spool_accel(inp[RigInput.U2], z2, zd2, p, RigParam.VALVE2)

    if blocked:
        return (0.0, 0.0, dp1, dp2, dm1, dm2, zd1, dzd1, zd2, dzd2)
    force = net_force_kernel(p1 * a1, p2 * a2, atmospheric_force_kernel(a1, a2, p_atm))  # Eq. 1
    force -= _friction_force(vel, p[RigParam.F_COULOMB], p[RigParam.F_STATIC], p[RigParam.V_STRIBECK], p[RigParam.B_VISCOUS], p[RigParam.INV_V_REG])
    force += _end_stop_force(pos, vel, p[RigParam.STROKE], p[RigParam.K_STOP], p[RigParam.C_STOP])
    force += inp[RigInput.F_EXT] + p[RigParam.F_LOAD] - p[RigParam.K_SPRING] * (pos - p[RigParam.X_SPRING])
    return (vel, fma(force, p[RigParam.INV_MASS], p[RigParam.G_X]), dp1, dp2, dm1, dm2, zd1, dzd1, zd2, dzd2)


@inline
def _stage(x, k, c, inp, p, inv_p_sup, inv_p_atm):
    """dx/dt at the RK4 stage state x + c·k (x and k 10-tuples; fused: each stage waits on it)."""
    return _deriv_core(
        fma(c, k[0], x[0]), fma(c, k[1], x[1]), fma(c, k[2], x[2]), fma(c, k[3], x[3]), fma(c, k[4], x[4]),
        fma(c, k[5], x[5]), fma(c, k[6], x[6]), fma(c, k[7], x[7]), fma(c, k[8], x[8]), fma(c, k[9], x[9]),
        inp, p, inv_p_sup, inv_p_atm,
    )


@kernel
def rig_deriv(t, x, inp, p, dxdt):
    """Write the time derivative of the rig state ``x`` into ``dxdt``.

    Parameters
    ----------
    t : float
        Time, s (the model is autonomous given ``inp``; kept for the contract).
    x : float64[N_STATE]
        State (layout :class:`S`).
    inp : float64[N_INPUT]
        Inputs (layout :class:`I`).
    p : float64[N_PARAM]
        Packed parameters (layout :class:`P`).
    dxdt : float64[N_STATE]
        Output.

    Notes
    -----
    Chambers: energy balance generalising paper Eq. 2; pneumatic force paper Eq. 1;
    valves ISO 6358 (docs/plant.md).
    """
    d = _deriv_core(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], inp, p,
                    1.0 / inp[RigInput.P_SUPPLY], 1.0 / p[RigParam.P_ATM])
    for i in range(N_STATE):
        dxdt[i] = d[i]


@inline_ir
def _spool_stop(z, zd):
    """Travel stops: the spool cannot leave ±5 V; an outward velocity is absorbed. (V, V/s)."""
    if z > SPOOL_TRAVEL:
        z = SPOOL_TRAVEL
        if zd > 0.0:
            zd = 0.0
    elif z < -SPOOL_TRAVEL:
        z = -SPOOL_TRAVEL
        if zd < 0.0:
            zd = 0.0
    return z, zd


_ZERO10 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@inline_ir
def _rk4_combine(x, s, k1, k2, k3, k4):
    """x + s·(k1 + 2 (k2 + k3) + k4): one state's classical RK4 update (s = h/6), fused products."""
    return fma(s, fma(2.0, k2 + k3, k1) + k4, x)


@inline
def _rk4_tuple(xt, inp, p, h):
    """One classical RK4 step of h s on the state 10-tuple ``xt``, then the spool travel
    stops; returns the new state tuple.

    ``inp`` and ``p`` are the input and parameter vectors, as arrays (one run,
    :func:`rig_step`, :func:`rig_advance_sample`) or as tuples (one lane of the vectorised batch kernel,
    :mod:`pneuservo.plant.block`): this is the one RK4 step of both.
    """
    inv_ps = 1.0 / inp[RigInput.P_SUPPLY]
    inv_pa = 1.0 / p[RigParam.P_ATM]
    k1 = _stage(xt, _ZERO10, 0.0, inp, p, inv_ps, inv_pa)
    k2 = _stage(xt, k1, 0.5 * h, inp, p, inv_ps, inv_pa)
    k3 = _stage(xt, k2, 0.5 * h, inp, p, inv_ps, inv_pa)
    k4 = _stage(xt, k3, h, inp, p, inv_ps, inv_pa)
    s = h / 6.0
    z1, zd1 = _spool_stop(_rk4_combine(xt[6], s, k1[6], k2[6], k3[6], k4[6]),
                          _rk4_combine(xt[7], s, k1[7], k2[7], k3[7], k4[7]))
    z2, zd2 = _spool_stop(_rk4_combine(xt[8], s, k1[8], k2[8], k3[8], k4[8]),
                          _rk4_combine(xt[9], s, k1[9], k2[9], k3[9], k4[9]))
    return (_rk4_combine(xt[0], s, k1[0], k2[0], k3[0], k4[0]),
            _rk4_combine(xt[1], s, k1[1], k2[1], k3[1], k4[1]),
            _rk4_combine(xt[2], s, k1[2], k2[2], k3[2], k4[2]),
            _rk4_combine(xt[3], s, k1[3], k2[3], k3[3], k4[3]),
            _rk4_combine(xt[4], s, k1[4], k2[4], k3[4], k4[4]),
            _rk4_combine(xt[5], s, k1[5], k2[5], k3[5], k4[5]),
            z1, zd1, z2, zd2)


@kernel
def rig_step(t, x, inp, p, h, n_sub):
    """Advance ``x`` in place by ``n_sub`` classical RK4 substeps of ``h`` s.

    The stages are held in registers; nothing is allocated. After each substep the
    spools are held inside their travel stops.
    One call per control sample (``n_sub`` substeps) is ~10 % faster than ``n_sub``
    calls of one substep (pneuservo.bench.bench_plant_substep).
    """
    # the state stays in registers across substeps (a tuple), stored once at the end
    xt = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9])
    for _ in range(n_sub):
        xt = _rk4_tuple(xt, inp, p, h)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9] = xt


@kernel
def valve_flows(x, inp, p, out2):
    """Mass flows into chamber 1 and 2 (kg/s, positive filling) at state ``x``."""
    _, _, w1, _, w2, _ = _chamber_inflows(x[RigState.X], x[RigState.P1], x[RigState.P2], x[RigState.M1], x[RigState.M2],
                                          x[RigState.Z1], x[RigState.Z2], inp, p, 1.0 / inp[RigInput.P_SUPPLY],
                                          1.0 / p[RigParam.P_ATM])
    out2[0] = w1
    out2[1] = w2


@kernel
def rig_advance_sample(t, x, inp, p, sp, h, n_sub, sstate):
    """One control sample: ``n_sub`` RK4 substeps, each followed by the anti-alias filters.

    Equivalent to alternating ``rig_step(..., 1)`` and ``sensors_update``; the
    filter step check is done once per sample.
    """
    if abs(h - sp[SensorParam.H]) > 1e-9 * sp[SensorParam.H]:
        raise ValueError("rig_advance_sample: h differs from the substep the filter was designed for")
    # plant state, filter memories and the sensors' clock stay in registers across the
    # substeps and are stored once (a store per substep made every parameter load wait)
    xt = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9])
    f = _filters_load(sstate)
    t_s = sstate[SensorState.T]
    for _ in range(n_sub):
        xt = _rk4_tuple(xt, inp, p, h)
        f = _filters_next(xt, sp, f)
        t_s += h
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9] = xt
    _filters_store(f, sstate)
    sstate[SensorState.T] = t_s


def _vector(name: str, value: Any, n: int) -> np.ndarray:
    """``value`` as a C-contiguous float64 vector of ``n`` entries (the kernels read exactly that many)."""
    a = np.ascontiguousarray(value, dtype=np.float64)
    if a.shape != (n,):
        raise ParameterError(f"Rig: {name} has shape {a.shape}; expected ({n},) (layouts.RigState / RigInput)")
    return a


class Rig:
    """A rig ready for the kernels: packed parameters, step size, helpers.

    Parameters
    ----------
    params : RigParams
        The rig (``default_rig()`` for the paper's hardware).
    """

    def __init__(self, params: RigParams):
        if not isinstance(params, RigParams):
            raise ParameterError(f"Rig: expected RigParams, got {params!r}")
        self.params = params
        self.p = params.pack()
        self.sp = params.pack_sensors()
        self.h = params.substep
        self.n_sub = params.substeps

    def volumes(self, x: float | np.ndarray) -> tuple[float | np.ndarray, float | np.ndarray]:
        """Chamber volumes (V1, V2) at rod position ``x``, m³."""
        return self.params.chamber_volumes(x)

    def initial_state(
        self,
        position: float | None = None,
        p1: float | None = None,
        p2: float | None = None,
        velocity: float = 0.0,
        temperature: float | None = None,
    ) -> np.ndarray:
        """A state at rest with the spools centred.

        Parameters
        ----------
        position : float, optional
            Rod position, m; default the blocked position if the rod is blocked, else
            mid-stroke.
        p1, p2 : float, optional
            Chamber pressures, Pa abs; default atmospheric.
        velocity : float
            Rod velocity, m/s.
        temperature : float, optional
            Gas temperature, K; default ambient. Sets the masses m = p V / (R T).
        """
        rp = self.params
        if position is None:
            position = rp.mechanics.blocked_position if rp.mechanics.blocked else rp.cylinder.stroke / 2
        p_atm = rp.supply.atmospheric_pressure
        p1 = p_atm if p1 is None else p1
        p2 = p_atm if p2 is None else p2
        temp = rp.gas.ambient_temperature if temperature is None else temperature
        for name, value in (("position", position), ("p1", p1), ("p2", p2), ("velocity", velocity), ("temperature", temp)):
            if not math.isfinite(value):
                raise ParameterError(f"initial_state: {name} = {value!r} must be finite")
        if p1 <= 0 or p2 <= 0 or temp <= 0:
            raise ParameterError("initial_state: pressures and temperature must be positive")
        if not 0.0 <= position <= rp.cylinder.stroke:  # outside, a chamber's volume and air mass go negative
            raise ParameterError(f"initial_state: position = {position!r} m: allowed range is "
                                 f"[0, {rp.cylinder.stroke:g}] (the stroke)")
        v1, v2 = rp.chamber_volumes(position)
        x = np.zeros(N_STATE)
        x[RigState.X] = position
        x[RigState.V] = 0.0 if rp.mechanics.blocked else velocity
        x[RigState.P1] = p1
        x[RigState.P2] = p2
        x[RigState.M1] = p1 * v1 / (rp.gas.gas_constant * temp)
        x[RigState.M2] = p2 * v2 / (rp.gas.gas_constant * temp)
        return x

    def inputs(self, u1: float = 5.0, u2: float = 5.0, f_ext: float = 0.0, p_supply: float | None = None) -> np.ndarray:
        """Input vector (layout :class:`I`): valve commands u1, u2 in [0, 10] V, external force N, supply
        pressure Pa abs (default the nominal one)."""
        p_supply = self.params.supply.pressure if p_supply is None else p_supply
        for name, value in (("u1", u1), ("u2", u2)):
            if not 0.0 <= value <= 10.0:  # also refuses NaN
                raise ParameterError(f"inputs: {name} = {value!r} V: allowed range is [0, 10] (the valve driver's)")
        if not math.isfinite(f_ext):
            raise ParameterError(f"inputs: f_ext = {f_ext!r} N: must be finite")
        if not (math.isfinite(p_supply) and p_supply > 0.0):
            raise ParameterError(f"inputs: p_supply = {p_supply!r} Pa: must be a positive absolute pressure")
        inp = np.zeros(N_INPUT)
        inp[RigInput.U1] = u1
        inp[RigInput.U2] = u2
        inp[RigInput.F_EXT] = f_ext
        inp[RigInput.P_SUPPLY] = p_supply
        return inp

    def deriv(self, x: np.ndarray, inp: np.ndarray, t: float = 0.0) -> np.ndarray:
        """dx/dt at ``x`` (a new array)."""
        out = np.zeros(N_STATE)
        rig_deriv(t, _vector("x", x, N_STATE), _vector("inp", inp, N_INPUT), self.p, out)
        return out

    def step(self, x: np.ndarray, inp: np.ndarray, t: float = 0.0) -> None:
        """Advance ``x`` in place by one control period (``substeps`` RK4 steps)."""
        if not (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous):
            raise ParameterError("Rig.step: x must be a float64 array (advanced in place), e.g. from initial_state()")
        rig_step(t, _vector("x", x, N_STATE), _vector("inp", inp, N_INPUT), self.p, self.h, self.n_sub)

    def flows(self, x: np.ndarray, inp: np.ndarray) -> tuple[float, float]:
        """Mass flows into chambers 1 and 2, kg/s."""
        out = np.zeros(2)
        valve_flows(_vector("x", x, N_STATE), _vector("inp", inp, N_INPUT), self.p, out)
        return float(out[0]), float(out[1])

    def chamber_forces(self, x: np.ndarray) -> tuple[float, float]:
        """Absolute chamber forces (f1, f2) = (p1 a1, p2 a2), N (paper Eq. 1)."""
        c = self.params.cylinder
        return float(x[RigState.P1] * c.area_base), float(x[RigState.P2] * c.area_rod)

    def temperatures(self, x: np.ndarray) -> tuple[float, float]:
        """Chamber gas temperatures T = p V / (m R), K."""
        v1, v2 = self.volumes(x[RigState.X])
        r = self.params.gas.gas_constant
        return float(x[RigState.P1] * v1 / (x[RigState.M1] * r)), float(x[RigState.P2] * v2 / (x[RigState.M2] * r))
