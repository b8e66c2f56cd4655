"""Physics of the rig: valves, chambers, mechanics, sensors, the assembled plant.

Public API: :class:`RigParams` and its parts, :func:`default_rig`, :class:`Rig`,
:func:`simulate_open_loop`, :func:`load_rig` / :func:`save_rig`, the index enums
:class:`S` (state), :class:`I` (inputs), :class:`P` (packed parameters) and the kernels
:func:`rig_deriv`, :func:`rig_step`, :func:`valve_flows`, :func:`rig_advance_sample`,
:func:`sensors_init`, :func:`sensors_update`, :func:`sensors_sample`, :func:`dac_quantise`.
See docs/plant.md for the equations and docs/architecture.md for the contracts.
"""

from .chamber import GasParams
from .cylinder import CylinderParams
from .mechanics import MechanicsParams, Orientation
from .rig import (
    N_INPUT,
    N_PARAM,
    N_STATE,
    RigInput,
    OpenLoopResult,
    RigParam,
    Rig,
    RigParams,
    RigState,
    SupplyParams,
    default_rig,
    load_rig,
    rig_advance_sample,
    rig_deriv,
    rig_step,
    save_rig,
    simulate_open_loop,
    supply_pressure_series,
    valve_flows,
)
from .sensors import (
    N_SENSOR_STATE,
    SensorState,
    SensorParams,
    dac_quantise,
    draw_sensor_noise,
    new_sensor_state,
    sensors_init,
    sensors_sample,
    sensors_update,
)
from .valve import ValveParams, conductance_from_rated_flow, flow_function, mass_flow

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
    "OpenLoopResult",
    "default_rig",
    "load_rig",
    "save_rig",
    "simulate_open_loop",
    "supply_pressure_series",
    "S",
    "I",
    "P",
    "SS",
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
    "flow_function",
    "mass_flow",
]
