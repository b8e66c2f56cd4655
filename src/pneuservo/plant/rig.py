"""The assembled rig: parameters, state vector, derivative, RK4 step, default rig.

The kernels here are the only definition of the plant equations (docs/plant.md):

* :func:`rig_deriv` ``(t, x, inp, p, dxdt)`` writes dx/dt;
* :func:`rig_step` ``(t, x, inp, p, h, n_sub, work)`` advances ``x`` in place by ``n_sub``
  RK4 substeps of ``h`` s (``work`` is float64[5, N_STATE] scratch);
* :func:`valve_flows` ``(x, inp, p, out2)`` mass flows into both chambers, kg/s;
* :func:`rig_advance_sample` one control sample of plant *and* anti-alias filters.

The Python layer (:class:`RigParams`, :class:`Rig`, :func:`simulate_open_loop`,
:func:`load_rig`, :func:`save_rig`) validates, packs, allocates and wraps them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..constants import P_ATM, RHO_ANR, T_ANR
from ..params import ParameterError, from_dict, spec, to_dict, validate
from ..signals import Meas, N_MEAS, index_constants
from .chamber import GasParams, _chamber_gas, _chamber_rates
from .cylinder import CylinderParams
from .mechanics import MechanicsParams, _end_stop_force, _friction_force
from .sensors import (
    N_SENSOR_STATE,
    SensorParam,
    SensorState,
    SensorParams,
    dac_quantise,
    draw_sensor_noise,
    sensors_init,
    sensors_sample,
    _filters_step,
)
from .valve import N_VALVE_PARAM, SPOOL_TRAVEL, ValveParam, ValveParams, _spool_accel, _valve_chamber_inflow

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = [
    "S",
    "I",
    "P",
    "InputIndex",
    "ParamIndex",
    "N_STATE",
    "N_INPUT",
    "N_PARAM",
    "SupplyParams",
    "RigParams",
    "Rig",
    "default_rig",
    "load_rig",
    "save_rig",
    "rig_deriv",
    "rig_step",
    "rig_advance_sample",
    "valve_flows",
    "supply_pressure_series",
    "simulate_open_loop",
    "run_open_loop",
    "OpenLoopResult",
    "RK4_REAL_AXIS_LIMIT",
]

#: RK4 is stable for real negative λh down to −2.785 (and |λh| < 2.83 on the imaginary axis).
RK4_REAL_AXIS_LIMIT = 2.785


class RigState(IntEnum):
    """Rig state vector indices (docs/architecture.md)."""

    X = 0    #: rod position from fully retracted, m
    V = 1    #: rod velocity, m/s
    P1 = 2   #: base-chamber pressure, Pa abs
    P2 = 3   #: rod-chamber pressure, Pa abs
    M1 = 4   #: air mass in chamber 1, kg
    M2 = 5   #: air mass in chamber 2, kg
    Z1 = 6   #: spool position of valve 1 relative to centre, V-equivalent
    ZD1 = 7  #: spool velocity of valve 1, V/s
    Z2 = 8   #: spool position of valve 2, V-equivalent
    ZD2 = 9  #: spool velocity of valve 2, V/s


N_STATE = len(RigState)


class RigInputIndex(IntEnum):
    """Rig input vector indices, held constant over one control sample (as ints: :data:`I`)."""

    U1 = 0        #: valve 1 command, V (0–10, 5 = centre)
    U2 = 1        #: valve 2 command, V
    F_EXT = 2     #: external force on the rod, N (positive extends)
    P_SUPPLY = 3  #: supply pressure, Pa abs


#: :class:`InputIndex` as plain ints, for the kernels (name fixed by the architecture contract)
RigInput = index_constants(RigInputIndex)  # noqa: E741
N_INPUT = len(RigInput)


class RigParamIndex(IntEnum):
    """Packed rig parameter indices (:meth:`RigParams.pack`; as ints: :data:`P`)."""

    A1 = 0           #: base-side piston area, m²
    A2 = 1           #: rod-side annular area, m²
    STROKE = 2       #: stroke L, m
    V01 = 3          #: dead volume chamber 1, m³
    V02 = 4          #: dead volume chamber 2, m³
    N_POLY = 5       #: polytropic exponent, -
    R_GAS = 6        #: gas constant, J/(kg·K)
    T_SUPPLY = 7     #: supply temperature, K
    T_AMBIENT = 8    #: ambient (exhaust) temperature, K
    P_ATM = 9        #: atmospheric pressure, Pa
    MASS = 10        #: total moving mass, kg
    G_X = 11         #: gravity along +x, m/s²
    F_COULOMB = 12   #: Coulomb friction, N
    F_STATIC = 13    #: Stribeck peak, N
    V_STRIBECK = 14  #: Stribeck velocity, m/s
    B_VISCOUS = 15   #: viscous friction, N·s/m
    V_REG = 16       #: friction regularisation velocity v_reg, m/s
    K_STOP = 17      #: end-stop stiffness, N/m
    C_STOP = 18      #: end-stop damping, N·s/m
    F_LOAD = 19      #: constant load force, N
    K_SPRING = 20    #: load spring stiffness, N/m
    X_SPRING = 21    #: load spring free position, m
    BLOCKED = 22     #: 1.0 if the rod is clamped, else 0.0
    VALVE1 = 23      #: start of valve 1's block (layout valve.VP)
    VALVE2 = 23 + N_VALVE_PARAM  #: start of valve 2's block
    S_SUPPLY = 23 + 2 * N_VALVE_PARAM  #: sqrt(T_ANR / T_supply), derived, -
    S_AMBIENT = 24 + 2 * N_VALVE_PARAM  #: sqrt(T_ANR / T_ambient), derived, -
    INV_MASS = 25 + 2 * N_VALVE_PARAM   #: 1 / MASS, derived, 1/kg
    INV_V_REG = 26 + 2 * N_VALVE_PARAM  #: 1 / V_REG, derived, s/m


#: :class:`ParamIndex` as plain ints, for the kernels
RigParam = index_constants(RigParamIndex)
N_PARAM = RigParam.INV_V_REG + 1


@dataclass(frozen=True)
class SupplyParams:
    """Compressed-air supply and atmosphere.

    Notes
    -----
    620 kPa absolute (paper §3 "approximately 620 kPa"; DESIGN §4.11). The supply
    pressure is a per-sample input (``I.P_SUPPLY``); :func:`supply_pressure_series`
    makes a nominal-plus-ripple series from these parameters.
    """

    pressure: float = spec(620.0e3, "Pa", 0.0, 2.0e6, "supply pressure p_s (absolute)", lo_open=True)
    atmospheric_pressure: float = spec(P_ATM, "Pa", 5.0e4, 1.2e5, "atmospheric / exhaust pressure p_atm")
    ripple_amplitude: float = spec(0.0, "Pa", 0.0, 1.0e6, "amplitude of a sinusoidal supply ripple")
    ripple_frequency: float = spec(0.0, "Hz", 0.0, 1.0e4, "frequency of the supply ripple")

    def __post_init__(self) -> None:
        validate(self)
        if self.pressure - self.ripple_amplitude <= self.atmospheric_pressure:
            raise ParameterError(
                f"SupplyParams.pressure = {self.pressure!r} Pa: must stay above atmospheric_pressure = "
                f"{self.atmospheric_pressure!r} Pa (minus any ripple_amplitude)"
            )


def _rod_valve() -> ValveParams:
    # Rod-side valve: its own overlaps (≈ paper Eq. 32 learned values for valve 2).
    return ValveParams(overlap_negative=0.40, overlap_positive=0.53)


@dataclass(frozen=True)
class RigParams:
    """The whole rig: cylinder, two valves, gas, mechanics, supply, sensors, integration.

    ``RigParams()`` is the paper's hardware (same as :func:`default_rig`); vary it with
    :func:`dataclasses.replace`. Valve 1 feeds the base chamber, valve 2 the rod chamber.
    """

    cylinder: CylinderParams = dataclasses.field(default_factory=CylinderParams, metadata={"doc": "geometry"})
    valve_base: ValveParams = dataclasses.field(default_factory=ValveParams, metadata={"doc": "valve 1 (base chamber)"})
    valve_rod: ValveParams = dataclasses.field(default_factory=_rod_valve, metadata={"doc": "valve 2 (rod chamber)"})
    gas: GasParams = dataclasses.field(default_factory=GasParams, metadata={"doc": "thermodynamics"})
    mechanics: MechanicsParams = dataclasses.field(default_factory=MechanicsParams, metadata={"doc": "mass, friction, stops, loads"})
    supply: SupplyParams = dataclasses.field(default_factory=SupplyParams, metadata={"doc": "supply and atmosphere"})
    sensors: SensorParams = dataclasses.field(default_factory=SensorParams, metadata={"doc": "sensors and converters"})
    substeps: int = spec(10, "-", 1, 10000, "RK4 substeps per control sample")
    control_period: float = spec(1.0e-3, "s", 0.0, 1.0, "control sample period (1 kHz, paper §3)", lo_open=True)

    def __post_init__(self) -> None:
        validate(self)
        for name, cls in (
            ("cylinder", CylinderParams),
            ("valve_base", ValveParams),
            ("valve_rod", ValveParams),
            ("gas", GasParams),
            ("mechanics", MechanicsParams),
            ("supply", SupplyParams),
            ("sensors", SensorParams),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ParameterError(f"RigParams.{name}: expected {cls.__name__}, got {getattr(self, name)!r}")
        if self.mechanics.blocked_position > self.cylinder.stroke:
            raise ParameterError(
                f"RigParams.mechanics.blocked_position = {self.mechanics.blocked_position!r} m: must lie in "
                f"[0, stroke = {self.cylinder.stroke!r}] m"
            )

    @property
    def substep(self) -> float:
        """Plant integration step h = control_period / substeps, s."""
        return self.control_period / self.substeps

    def chamber_volumes(self, x: float | np.ndarray) -> tuple[float | np.ndarray, float | np.ndarray]:
        """Chamber volumes (V1, V2) at rod position ``x`` (m), m³: V1 = V01 + a1 x, V2 = V02 + a2 (L − x)."""
        c = self.cylinder
        return c.dead_volume_base + c.area_base * x, c.dead_volume_rod + c.area_rod * (c.stroke - x)

    def pack(self) -> np.ndarray:
        """Parameters as float64[N_PARAM] for the kernels (layout :class:`P`)."""
        out = np.zeros(N_PARAM)
        c, g, mech, sup = self.cylinder, self.gas, self.mechanics, self.supply
        out[RigParam.A1] = c.area_base
        out[RigParam.A2] = c.area_rod
        out[RigParam.STROKE] = c.stroke
        out[RigParam.V01] = c.dead_volume_base
        out[RigParam.V02] = c.dead_volume_rod
        out[RigParam.N_POLY] = g.polytropic_exponent
        out[RigParam.R_GAS] = g.gas_constant
        out[RigParam.T_SUPPLY] = g.supply_temperature
        out[RigParam.T_AMBIENT] = g.ambient_temperature
        out[RigParam.P_ATM] = sup.atmospheric_pressure
        out[RigParam.MASS] = mech.total_mass
        out[RigParam.G_X] = mech.gravity_along_x
        out[RigParam.F_COULOMB] = mech.coulomb_friction
        out[RigParam.F_STATIC] = mech.static_friction
        out[RigParam.V_STRIBECK] = mech.stribeck_velocity
        out[RigParam.B_VISCOUS] = mech.viscous_friction
        out[RigParam.V_REG] = mech.friction_smoothing_velocity
        out[RigParam.K_STOP] = mech.end_stop_stiffness
        out[RigParam.C_STOP] = mech.end_stop_damping
        out[RigParam.F_LOAD] = mech.load_force
        out[RigParam.K_SPRING] = mech.spring_stiffness
        out[RigParam.X_SPRING] = mech.spring_free_position
        out[RigParam.BLOCKED] = 1.0 if mech.blocked else 0.0
        self.valve_base.pack_into(out, RigParam.VALVE1)
        self.valve_rod.pack_into(out, RigParam.VALVE2)
        out[RigParam.S_SUPPLY] = math.sqrt(T_ANR / g.supply_temperature)
        out[RigParam.S_AMBIENT] = math.sqrt(T_ANR / g.ambient_temperature)
        out[RigParam.INV_MASS] = 1.0 / mech.total_mass
        out[RigParam.INV_V_REG] = 1.0 / mech.friction_smoothing_velocity
        return out

    def pack_sensors(self) -> np.ndarray:
        """Sensor parameters packed for this rig's substep (see :meth:`SensorParams.pack`)."""
        return self.sensors.pack(self.substep)

    def stiffness_estimates(self) -> dict[str, float]:
        """|λ|·h of the fastest modes at the plant substep h (RK4 needs each < ≈2.6–2.8).

        Returns
        -------
        dict
            ``pressure_laminar``: a chamber at its dead volume connected to a fully open
            path inside the laminar band, λ = n R T ρ_ANR C φ(pr_lam) / ((1 − pr_lam) V0);
            ``end_stop``: contact frequency sqrt(k/m) (plus damping, as |λ|);
            ``friction``: friction slope at zero velocity over the mass, (F_s/v_reg + b)/m;
            ``spool``: ωn.
        """
        h = self.substep
        g, mech = self.gas, self.mechanics
        lam_p = 0.0
        for valve, v0 in ((self.valve_base, self.cylinder.dead_volume_base), (self.valve_rod, self.cylinder.dead_volume_rod)):
            vp = valve.pack()
            lam = (
                g.polytropic_exponent * g.gas_constant * T_ANR * RHO_ANR * valve.sonic_conductance
                * vp[ValveParam.PHI_LAM] / ((1.0 - valve.laminar_ratio) * v0)
            )
            lam_p = max(lam_p, lam)
        m = mech.total_mass
        wn = math.sqrt(mech.end_stop_stiffness / m)
        zeta = mech.end_stop_damping / (2.0 * math.sqrt(mech.end_stop_stiffness * m))
        lam_stop = wn * (zeta + math.sqrt(max(zeta * zeta - 1.0, 0.0))) if zeta > 1.0 else wn
        lam_fric = (max(mech.static_friction, mech.coulomb_friction) / mech.friction_smoothing_velocity + mech.viscous_friction) / m
        lam_spool = max(self.valve_base.natural_frequency, self.valve_rod.natural_frequency)
        return {
            "pressure_laminar": lam_p * h,
            "end_stop": lam_stop * h,
            "friction": lam_fric * h,
            "spool": lam_spool * h,
        }

    def end_stop_penetration_bound(self, impact_speed: float = 1.0) -> float:
        """Bound δ on end-stop penetration, m: static part + impact part.

        δ = F_max / k + v_impact · sqrt(m / k), with F_max the largest pneumatic force
        (full supply on the larger area against atmosphere) plus |load| and weight.
        """
        c, mech = self.cylinder, self.mechanics
        p_s = self.supply.pressure + self.supply.ripple_amplitude
        f_max = (p_s - self.supply.atmospheric_pressure) * c.area_base + abs(mech.load_force)
        f_max += mech.total_mass * abs(mech.gravity_along_x)
        k = mech.end_stop_stiffness
        return f_max / k + impact_speed * math.sqrt(mech.total_mass / k)


def default_rig() -> RigParams:
    """The paper's hardware (DESIGN §5): Bimba PFC-092-XBL, two Festo MPYE-5-1/8-HF, 620 kPa."""
    return RigParams()


# --------------------------------------------------------------------------- TOML


def load_rig(path: str | os.PathLike) -> RigParams:
    """Load rig parameters from a TOML file; missing keys take the default rig's values.

    Raises
    ------
    ParameterError
        The file is missing or not valid TOML, or a key is unknown, of the wrong type or
        out of range (the message names the field, the value and the allowed range).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ParameterError(f"{p}: file not found") from None
    except OSError as exc:
        raise ParameterError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    try:
        return from_dict(RigParams, data)
    except ParameterError as exc:
        raise ParameterError(f"{p}: {exc}") from None


def save_rig(rig: RigParams, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write rig parameters as TOML (atomic; refuses to replace a file unless ``overwrite``)."""
    import tomli_w

    from ..files import write_text

    header = "# pneuservo rig parameters (SI units; see `pneuservo rig show` for units and ranges)\n"
    return write_text(path, header + tomli_w.dumps(to_dict(rig)), overwrite=overwrite)


# --------------------------------------------------------------------------- kernels
# Inlining (docs/performance.md, "Compile time"): the pieces of the derivative and the RK4
# stage are ``forceinline=True`` (LLVM's alwaysinline: Numba types and compiles each once,
# LLVM inlines the machine-level copies), not ``inline="always"`` (Numba-IR inlining, which
# typed ~100 copies: 12–14 s of compilation). The inlined pieces that take arrays are
# compiled with ``_nrt=False``: they never allocate, and without it each inlined copy
# brackets its body with NRT_incref/NRT_decref calls on ``inp`` and ``p``, opaque calls
# after which LLVM must reload every parameter (≈ 50 ns per substep).


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
def _deriv_core(pos, vel, p1, p2, m1, m2, z1, zd1, z2, zd2, inp, p, inv_p_sup, inv_p_atm):
    """The plant equations on scalars; returns dx/dt as a 10-tuple in :class:`S` order.

    Scalars in and a tuple out keep the RK4 stages in registers (no array views, no
    allocation); :func:`rig_deriv` and :func:`rig_step` both call this one definition.
    ``inv_p_sup``, ``inv_p_atm`` are 1/p_supply and 1/p_atm (1/Pa), constant over a
    substep and so computed once per substep, not per stage.
    """
    a1 = p[RigParam.A1]
    a2 = p[RigParam.A2]
    vol1 = p[RigParam.V01] + a1 * pos
    vol2 = p[RigParam.V02] + a2 * (p[RigParam.STROKE] - pos)
    blocked = p[RigParam.BLOCKED] != 0.0
    if blocked:
        vel = 0.0
    r_gas = p[RigParam.R_GAS]
    n = p[RigParam.N_POLY]
    t_sup = p[RigParam.T_SUPPLY]
    t_amb = p[RigParam.T_AMBIENT]
    p_sup = inp[RigInput.P_SUPPLY]
    p_atm = p[RigParam.P_ATM]
    inv_p1, inv_vol1, temp1, s_ch1 = _chamber_gas(p1, m1, vol1, r_gas)
    inv_p2, inv_vol2, temp2, s_ch2 = _chamber_gas(p2, m2, vol2, r_gas)

    s_sup = p[RigParam.S_SUPPLY]
    s_amb = p[RigParam.S_AMBIENT]
    w1, e1 = _valve_chamber_inflow(z1, p1, inv_p1, temp1, s_ch1, p_sup, inv_p_sup, t_sup, s_sup, p_atm, inv_p_atm,
                                   t_amb, s_amb, p, RigParam.VALVE1)
    w2, e2 = _valve_chamber_inflow(z2, p2, inv_p2, temp2, s_ch2, p_sup, inv_p_sup, t_sup, s_sup, p_atm, inv_p_atm,
                                   t_amb, s_amb, p, RigParam.VALVE2)
    dp1, dm1 = _chamber_rates(p1, inv_vol1, a1 * vel, w1, e1, n, r_gas)
    dp2, dm2 = _chamber_rates(p2, inv_vol2, -a2 * vel, w2, e2, n, r_gas)
    dzd1 = _spool_accel(inp[RigInput.U1], z1, zd1, p, RigParam.VALVE1)
    dzd2 = _spool_accel(inp[RigInput.U2], z2, zd2, p, RigParam.VALVE2)

    if blocked:
        return (0.0, 0.0, dp1, dp2, dm1, dm2, zd1, dzd1, zd2, dzd2)
    force = p1 * a1 - p2 * a2 - p_atm * (a1 - a2)  # Eq. 1
    force -= _friction_force(vel, p[RigParam.F_COULOMB], p[RigParam.F_STATIC], p[RigParam.V_STRIBECK], p[RigParam.B_VISCOUS], p[RigParam.INV_V_REG])
    force += _end_stop_force(pos, vel, p[RigParam.STROKE], p[RigParam.K_STOP], p[RigParam.C_STOP])
    force += inp[RigInput.F_EXT] + p[RigParam.F_LOAD] - p[RigParam.K_SPRING] * (pos - p[RigParam.X_SPRING])
    return (vel, force * p[RigParam.INV_MASS] + p[RigParam.G_X], dp1, dp2, dm1, dm2, zd1, dzd1, zd2, dzd2)


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
def _stage(x, k, c, inp, p, inv_p_sup, inv_p_atm):
    """dx/dt at the RK4 stage state x + c·k (x and k 10-tuples)."""
    return _deriv_core(
        x[0] + c * k[0], x[1] + c * k[1], x[2] + c * k[2], x[3] + c * k[3], x[4] + c * k[4],
        x[5] + c * k[5], x[6] + c * k[6], x[7] + c * k[7], x[8] + c * k[8], x[9] + c * k[9],
        inp, p, inv_p_sup, inv_p_atm,
    )


@numba.njit(cache=True, error_model="numpy")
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


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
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


@numba.njit(cache=True, forceinline=True, error_model="numpy", _nrt=False)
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
    z1, zd1 = _spool_stop(xt[6] + s * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
                          xt[7] + s * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]))
    z2, zd2 = _spool_stop(xt[8] + s * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
                          xt[9] + s * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]))
    return (xt[0] + s * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            xt[1] + s * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            xt[2] + s * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            xt[3] + s * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            xt[4] + s * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            xt[5] + s * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            z1, zd1, z2, zd2)


@numba.njit(cache=True, error_model="numpy", _nrt=False)
def rig_step(t, x, inp, p, h, n_sub, work):
    """Advance ``x`` in place by ``n_sub`` classical RK4 substeps of ``h`` s.

    ``work`` is the float64[5, N_STATE] scratch of the contract; the stages are held in
    registers, so it is not written (kept so callers need not change). Nothing is
    allocated. After each substep the spools are held inside their travel stops.
    One call per control sample (``n_sub`` substeps) is ~10 % faster than ``n_sub``
    calls of one substep (bench/bench_plant.py).
    """
    # the state stays in registers across substeps (a tuple), stored once at the end
    xt = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9])
    for _ in range(n_sub):
        xt = _rk4_tuple(xt, inp, p, h)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9] = xt


@numba.njit(cache=True, error_model="numpy")
def valve_flows(x, inp, p, out2):
    """Mass flows into chamber 1 and 2 (kg/s, positive filling) at state ``x``."""
    pos = x[RigState.X]
    vol1 = p[RigParam.V01] + p[RigParam.A1] * pos
    vol2 = p[RigParam.V02] + p[RigParam.A2] * (p[RigParam.STROKE] - pos)
    r_gas = p[RigParam.R_GAS]
    inv_p1, _, temp1, s_ch1 = _chamber_gas(x[RigState.P1], x[RigState.M1], vol1, r_gas)
    inv_p2, _, temp2, s_ch2 = _chamber_gas(x[RigState.P2], x[RigState.M2], vol2, r_gas)
    p_sup = inp[RigInput.P_SUPPLY]
    p_atm = p[RigParam.P_ATM]
    t_sup = p[RigParam.T_SUPPLY]
    t_amb = p[RigParam.T_AMBIENT]
    s_sup = p[RigParam.S_SUPPLY]
    s_amb = p[RigParam.S_AMBIENT]
    w1, _ = _valve_chamber_inflow(x[RigState.Z1], x[RigState.P1], inv_p1, temp1, s_ch1, p_sup, 1.0 / p_sup, t_sup, s_sup, p_atm,
                                  1.0 / p_atm, t_amb, s_amb, p, RigParam.VALVE1)
    w2, _ = _valve_chamber_inflow(x[RigState.Z2], x[RigState.P2], inv_p2, temp2, s_ch2, p_sup, 1.0 / p_sup, t_sup, s_sup, p_atm,
                                  1.0 / p_atm, t_amb, s_amb, p, RigParam.VALVE2)
    out2[0] = w1
    out2[1] = w2


@numba.njit(cache=True, error_model="numpy", _nrt=False)
def rig_advance_sample(t, x, inp, p, sp, h, n_sub, work, sstate):
    """One control sample: ``n_sub`` RK4 substeps, each followed by the anti-alias filters.

    Equivalent to alternating ``rig_step(..., 1, work)`` and ``sensors_update``; the
    filter step check is done once per sample.
    """
    if abs(h - sp[SensorParam.H]) > 1e-9 * sp[SensorParam.H]:
        raise ValueError("rig_advance_sample: h differs from the substep the filter was designed for")
    xt = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9])
    for _ in range(n_sub):
        xt = _rk4_tuple(xt, inp, p, h)
        _filters_step(xt, sp, h, sstate)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9] = xt


@numba.njit(cache=True, error_model="numpy")
def _open_loop_kernel(x, inputs, p, sp, h, n_sub, noise, states, meas, work, sstate):
    """Run ``inputs.shape[0]`` samples; record state and measurement at every sample."""
    n = inputs.shape[0]
    period = h * n_sub
    for k in range(n):
        states[k, :] = x
        sensors_sample(sstate, sp, noise[k], meas[k])
        rig_advance_sample(k * period, x, inputs[k], p, sp, h, n_sub, work, sstate)
    states[n, :] = x
    sensors_sample(sstate, sp, noise[n], meas[n])


@numba.njit(cache=True, error_model="numpy")
def _dac_series(u, sp, out):
    for k in range(u.shape[0]):
        out[k] = dac_quantise(u[k], sp)


# --------------------------------------------------------------------------- Python API


def supply_pressure_series(supply: SupplyParams, time: np.ndarray) -> np.ndarray:
    """Supply pressure at the given sample times, Pa abs: p_s + A sin(2π f t).

    Use it (or any array of your own) for the ``I.P_SUPPLY`` input of each sample.
    """
    t = np.asarray(time, dtype=np.float64)
    return supply.pressure + supply.ripple_amplitude * np.sin(2.0 * np.pi * supply.ripple_frequency * t)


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
        self.work = np.zeros((5, N_STATE))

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
        """Input vector (layout :class:`I`); supply defaults to the nominal supply pressure."""
        inp = np.zeros(N_INPUT)
        inp[RigInput.U1] = u1
        inp[RigInput.U2] = u2
        inp[RigInput.F_EXT] = f_ext
        inp[RigInput.P_SUPPLY] = self.params.supply.pressure if p_supply is None else p_supply
        return inp

    def deriv(self, x: np.ndarray, inp: np.ndarray, t: float = 0.0) -> np.ndarray:
        """dx/dt at ``x`` (a new array)."""
        out = np.zeros(N_STATE)
        rig_deriv(t, np.ascontiguousarray(x, dtype=np.float64), inp, self.p, out)
        return out

    def step(self, x: np.ndarray, inp: np.ndarray, t: float = 0.0) -> None:
        """Advance ``x`` in place by one control period (``substeps`` RK4 steps)."""
        rig_step(t, x, inp, self.p, self.h, self.n_sub, self.work)

    def flows(self, x: np.ndarray, inp: np.ndarray) -> tuple[float, float]:
        """Mass flows into chambers 1 and 2, kg/s."""
        out = np.zeros(2)
        valve_flows(x, inp, self.p, out)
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


@dataclass(frozen=True)
class OpenLoopResult:
    """Time series of an open-loop run (one row per control sample, SI units).

    Attributes
    ----------
    time : float64[n + 1]
        Sample times, s.
    state : float64[n + 1, N_STATE]
        True rig state at each sample (layout :class:`S`).
    meas : float64[n + 1, N_MEAS]
        Sensor readings (layout :class:`pneuservo.signals.M`).
    inputs : float64[n + 1, N_INPUT]
        Inputs applied from each sample on (valve commands after the DAC); the last row
        repeats the previous one.
    saturated_position, saturated_pressure : int
        Number of ADC readings that hit the end of their range.
    """

    rig: RigParams
    time: np.ndarray
    state: np.ndarray
    meas: np.ndarray
    inputs: np.ndarray
    saturated_position: int
    saturated_pressure: int

    COLUMNS = (
        ("t", "s"), ("x", "m"), ("v", "m/s"), ("p1", "Pa"), ("p2", "Pa"), ("m1", "kg"), ("m2", "kg"),
        ("z1", "V"), ("zd1", "V/s"), ("z2", "V"), ("zd2", "V/s"), ("u1", "V"), ("u2", "V"),
        ("f_ext", "N"), ("p_supply", "Pa"), ("x_meas", "m"), ("p1_meas", "Pa"), ("p2_meas", "Pa"),
    )

    def table(self) -> np.ndarray:
        """All series as one float64[n + 1, len(COLUMNS)] array, in :attr:`COLUMNS` order."""
        return np.column_stack([
            self.time, self.state, self.inputs, self.meas[:, Meas.X], self.meas[:, Meas.P1], self.meas[:, Meas.P2],
        ])

    def to_csv(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the time series as CSV with a ``name_unit`` header (atomic, no silent overwrite)."""
        import io

        from ..files import write_text

        header = ",".join(f"{n}_{u.replace('/', '_per_')}" for n, u in self.COLUMNS)
        buf = io.StringIO()
        np.savetxt(buf, self.table(), delimiter=",", header=header, comments="", fmt="%.10g")
        return write_text(path, buf.getvalue(), overwrite=overwrite)

    def plot(self) -> tuple[Figure, np.ndarray]:
        """Position, both pressures and spool positions against time; returns ``(fig, axes)``."""
        from matplotlib.figure import Figure

        # A bare Figure (no pyplot): no global state, works without a display.
        fig = Figure(figsize=(8, 8), layout="constrained")
        axes = fig.subplots(3, 1, sharex=True)
        t = self.time
        axes[0].plot(t, self.state[:, RigState.X] * 1e3, label="x (true)")
        axes[0].plot(t, self.meas[:, Meas.X] * 1e3, lw=0.8, alpha=0.7, label="x (measured)")
        axes[0].axhline(self.rig.cylinder.stroke * 1e3, color="0.6", ls=":", lw=0.8)
        axes[0].axhline(0.0, color="0.6", ls=":", lw=0.8)
        axes[0].set_ylabel("position / mm")
        axes[1].plot(t, self.state[:, RigState.P1] / 1e3, label="p1 (base)")
        axes[1].plot(t, self.state[:, RigState.P2] / 1e3, label="p2 (rod)")
        axes[1].plot(t, self.inputs[:, RigInput.P_SUPPLY] / 1e3, color="0.5", ls="--", lw=0.8, label="supply")
        axes[1].set_ylabel("pressure / kPa abs")
        axes[2].plot(t, self.state[:, RigState.Z1], label="z1 spool")
        axes[2].plot(t, self.state[:, RigState.Z2], label="z2 spool")
        axes[2].plot(t, self.inputs[:, RigInput.U1] - SPOOL_TRAVEL, ls="--", lw=0.8, label="u1 − 5 V")
        axes[2].plot(t, self.inputs[:, RigInput.U2] - SPOOL_TRAVEL, ls="--", lw=0.8, label="u2 − 5 V")
        axes[2].set_ylabel("spool / V")
        axes[2].set_xlabel("time / s")
        for ax in axes:
            ax.legend(loc="best", fontsize=8)
            ax.grid(True, alpha=0.3)
        fig.suptitle(f"open loop: u1 = {self.inputs[0, RigInput.U1]:.3f} V, u2 = {self.inputs[0, RigInput.U2]:.3f} V")
        return fig, axes

    def save(self, out_dir: str | os.PathLike, overwrite: bool = False, stem: str = "openloop") -> list[Path]:
        """Write ``<stem>.csv`` and ``<stem>.png`` into ``out_dir``; nothing is written if either exists.

        Raises
        ------
        pneuservo.files.OutputExistsError
            A target exists and ``overwrite`` is false (checked for both before writing).
        """
        from ..files import atomic_path, check_writable

        out = Path(out_dir)
        csv_path, png_path = out / f"{stem}.csv", out / f"{stem}.png"
        for target in (csv_path, png_path):
            check_writable(target, overwrite)
        self.to_csv(csv_path, overwrite=overwrite)
        fig, _ = self.plot()
        with atomic_path(png_path, overwrite) as tmp:
            fig.savefig(tmp, dpi=120, format="png")
        return [csv_path, png_path]


def run_open_loop(
    rig: RigParams,
    u1: float,
    u2: float,
    duration: float,
    out_dir: str | os.PathLike,
    *,
    overwrite: bool = False,
    seed: int = 0,
) -> tuple[OpenLoopResult, list[Path]]:
    """Simulate constant valve commands and write the CSV and PNG (the ``openloop`` command).

    The output paths are checked before simulating, so an existing file fails fast.
    """
    from ..files import check_writable

    out = Path(out_dir)
    for name in ("openloop.csv", "openloop.png"):
        check_writable(out / name, overwrite)
    result = simulate_open_loop(rig, u1, u2, duration, seed=seed)
    return result, result.save(out, overwrite=overwrite)


def _per_sample(name: str, value: float | np.ndarray, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"simulate_open_loop: {name} must be a number or an array of {n} samples, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"simulate_open_loop: {name} contains NaN or infinity")
    return arr


def simulate_open_loop(
    rig: RigParams,
    u1: float | np.ndarray,
    u2: float | np.ndarray,
    duration: float,
    *,
    f_ext: float | np.ndarray = 0.0,
    p_supply: np.ndarray | None = None,
    x0: np.ndarray | None = None,
    seed: int = 0,
    noise: bool = True,
) -> OpenLoopResult:
    """Apply valve commands to the rig without feedback and record everything.

    Parameters
    ----------
    rig : RigParams
        The rig.
    u1, u2 : float or float64[n]
        Valve commands, V (0–10, 5 = centre), a constant or one value per control sample;
        quantised by the 12-bit DAC.
    duration : float
        Run length, s; n = round(duration / control_period) samples.
    f_ext : float or float64[n]
        External force on the rod, N.
    p_supply : float64[n], optional
        Supply pressure per sample, Pa abs; default :func:`supply_pressure_series`.
    x0 : float64[N_STATE], optional
        Initial state; default :meth:`Rig.initial_state` (at rest, atmospheric).
    seed : int
        Seed of the sensor-noise generator.
    noise : bool
        Add sensor noise.

    Returns
    -------
    OpenLoopResult
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ParameterError(f"simulate_open_loop: duration = {duration!r} s must be a positive number")
    plant = Rig(rig)
    n = max(int(round(duration / rig.control_period)), 1)
    time = np.arange(n + 1) * rig.control_period
    inputs = np.zeros((n + 1, N_INPUT))
    for idx, name, value in ((RigInput.U1, "u1", u1), (RigInput.U2, "u2", u2)):
        raw = _per_sample(name, value, n)
        if np.any(raw < 0.0) or np.any(raw > 10.0):
            raise ParameterError(f"simulate_open_loop: {name} must lie in [0, 10] V")
        _dac_series(raw, plant.sp, inputs[:n, idx])
    inputs[:n, RigInput.F_EXT] = _per_sample("f_ext", f_ext, n)
    if p_supply is None:
        inputs[:n, RigInput.P_SUPPLY] = supply_pressure_series(rig.supply, time[:n])
    else:
        ps = _per_sample("p_supply", p_supply, n)
        if np.any(ps <= rig.supply.atmospheric_pressure):
            raise ParameterError("simulate_open_loop: p_supply must stay above atmospheric pressure")
        inputs[:n, RigInput.P_SUPPLY] = ps
    inputs[n] = inputs[n - 1]
    x = plant.initial_state() if x0 is None else np.array(x0, dtype=np.float64)
    if x.shape != (N_STATE,):
        raise ParameterError(f"simulate_open_loop: x0 must have {N_STATE} entries")
    rng = np.random.default_rng(seed)
    noise_arr = draw_sensor_noise(rng, rig.sensors, n + 1)
    if not noise:
        noise_arr[:] = 0.0
    states = np.zeros((n + 1, N_STATE))
    meas = np.zeros((n + 1, N_MEAS))
    sstate = np.zeros(N_SENSOR_STATE)
    sensors_init(x, plant.sp, 0.0, sstate)
    _open_loop_kernel(x, np.ascontiguousarray(inputs[:n]), plant.p, plant.sp, plant.h, plant.n_sub, noise_arr, states, meas, plant.work, sstate)
    return OpenLoopResult(
        rig=rig,
        time=time,
        state=states,
        meas=meas,
        inputs=inputs,
        saturated_position=int(sstate[SensorState.SAT_X]),
        saturated_pressure=int(sstate[SensorState.SAT_P]),
    )
