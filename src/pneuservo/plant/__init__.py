"""Physics of the rig: cylinder, valves, chambers, mechanics, sensors, the assembled plant.

Public API: :class:`RigParams` and its parts, :func:`default_rig`, :func:`load_rig` /
:func:`save_rig` (and :func:`load_rigs` / :func:`save_rigs`), :class:`Rig`, and the kernels :func:`rig_deriv`, :func:`rig_step`,
:func:`valve_flows`, :func:`rig_advance_sample`, :func:`sensors_init`,
:func:`sensors_update`, :func:`sensors_sample`, :func:`dac_quantise`. The state and input
layouts (:class:`~pneuservo.layouts.RigState`, :data:`~pneuservo.layouts.RigInput`) live in
:mod:`pneuservo.layouts`. The open loop is :func:`pneuservo.sim.open_loop.simulate_open_loop`.
See docs/plant.md for the equations and docs/architecture.md for the contracts.
"""

from ..layouts import N_INPUT, N_STATE, RigInput, RigInputIndex, RigState
from .chamber import GasParams
from .cylinder import CylinderParams, chamber_volumes, net_force
from .flow import flow_function, mass_flow
from .mechanics import MechanicsParams, Orientation
from .rig import Rig, rig_advance_sample, rig_deriv, rig_step, valve_flows
from .rig_params import (
    N_PARAM,
    RigParam,
    RigParamIndex,
    RigParams,
    SupplyParams,
    default_rig,
    load_rig,
    load_rigs,
    save_rig,
    save_rigs,
    supply_pressure_series,
)
from .sensors import (
    N_SENSOR_STATE,
    SensorParams,
    SensorState,
    dac_quantise,
    draw_sensor_noise,
    new_sensor_state,
    sensors_init,
    sensors_sample,
    sensors_update,
)
from .valve import ValveParams, conductance_from_rated_flow

__all__ = [
    "CylinderParams",
    "ValveParams",
    "GasParams",
    "MechanicsParams",
    "Orientation",
    "SupplyParams",
    "SensorParams",
    "RigParams",
    "Rig",
    "default_rig",
    "load_rig",
    "load_rigs",
    "save_rig",
    "save_rigs",
    "supply_pressure_series",
    "RigState",
    "RigInput",
    "RigInputIndex",
    "RigParam",
    "RigParamIndex",
    "SensorState",
    "N_STATE",
    "N_INPUT",
    "N_PARAM",
    "N_SENSOR_STATE",
    "rig_deriv",
    "rig_step",
    "rig_advance_sample",
    "valve_flows",
    "sensors_init",
    "sensors_update",
    "sensors_sample",
    "dac_quantise",
    "draw_sensor_noise",
    "new_sensor_state",
    "conductance_from_rated_flow",
    "chamber_volumes",
    "net_force",
    "flow_function",
    "mass_flow",
]
