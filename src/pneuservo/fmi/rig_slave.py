"""The rig FMU's model: pneuservo's simulated rig, one control period per communication step.

Inside the FMU the plant is :class:`pneuservo.rt.simplant.SimPlant` (the plant side of the
runtime's ``sim`` backend) on the set-up of the exported scenario's plan on the exported rig
(:func:`pneuservo.sim.instance.instantiate` of :func:`~pneuservo.sim.plan.prepare`, the scenario
as written): the same sensor chain (anti-alias filters, noise from the scenario's seed, 12-bit ADC and DAC), lines, supply, loads and RK4 substeps as ``sim/closed_loop.py``, in the same
order, so a loop closed around it reproduces ``pneuservo simulate`` of that scenario.

Variables (SI units):

* inputs ``u1``, ``u2`` (V, the valve commands, held over the step) and ``f_ext`` (N, an external
  force on the rod, positive extends, added to the scenario's own loads);
* outputs ``x`` (m), ``p1``, ``p2`` (Pa absolute): the sensors' reading at the communication
  point (after the anti-alias filters, noise and the ADC); the true state ``true.x`` (m),
  ``true.v`` (m/s), ``true.p1``, ``true.p2`` (Pa), ``true.m1``, ``true.m2`` (kg of air),
  ``true.z1``, ``true.z2`` (V, spool positions from centre), ``true.zd1``, ``true.zd2`` (V/s);
  ``valve.u1``, ``valve.u2`` (V, what the valves got over the last step, after the DAC) and
  ``p_supply`` (Pa);
* parameters ``seed`` (the sensor noise; start: the scenario's) and ``clamp`` (true: the rod clamped at
  ``mechanics.blocked_position``, mid-stroke by default, as the deadband learning and the force
  experiments need; the runtime's ``fmu`` backend sets it for those runs).

The noise and load tables cover the scenario's duration, or the experiment's stop time
(``setupExperiment``) when that is longer; past their end the plant runs on without sensor noise and with the
last load. The communication step must be the rig's control period.
"""

from __future__ import annotations

import math
from typing import Any

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from ..layouts import Meas, RigState
from .bundle import read_bundle

__all__ = ["RigSlave", "RIG_UNITS", "RIG_TRUTH"]

#: the true-state outputs: name, RigState index, unit
RIG_TRUTH: tuple[tuple[str, int, str], ...] = (
    ("true.x", RigState.X, "m"), ("true.v", RigState.V, "m/s"), ("true.p1", RigState.P1, "Pa"),
    ("true.p2", RigState.P2, "Pa"), ("true.m1", RigState.M1, "kg"), ("true.m2", RigState.M2, "kg"),
    ("true.z1", RigState.Z1, "V"), ("true.zd1", RigState.ZD1, "V/s"), ("true.z2", RigState.Z2, "V"),
    ("true.zd2", RigState.ZD2, "V/s"))
#: the unit of every Real variable (written into the modelDescription)
RIG_UNITS = {"u1": "V", "u2": "V", "f_ext": "N", "x": "m", "p1": "Pa", "p2": "Pa", "valve.u1": "V", "valve.u2": "V",
             "p_supply": "Pa", **{name: unit for name, _, unit in RIG_TRUTH}}
_STEP_TOLERANCE = 1e-9
# the longest experiment the tables are drawn for, s (a scenario's longest duration)
_MAX_DURATION = 36000.0


class RigSlave(Fmi2Slave):
    """pneuservo's simulated rig as an FMI 2.0 co-simulation slave (see the module docstring)."""

    author = "pneuservo"
    description = "pneuservo: simulated pneumatic servo rig (cylinder, two proportional valves, sensors)"

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        self.bundle = read_bundle(self.resources, "rig")
        self.period = self.bundle.period
        self.seed = int(self.bundle.scenario.seed)
        self.clamp = False
        self.u = [5.0, 5.0]
        self.f_ext = 0.0
        self.duration = float(self.bundle.scenario.duration)
        self.plant: Any = None
        self._start(self.duration)
        self._register()

    def _start(self, duration: float) -> None:
        from ..rt.simplant import SimPlant
        from ..sim.disturbances import DistColumn
        from ..sim.instance import instantiate
        from ..sim.plan import prepare

        sc = self.bundle.scenario.replace(seed=self.seed, duration=duration)
        if self.clamp:
            rig = dict(sc.rig)
            rig["mechanics"] = {**rig.get("mechanics", {}), "blocked": True}
            sc = sc.replace(rig=rig)
        self.plant = SimPlant(instantiate(prepare(sc, rig=self.bundle.rig, rig_defaults=False)))
        a = self.plant.arrays
        self._dist = a.dist
        self._tail = self.plant._dist_tail
        self._own_f = a.dist[:, DistColumn.F_EXT].copy()  # the scenario's loads, before the input is added
        self._own_tail = float(self._tail[0, DistColumn.F_EXT])
        self._col = int(DistColumn.F_EXT)
        self.meas = self.plant.sample().copy()
        self.applied = [math.nan, math.nan]
        self.p_supply = math.nan

    def _register(self) -> None:
        for i, name in enumerate(("u1", "u2")):
            self.register_variable(Real(name, causality=Fmi2Causality.input, start=5.0,
                                        description=f"valve {i + 1} command [V] (5 V: spool centred)",
                                        getter=(lambda i=i: self.u[i]),
                                        setter=(lambda v, i=i: self.u.__setitem__(i, float(v)))))
        self.register_variable(Real("f_ext", causality=Fmi2Causality.input, start=0.0,
                                    description="external force on the rod [N], positive extends (added to the "
                                                "scenario's loads)",
                                    getter=lambda: self.f_ext, setter=lambda v: setattr(self, "f_ext", float(v))))
        self.register_variable(Integer("seed", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                       start=self.seed, description="sensor-noise seed",
                                       getter=lambda: self.seed, setter=lambda v: setattr(self, "seed", int(v))))
        self.register_variable(Boolean("clamp", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                       start=False, description="the rod clamped at mechanics.blocked_position",
                                       getter=lambda: self.clamp, setter=lambda v: setattr(self, "clamp", bool(v))))
        for name, idx in (("x", Meas.X), ("p1", Meas.P1), ("p2", Meas.P2)):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.calculated,
                                        description=f"measured {name} [{RIG_UNITS[name]}] (sensor chain, 12-bit ADC)",
                                        getter=(lambda i=idx: float(self.meas[i]))))
        for name, idx, unit in RIG_TRUTH:
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.calculated, description=f"true state [{unit}]",
                                        getter=(lambda i=int(idx): float(self.plant.arrays.x[i]))))
        for i, name in enumerate(("valve.u1", "valve.u2")):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.calculated,
                                        description="command the valve got over the last step [V] (after the DAC)",
                                        getter=(lambda i=i: self.applied[i])))
        self.register_variable(Real("p_supply", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                    initial=Fmi2Initial.calculated, description="supply pressure over the last step [Pa]",
                                    getter=lambda: self.p_supply))

    def setup_experiment(self, start_time: float, stop_time: Any, tolerance: Any) -> None:
        # tables for a longer experiment than the scenario's (a shorter one uses the first rows)
        if stop_time is not None and math.isfinite(stop_time) and 0.0 < stop_time - start_time <= _MAX_DURATION:
            self.duration = max(float(self.bundle.scenario.duration), float(stop_time - start_time))

    def exit_initialization_mode(self) -> None:
        if self.clamp or self.seed != self.bundle.scenario.seed or self.duration != self.bundle.scenario.duration:
            self._start(self.duration)

    def do_step(self, current_time: float, step_size: float) -> bool:
        from ..rt.simplant import PlantDiverged

        if abs(step_size - self.period) > _STEP_TOLERANCE * self.period:
            self.log(f"communication step {step_size!r} s: this rig steps one control period {self.period!r} s",
                     Fmi2Status.error)
            return False
        plant = self.plant
        k = plant.k
        if k < len(self._own_f):
            self._dist[k, self._col] = self._own_f[k] + self.f_ext
        else:
            self._tail[0, self._col] = self._own_tail + self.f_ext
        try:
            u1, u2 = plant.apply(self.u[0], self.u[1])
        except PlantDiverged as exc:
            self.log(str(exc), Fmi2Status.error)
            return False
        self.applied[0], self.applied[1] = u1, u2
        self.p_supply = float(plant.last_inputs[3])
        self.meas = plant.sample()
        return True
