"""Rig parameters: the whole simulated rig as one frozen, validated dataclass, packed for the kernels.

:class:`RigParams` holds the cylinder, both valves, gas, mechanics, supply, sensors and
the integration settings; ``RigParams()`` is the paper's hardware (:func:`default_rig`).
:meth:`RigParams.pack` writes the float64 parameter vector the plant kernels read
(layout :class:`RigParamIndex`, as ints :data:`RigParam`). :func:`load_rig` /
:func:`save_rig` read and write it as TOML (a partial file overrides the default rig).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Sequence

import numpy as np

from ..constants import P_ATM, RHO_ANR, T_ANR
from ..layouts import index_constants
from ..params import ParameterError, from_dict, load_toml, spec, to_dict, validate
from .chamber import GasParams
from .cylinder import CylinderParams, chamber_volumes
from .lines import MAX_LINE_DELAY_PERIODS, LineParams, whole_periods
from .mechanics import MechanicsParams
from .sensors import SensorParams
from .valve import N_VALVE_PARAM, ValveParam, ValveParams

__all__ = [
    "RigParamIndex",
    "RigParam",
    "N_PARAM",
    "SupplyParams",
    "RigParams",
    "default_rig",
    "with_field_values",
    "load_rig",
    "save_rig",
    "load_rigs",
    "save_rigs",
    "supply_pressure_series",
    "RK4_REAL_AXIS_LIMIT",
]

#: RK4 is stable for real negative λh down to −2.785 (and |λh| < 2.83 on the imaginary axis).
RK4_REAL_AXIS_LIMIT = 2.785


class RigParamIndex(IntEnum):
    """Packed rig parameter indices (:meth:`RigParams.pack`; as ints: :data:`RigParam`)."""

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
    VALVE1 = 23      #: start of valve 1's block (layout valve.ValveParamIndex)
    VALVE2 = 23 + N_VALVE_PARAM  #: start of valve 2's block
    S2_SUPPLY = 23 + 2 * N_VALVE_PARAM  #: T_ANR / T_supply (squared temperature factor), derived, -
    S2_AMBIENT = 24 + 2 * N_VALVE_PARAM  #: T_ANR / T_ambient, derived, -
    INV_MASS = 25 + 2 * N_VALVE_PARAM   #: 1 / MASS, derived, 1/kg
    INV_V_REG = 26 + 2 * N_VALVE_PARAM  #: 1 / V_REG, derived, s/m


#: :class:`RigParamIndex` as plain ints, for the kernels
RigParam = index_constants(RigParamIndex)
N_PARAM = RigParam.INV_V_REG + 1


@dataclass(frozen=True)
class SupplyParams:
    """Compressed-air supply and atmosphere.

    Notes
    -----
    620 kPa absolute (paper §3 "approximately 620 kPa"; docs/plant.md). The supply
    pressure is a per-sample input (``I.P_SUPPLY``); :func:`supply_pressure_series`
    makes a nominal-plus-ripple series from these parameters. With ``droop`` > 0 the loops
    lower each sample's supply by the regulator's droop (``plant/supply.py``,
    :func:`~pneuservo.plant.supply.regulated_supply_pressure`); ``droop = 0`` is the ideal source.
    """

    pressure: float = spec(620.0e3, "Pa", 0.0, 2.0e6, "supply pressure p_s (absolute)", lo_open=True)
    atmospheric_pressure: float = spec(P_ATM, "Pa", 5.0e4, 1.2e5, "atmospheric / exhaust pressure p_atm")
    ripple_amplitude: float = spec(0.0, "Pa", 0.0, 1.0e6, "amplitude of a sinusoidal supply ripple")
    ripple_frequency: float = spec(0.0, "Hz", 0.0, 1.0e4, "frequency of the supply ripple")
    droop: float = spec(0.0, "Pa/(kg/s)", 0.0, 1.0e9,
                        "regulator droop: fall of the supply pressure per kg/s drawn by the valves (0: ideal source)")
    regulator_time_constant: float = spec(0.02, "s", 0.0, 10.0,
                                          "time constant of the regulator's first-order lag (0: droop follows the flow at once)")

    def __post_init__(self) -> None:
        validate(self)
        if self.pressure - self.ripple_amplitude <= self.atmospheric_pressure:
            raise ParameterError(
                f"SupplyParams.pressure = {self.pressure!r} Pa: must stay above atmospheric_pressure = "
                f"{self.atmospheric_pressure!r} Pa (minus any ripple_amplitude)"
            )


def _rod_valve() -> ValveParams:
    # Rod-side valve: its own overlaps. Both valves' overlaps are set so that the calibration
    # (scenario deadband_learning) learns paper Eq. 32's d_n/d_p: the model's linear regions meet
    # zero flow at 0.8·d (Eq. 13), and the learned 0.8·d sits 12–25 mV inside the overlap, so
    # overlap = 0.8·d_Eq32 + that offset (docs/plant.md, "Valve overlaps").
    return ValveParams(overlap_negative=0.336, overlap_positive=0.452)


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
    lines: LineParams = dataclasses.field(default_factory=LineParams, metadata={"doc": "lines from the valves to the ports"})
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
            ("lines", LineParams),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ParameterError(f"RigParams.{name}: expected {cls.__name__}, got {getattr(self, name)!r}")
        if self.mechanics.blocked_position > self.cylinder.stroke:
            raise ParameterError(
                f"RigParams.mechanics.blocked_position = {self.mechanics.blocked_position!r} m: must lie in "
                f"[0, stroke = {self.cylinder.stroke!r}] m"
            )
        periods = whole_periods(self.lines.transport_delay, self.control_period)
        if periods > MAX_LINE_DELAY_PERIODS:
            raise ParameterError(
                f"RigParams.lines.length = {self.lines.length!r} m: its transport delay length / speed_of_sound = "
                f"{self.lines.transport_delay:.4g} s is {periods} control periods of {self.control_period:g} s; "
                f"at most {MAX_LINE_DELAY_PERIODS} are modelled"
            )
        margin = self.droop_loop_gain()
        if margin >= 1.0:
            raise ParameterError(
                f"RigParams.supply.droop = {self.supply.droop!r} Pa/(kg/s): with regulator_time_constant = "
                f"{self.supply.regulator_time_constant!r} s the per-sample droop update is unstable (margin "
                f"{margin:.3g}, must be below 1); lower the droop or raise supply.regulator_time_constant "
                f"(docs/plant.md, supply droop)"
            )

    @property
    def substep(self) -> float:
        """Plant integration step h = control_period / substeps, s."""
        return self.control_period / self.substeps

    @property
    def dead_volumes(self) -> tuple[float, float]:
        """Dead volumes the plant sees (V01, V02), m³: the cylinder's plus one line's volume each
        (lumped: the pressure in a line is its chamber's; docs/plant.md)."""
        v_line = self.lines.volume
        return self.cylinder.dead_volume_base + v_line, self.cylinder.dead_volume_rod + v_line

    @property
    def line_delay_periods(self) -> int:
        """The lines' transport delay in whole control periods, round(τ / T) (0 without lines)."""
        return whole_periods(self.lines.transport_delay, self.control_period)

    @property
    def droop_decay(self) -> float:
        """exp(−T / τ_r): the regulator lag's factor per control sample (0 for τ_r = 0), -."""
        tau = self.supply.regulator_time_constant
        return math.exp(-self.control_period / tau) if tau > 0.0 else 0.0

    def droop_loop_gain(self) -> float:
        """Stability margin of the per-sample droop update (stable below 1), -.

        The update Δ ← a·Δ + (1 − a)·droop·w_s(p_s − Δ) is a first-order discrete loop with
        gain G = droop · ∂w_s/∂p_s, stable while G (1 − a) < 1 + a. The steepest ∂w_s/∂p_s is
        both valves fully open inside the laminar band, Σ C ρ_ANR sqrt(T_ANR/T_s) φ(pr_lam)/(1 − pr_lam).
        Returns G (1 − a)/(1 + a) (0 without droop).
        """
        if self.supply.droop == 0.0:
            return 0.0
        slope = 0.0
        for valve in (self.valve_base, self.valve_rod):
            vp = valve.pack()
            slope += valve.sonic_conductance * RHO_ANR * math.sqrt(T_ANR / self.gas.supply_temperature) \
                * vp[ValveParam.LAM_SLOPE]
        decay = self.droop_decay
        return self.supply.droop * slope * (1.0 - decay) / (1.0 + decay)

    @property
    def controller_cylinder(self) -> CylinderParams:
        """The cylinder as a controller models it: each chamber's dead volume with its line's (lumped, as
        in the plant: :attr:`dead_volumes`); the cylinder itself where the rig has no line volume."""
        v01, v02 = self.dead_volumes
        c = self.cylinder
        if (v01, v02) == (c.dead_volume_base, c.dead_volume_rod):
            return c
        return dataclasses.replace(c, dead_volume_base=v01, dead_volume_rod=v02)

    def chamber_volumes(self, x: float | np.ndarray) -> tuple[float | np.ndarray, float | np.ndarray]:
        """Chamber volumes (V1, V2) at rod position ``x`` (m), m³: V1 = V01 + a1 x, V2 = V02 + a2 (L − x),
        with the dead volumes of :attr:`dead_volumes` (the lines' volume included)."""
        c = self.cylinder
        v01, v02 = self.dead_volumes
        return chamber_volumes(x, c.area_base, c.area_rod, c.stroke, v01, v02)

    def pack(self) -> np.ndarray:
        """Parameters as float64[N_PARAM] for the kernels (layout :class:`P`)."""
        out = np.zeros(N_PARAM)
        c, g, mech, sup = self.cylinder, self.gas, self.mechanics, self.supply
        out[RigParam.A1] = c.area_base
        out[RigParam.A2] = c.area_rod
        out[RigParam.STROKE] = c.stroke
        # each line's volume joins its chamber's dead volume (lumped line, docs/plant.md)
        out[RigParam.V01], out[RigParam.V02] = self.dead_volumes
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
        out[RigParam.S2_SUPPLY] = T_ANR / g.supply_temperature
        out[RigParam.S2_AMBIENT] = T_ANR / g.ambient_temperature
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
            ``spring``: the load spring's frequency sqrt(k_s/m);
            ``friction``: friction slope at zero velocity over the mass, (F_s/v_reg + b)/m;
            ``spool``: ωn.

        These are estimates of single modes, not a guarantee: coupled modes (a heavy load
        driving the rod into an end stop, say) can be unstable with every estimate below
        RK4's limit.
        """
        h = self.substep
        g, mech = self.gas, self.mechanics
        lam_p = 0.0
        for valve, v0 in zip((self.valve_base, self.valve_rod), self.dead_volumes):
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
        lam_spring = math.sqrt(mech.spring_stiffness / m)
        return {
            "pressure_laminar": lam_p * h,
            "end_stop": lam_stop * h,
            "spring": lam_spring * h,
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
    """The paper's hardware (docs/plant.md): Bimba PFC-092-XBL, two Festo MPYE-5-1/8-HF, 620 kPa."""
    return RigParams()


def with_field_values(rig: RigParams, values: dict[str, float]) -> RigParams:
    """``rig`` with each dotted field (``section.field``, as ``pneuservo rig show`` names it) set, validated
    like any rig.

    Coulomb friction carries the static friction with it when the two are equal in ``rig`` and
    static friction is not set itself (no Stribeck peak appears: the rig stays one the vectorised
    block can run, ``plant/block.py``). Used by the fit (``identify/fields.py``) and the plausible
    rigs of a fit (``sim/rig_sampling.py``).

    Raises
    ------
    ParameterError
        The values make an invalid rig (e.g. a rod as wide as the bore).
    """
    by_section: dict[str, dict[str, float]] = {}
    for name, value in values.items():
        section, key = name.split(".", 1)
        by_section.setdefault(section, {})[key] = float(value)
    mech = by_section.get("mechanics")
    if mech is not None and "coulomb_friction" in mech and "static_friction" not in mech \
            and rig.mechanics.static_friction == rig.mechanics.coulomb_friction:
        mech["static_friction"] = mech["coulomb_friction"]
    changes = {section: dataclasses.replace(getattr(rig, section), **kv) for section, kv in by_section.items()}
    return dataclasses.replace(rig, **changes)


# --------------------------------------------------------------------------- TOML


def load_rig(path: str | os.PathLike) -> RigParams:
    """Load rig parameters from a TOML file; missing keys take the default rig's values.

    Raises
    ------
    ParameterError
        The file is missing, unreadable or not valid TOML (:func:`pneuservo.params.load_toml`),
        or a key is unknown, of the wrong type or out of range (the message names the file,
        the field, the value and the allowed range).
    """
    data = load_toml(path, "rig file")
    try:
        return from_dict(RigParams, data, path="rig")
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def save_rig(rig: RigParams, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write rig parameters as TOML (atomic; refuses to replace a file unless ``overwrite``)."""
    import tomli_w

    from ..files import write_text

    header = "# pneuservo rig parameters (SI units; see `pneuservo rig show` for units and ranges)\n"
    return write_text(path, header + tomli_w.dumps(to_dict(rig)), overwrite=overwrite)


def save_rigs(rigs: Sequence[RigParams], path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write several rigs as one TOML file of ``[[rig]]`` tables, each as a rig file holds it (atomic; refuses to
    replace a file unless ``overwrite``)."""
    import tomli_w

    from ..files import write_text

    header = "# pneuservo rigs, one [[rig]] table each (SI units; see `pneuservo rig show` for units and ranges)\n"
    return write_text(path, header + tomli_w.dumps({"rig": [to_dict(r) for r in rigs]}), overwrite=overwrite)


def load_rigs(path: str | os.PathLike) -> tuple[RigParams, ...]:
    """The rigs of a :func:`save_rigs` file, in its order; missing keys take the default rig's values.

    Raises
    ------
    ParameterError
        As :func:`load_rig`, the field named ``rig[i].section.field``; or ``rig`` is not an array of tables.
    """
    data = load_toml(path, "rig file")
    tables = data.get("rig", [])
    if not (isinstance(tables, list) and all(isinstance(t, dict) for t in tables)):
        raise ParameterError(f"{path}: 'rig' must be an array of rig tables ([[rig]])")
    try:
        return tuple(from_dict(RigParams, t, path=f"rig[{i}]") for i, t in enumerate(tables))
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def supply_pressure_series(supply: SupplyParams, time: np.ndarray) -> np.ndarray:
    """Supply pressure at the given sample times, Pa abs: p_s + A sin(2π f t).

    Use it (or any array of your own) for the ``I.P_SUPPLY`` input of each sample.
    """
    t = np.asarray(time, dtype=np.float64)
    return supply.pressure + supply.ripple_amplitude * np.sin(2.0 * np.pi * supply.ripple_frequency * t)
