"""Open loop: valve commands applied to the rig without feedback.

:func:`simulate_open_loop` drives the rig with given valve commands (a constant or one
value per control sample, through the 12-bit DAC), external force and supply pressure,
and returns a :class:`~pneuservo.sim.result.SimResult` with the same signal names,
units and CSV/Parquet form as a closed-loop run (the true state, the sensor readings,
the commands), so the same tools read both. It is what an open-loop plan
(:func:`~pneuservo.sim.plan.prepare_open_loop`, :func:`~pneuservo.sim.plan.prepare_programme`)
runs: ``pneuservo openloop`` and ``pneuservo excitation --simulate`` go through
:func:`pneuservo.run` of such a plan.
"""

from __future__ import annotations

import math

import numpy as np

from .. import __version__
from .._jit import allocating
from ..constants import SAFE_COMMAND
from ..layouts import N_INPUT, N_MEAS, N_STATE, Meas, RigInput, RigState
from ..params import ParameterError, check_count, check_number, to_dict
from ..plant.cylinder import atmospheric_force, net_force
from ..plant.rig import Rig, rig_advance_sample
from ..plant.rig_params import RigParams, supply_pressure_series
from ..plant.sensors import SensorState, dac_quantise, draw_sensor_noise, new_sensor_state, sensors_init, sensors_sample
from ..plant.supply import regulated_supply_pressure
from .guards import check_finite_run, check_run_memory
from .result import SimResult

__all__ = ["simulate_open_loop", "OPEN_LOOP_GROUPS", "OPEN_LOOP_BYTES_PER_SAMPLE"]

#: the open-loop figure: position, pressures, spools
OPEN_LOOP_GROUPS = (("x", "x_meas"), ("p1", "p2", "p_supply"), ("z1", "z2"))

#: bytes an open-loop run holds per control sample (its state, measurement, input and noise
#: tables and the result's derived signals: about 30 float64 columns)
OPEN_LOOP_BYTES_PER_SAMPLE = 8 * 30

#: state signals recorded, in :class:`~pneuservo.layouts.RigState` order: (name, unit)
_STATE_SIGNALS = (("x", "m"), ("v", "m/s"), ("p1", "Pa"), ("p2", "Pa"), ("m1", "kg"), ("m2", "kg"),
                  ("z1", "V"), ("zd1", "V/s"), ("z2", "V"), ("zd2", "V/s"))


@allocating
def _open_loop_kernel(x, inputs, p, sp, h, n_sub, noise, states, meas, sstate, droop, droop_decay, supply_lag):
    """Run ``inputs.shape[0]`` samples; record state and measurement at every sample and after the last.

    With ``droop`` (Pa/(kg/s)) non-zero each sample's supply input is first lowered by the
    regulator's droop (:func:`~pneuservo.plant.supply.regulated_supply_pressure`, lag state
    ``supply_lag``, factor ``droop_decay`` per sample), written back into ``inputs``.
    """
    n = inputs.shape[0]
    period = h * n_sub
    for k in range(n):
        states[k, :] = x
        sensors_sample(sstate, sp, noise[k], meas[k])
        if droop != 0.0:
            inputs[k, RigInput.P_SUPPLY] = regulated_supply_pressure(x, inputs[k, RigInput.P_SUPPLY], supply_lag, droop,
                                                                     droop_decay, p)
        rig_advance_sample(k * period, x, inputs[k], p, sp, h, n_sub, sstate)
    states[n, :] = x
    sensors_sample(sstate, sp, noise[n], meas[n])


@allocating
def _dac_series(u, sp, out):
    for k in range(u.shape[0]):
        out[k] = dac_quantise(u[k], sp)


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
) -> SimResult:
    """Apply valve commands to the rig without feedback and record everything.

    Parameters
    ----------
    rig : RigParams
        The rig.
    u1, u2 : float or float64[n]
        Valve commands, V (0–10, 5 = centre), a constant or one value per control sample;
        quantised by the 12-bit DAC.
    duration : float
        Run length, s; n = round(duration / control_period) samples (n + 1 recorded).
    f_ext : float or float64[n]
        External force on the rod, N.
    p_supply : float64[n], optional
        Supply pressure per sample, Pa abs; default :func:`~pneuservo.plant.rig_params.supply_pressure_series`.
    x0 : float64[N_STATE], optional
        Initial state; default :meth:`Rig.initial_state` (at rest, atmospheric).
    seed : int
        Seed of the sensor-noise generator (≥ 0).
    noise : bool
        Add sensor noise.

    Returns
    -------
    SimResult
        Signals ``x, v, p1, p2, m1, m2, z1, zd1, z2, zd2`` (true state), ``x_meas, p1_meas,
        p2_meas`` (sensor readings), ``u1, u2`` (commands at the valves, after the DAC; with
        lines, ``rig.line_delay_periods`` periods before the chambers see them), ``f_ext``,
        ``p_supply`` (at the valves: after any regulator droop), chamber forces ``f1, f2`` and the net force ``F`` (Eq. 1); the
        commands of the last row repeat the previous row's. Metadata: the rig, the mode
        ``"open_loop"`` and the ADC saturation counts.
    """
    if not isinstance(rig, RigParams):
        raise ParameterError(f"simulate_open_loop: rig must be RigParams, got {type(rig).__name__}")
    check_number("simulate_open_loop: duration", duration, 0.0, math.inf, "s", lo_open=True, hi_open=True)
    check_count("simulate_open_loop: seed", seed, 0, math.inf)
    plant = Rig(rig)
    n = max(int(round(duration / rig.control_period)), 1)
    check_run_memory(n, f"openloop duration = {duration:g} s", bytes_per_sample=OPEN_LOOP_BYTES_PER_SAMPLE)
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
    sstate = new_sensor_state()
    sensors_init(x, plant.sp, 0.0, sstate)
    # what the chambers see: the valves' commands the lines' transport delay later (before the
    # run the valves were centred), the supply after the regulator's droop (written by the kernel)
    plant_inputs = np.ascontiguousarray(inputs[:n]).copy()
    d = rig.line_delay_periods
    if d:
        for col in (RigInput.U1, RigInput.U2):
            plant_inputs[d:, col] = inputs[:max(n - d, 0), col]
            plant_inputs[:d, col] = SAFE_COMMAND
    _open_loop_kernel(x, plant_inputs, plant.p, plant.sp, plant.h, plant.n_sub, noise_arr, states, meas, sstate,
                      rig.supply.droop, rig.droop_decay, np.zeros(1))
    inputs[:n, RigInput.P_SUPPLY] = plant_inputs[:, RigInput.P_SUPPLY]
    inputs[n, RigInput.P_SUPPLY] = inputs[n - 1, RigInput.P_SUPPLY]
    check_finite_run(states, time, rig)
    signals: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for (name, unit), col in zip(_STATE_SIGNALS, RigState):
        signals[name], units[name] = states[:, col], unit
    for name, col in (("x_meas", Meas.X), ("p1_meas", Meas.P1), ("p2_meas", Meas.P2)):
        signals[name], units[name] = meas[:, col], "m" if col == Meas.X else "Pa"
    for name, col, unit in (("u1", RigInput.U1, "V"), ("u2", RigInput.U2, "V"), ("f_ext", RigInput.F_EXT, "N"),
                            ("p_supply", RigInput.P_SUPPLY, "Pa")):
        signals[name], units[name] = inputs[:, col], unit
    c = rig.cylinder
    signals["f1"], signals["f2"] = signals["p1"] * c.area_base, signals["p2"] * c.area_rod
    signals["F"] = net_force(signals["f1"], signals["f2"],
                             atmospheric_force(c.area_base, c.area_rod, rig.supply.atmospheric_pressure))
    units.update(f1="N", f2="N", F="N")
    meta = {
        "pneuservo_version": __version__,
        "mode": "open_loop",
        "rig": to_dict(rig),
        "seed": int(seed),
        "saturated_position": int(sstate[SensorState.SAT_X]),
        "saturated_pressure": int(sstate[SensorState.SAT_P]),
        "title": f"open loop: u1 = {inputs[0, RigInput.U1]:.3f} V, u2 = {inputs[0, RigInput.U2]:.3f} V",
    }
    return SimResult(time, signals, units, meta)
