"""The controller FMU's model: pneuservo's own controller step behind the FMI 2.0 co-simulation interface.

Inside the FMU (pythonfmu's binary calls this class), the controller is built from the
FMU's resources (:mod:`.bundle`) by the very calls a run makes (:func:`pneuservo.sim.run.build_rig`,
:func:`pneuservo.sim.run.build_controller`, as :func:`pneuservo.sim.own_loop.controller_from_files`
does), and each communication step is one call of its compiled step
(``step_array``: ``apc_step`` for the paper's controller, ``pid_step`` / ``smc_step`` for the
baselines), the step the simulator's loop makes.

Variables (SI units):

* inputs ``x`` (m), ``p1``, ``p2`` (Pa absolute) and the reference ``x_d`` (m), ``v_d`` (m/s),
  ``a_d`` (m/s²) (position), ``f1_d``, ``f2_d`` (N), ``df1_d``, ``df2_d`` (N/s) (chamber forces),
  ``fn_d`` (N), ``dfn_d`` (N/s) (net force);
* outputs ``u1``, ``u2`` (V, 0-10, 5 V centres the spools) and, for the paper's controller, the
  learned ``valve1.d_n``, ``valve1.d_p``, ``valve1.b0`` (and ``valve2.*``, V), ``theta.m`` (kg),
  ``theta.c`` (N·s/m), ``theta.k`` (N/m), ``theta.eta`` (N), the Coulomb-friction weight ``theta.fc`` (N) and ``fault`` (1: the last sample was
  refused, both valves at 5 V);
* parameters (set before initialisation): every gain ``gains.<name>`` (start: the exported
  controller's), the paper's controller's ``adapt_theta``, ``adapt_b0``, ``adapt_deadband``, and
  ``builtin_reference`` when the FMU was exported with a scenario (true: the scenario's
  reference table, indexed by the sample number ``round(t / T)``; false: the reference inputs).

Timing: the step of a communication point ``t_k = k·T`` is taken on the inputs set at ``t_k``,
once per point. Outputs read after those inputs are set are that step's (direct feedthrough), as
in the simulator, where the command computed from sample k is applied over ``[t_k, t_k + T]``:
a master that sets the inputs, reads ``u1``, ``u2``, hands them to the plant and then steps both
(Gauss-Seidel) reproduces the simulator exactly. Outputs read before the inputs of ``t_k`` are set
hold the step of ``t_{k-1}`` (5 V before the first): a master that exchanges all values first and
then steps (Jacobi) applies each command one period late, the simulator's ``computation_delay``.
Inputs set again at one point after its outputs were read take the step again from the state
before it. The communication step must be the rig's control period.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from ..layouts import N_MEAS, N_REF, Meas, Ref
from .bundle import read_bundle

__all__ = ["ControllerSlave", "REFERENCE_INPUTS", "CONTROLLER_UNITS", "build_fmu_controller"]

#: the reference inputs, in the order of :class:`~pneuservo.layouts.Ref`, with their units
REFERENCE_INPUTS: tuple[tuple[str, str], ...] = (("x_d", "m"), ("v_d", "m/s"), ("a_d", "m/s2"), ("f1_d", "N"),
                                                 ("f2_d", "N"), ("df1_d", "N/s"), ("df2_d", "N/s"), ("fn_d", "N"),
                                                 ("dfn_d", "N/s"))
#: the unit of every Real variable that has one (written into the modelDescription)
CONTROLLER_UNITS = {"x": "m", "p1": "Pa", "p2": "Pa", "u1": "V", "u2": "V", **dict(REFERENCE_INPUTS),
                    **{f"valve{v}.{n}": "V" for v in (1, 2) for n in ("d_n", "d_p", "b0")},
                    "theta.m": "kg", "theta.c": "N.s/m", "theta.k": "N/m", "theta.eta": "N",
                    "theta.fc": "N"}
# how far (share of the period) a communication step may lie from the control period
_STEP_TOLERANCE = 1e-9


def build_fmu_controller(bundle: Any, gains: dict | None = None) -> Any:
    """The controller of ``bundle`` (a run's: :func:`~pneuservo.sim.run.build_controller`), with ``gains``
    (name → value) on top of the exported ones."""
    from ..control.gains_file import GainsFile
    from ..sim.run import build_controller, build_rig
    from ..sim.scenario import with_gains

    sc = bundle.scenario
    if gains:
        sc = with_gains(sc, GainsFile.from_gains(sc.controller.value, dict(gains)))
    return build_controller(sc, build_rig(sc, bundle.rig), bundle.calibration).obj


class ControllerSlave(Fmi2Slave):
    """pneuservo's controller as an FMI 2.0 co-simulation slave (see the module docstring)."""

    author = "pneuservo"
    description = "pneuservo: adaptive pneumatic servo controller (or a baseline), one compiled step per period"

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        self.bundle = read_bundle(self.resources, "controller")
        self.period = self.bundle.period
        self.ctrl = build_fmu_controller(self.bundle)
        self.is_apc = hasattr(self.ctrl, "adaptation")
        self.exported_gains = {f.name: float(getattr(self.ctrl.gains, f.name))
                               for f in dataclasses.fields(self.ctrl.gains)
                               if isinstance(getattr(self.ctrl.gains, f.name), float)}
        self.gain_values = dict(self.exported_gains)
        self.exported_adaptation = dict(self.ctrl.adaptation) if self.is_apc else {}
        self.adapt_values = dict(self.exported_adaptation)
        ref_table = self.bundle.reference
        self.ref_table = ref_table
        self.builtin_reference = ref_table is not None
        self.meas = np.zeros(N_MEAS)
        self.ref = np.zeros(N_REF) if ref_table is None else ref_table[0].copy()
        self.out = np.full(2, 5.0)
        self._reset_timing()
        x0 = float(self.ref[Ref.X_D]) if ref_table is not None else 0.0
        self.meas[Meas.X] = x0
        self.meas[Meas.P1] = self.meas[Meas.P2] = 101325.0
        self._register()

    # ------------------------------------------------------------------ variables
    def _register(self) -> None:
        meas, ref = self.meas, self.ref
        for name, idx in (("x", Meas.X), ("p1", Meas.P1), ("p2", Meas.P2)):
            self.register_variable(Real(name, causality=Fmi2Causality.input, start=float(meas[idx]),
                                        description=f"measured {name} [{CONTROLLER_UNITS[name]}]",
                                        getter=(lambda i=idx: float(meas[i])),
                                        setter=(lambda v, i=idx: self._set_input(meas, i, v))))
        for j, (name, unit) in enumerate(REFERENCE_INPUTS):
            self.register_variable(Real(name, causality=Fmi2Causality.input, start=float(ref[j]),
                                        description=f"reference {name} [{unit}] (unused with builtin_reference)",
                                        getter=(lambda i=j: float(self.ref[i])),
                                        setter=(lambda v, i=j: self._set_input(self.ref, i, v))))
        if self.ref_table is not None:
            self.register_variable(Boolean("builtin_reference", causality=Fmi2Causality.parameter,
                                           variability=Fmi2Variability.fixed, start=True,
                                           description="track the exported scenario's reference (false: the inputs)",
                                           getter=lambda: self.builtin_reference,
                                           setter=lambda v: setattr(self, "builtin_reference", bool(v))))
        for name in self.exported_gains:
            self.register_variable(Real(f"gains.{name}", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, start=self.exported_gains[name],
                                        description=f"gain {name} of the {self.bundle.scenario.controller.value} "
                                                    "controller (pneuservo rig show / docs/controller.md)",
                                        getter=(lambda n=name: self.gain_values[n]),
                                        setter=(lambda v, n=name: self.gain_values.__setitem__(n, float(v)))))
        for name in self.exported_adaptation:
            self.register_variable(Boolean(f"adapt_{name}", causality=Fmi2Causality.parameter,
                                           variability=Fmi2Variability.fixed, start=self.exported_adaptation[name],
                                           description=f"adapt {name} while running",
                                           getter=(lambda n=name: self.adapt_values[n]),
                                           setter=(lambda v, n=name: self.adapt_values.__setitem__(n, bool(v)))))
        out = self.out
        for i, name in enumerate(("u1", "u2")):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.calculated,
                                        description=f"valve {i + 1} command [V] (5 V: spool centred)",
                                        getter=(lambda i=i: self._output(out, i))))
        if self.is_apc:
            from ..control.apc_layout import ApcState

            st = lambda: self.ctrl.state  # noqa: E731 - the state array is replaced when the controller is rebuilt
            for v in (1, 2):
                for n, base in (("d_n", ApcState.DN_1), ("d_p", ApcState.DP_1), ("b0", ApcState.B0_1)):
                    idx = int(base) + 3 * (v - 1)
                    self.register_variable(Real(f"valve{v}.{n}", causality=Fmi2Causality.output,
                                                variability=Fmi2Variability.discrete, initial=Fmi2Initial.calculated,
                                                description=f"learned {n} of valve {v} [V]",
                                                getter=(lambda i=idx: self._output(st(), i))))
            for n, idx in (("m", ApcState.TH_M), ("c", ApcState.TH_M + 1), ("k", ApcState.TH_M + 2),
                           ("eta", ApcState.TH_ETA), ("fc", ApcState.TH_FC)):
                self.register_variable(Real(f"theta.{n}", causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.discrete, initial=Fmi2Initial.calculated,
                                            description=f"adapted model parameter {n} [{CONTROLLER_UNITS['theta.' + n]}]",
                                            getter=(lambda i=int(idx): self._output(st(), i))))
            self.register_variable(Integer("fault", causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete, initial=Fmi2Initial.calculated,
                                           description="1: the last sample was refused (both valves at 5 V)",
                                           getter=lambda: int(self._output(st(), int(ApcState.FAULT)))))

    # ------------------------------------------------------------------ stepping
    def _reset_timing(self) -> None:
        self._k = 0             # the sample of the current communication point
        self._stepped = -1      # the sample whose step the outputs hold
        self._fresh = False     # inputs were set at the current communication point
        self._dirty = False     # an input changed after the step of this point was taken
        self._before = self.ctrl.state.copy()

    def _set_input(self, array: np.ndarray, i: int, value: float) -> None:
        value = float(value)
        self._fresh = True
        if array[i] != value or value != value:
            array[i] = value
            if self._stepped == self._k:
                self._dirty = True

    def _compute(self) -> None:
        """The controller's step at the current communication point, on the inputs set for it."""
        k = self._k
        state = self.ctrl.state
        if self._stepped == k:  # inputs changed after the outputs were read: the step again, from before it
            np.copyto(state, self._before)
        else:
            np.copyto(self._before, state)
        self.meas[Meas.T] = k * self.period
        ref = self.ref
        if self.builtin_reference and self.ref_table is not None:
            ref = self.ref_table[min(k, len(self.ref_table) - 1)]
        self.ctrl.step_array(self.meas, ref, self.out)
        self._stepped = k
        self._dirty = False

    def _pending(self) -> bool:
        return self._stepped != self._k or self._dirty

    def _output(self, array: np.ndarray, i: int) -> float:
        # outputs read before this point's inputs were set hold the previous point's step (sample and hold)
        if self._fresh and self._pending():
            self._compute()
        return float(array[i])

    def setup_experiment(self, start_time: float, stop_time: Any, tolerance: Any) -> None:
        self._k = int(round(start_time / self.period))

    def exit_initialization_mode(self) -> None:
        changed = {n: v for n, v in self.gain_values.items() if v != self.exported_gains[n]}
        if changed:
            self.ctrl = build_fmu_controller(self.bundle, changed)
            self.exported_gains = {**self.exported_gains, **changed}
        if self.is_apc and self.adapt_values != self.ctrl.adaptation:
            self.ctrl.set_adaptation(**self.adapt_values)
        k, fresh = self._k, self._fresh  # inputs set in initialisation mode are this point's
        self._reset_timing()
        self._k, self._fresh = k, fresh

    def do_step(self, current_time: float, step_size: float) -> bool:
        if abs(step_size - self.period) > _STEP_TOLERANCE * self.period:
            self.log(f"communication step {step_size!r} s: this controller steps once per control period "
                     f"{self.period!r} s", Fmi2Status.error)
            return False
        self._k = int(round(current_time / self.period))
        if self._pending():
            self._compute()
        self._k += 1
        self._fresh = False
        return True
