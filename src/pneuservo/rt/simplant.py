"""pneuservo's simulated rig, one control sample at a time: the plant side of the ``sim`` backend and of the HIL server.

It runs the very pieces of ``sim/closed_loop.py``'s loop in the same order, so a run of a plan
through the runtime reproduces the simulated run of that plan (:func:`pneuservo.runs.run`) bit for bit:

1. :func:`~pneuservo.sim.closed_loop.read_sensors`: the sensors at sample k (anti-alias filter
   state, noise row k, 12-bit ADC), ``meas[T] = k·T``;
2. (the controller, elsewhere);
3. :func:`~pneuservo.sim.closed_loop.apply_command`: 12-bit DAC, the optional one-sample
   computation delay, the lines' transport delay, the regulator's droop, the scenario's
   disturbance inputs and valve wear;
4. ``rig_advance_sample``: the plant's RK4 substeps with the anti-alias filters.

The tables (noise, disturbances) come from the :class:`~pneuservo.sim.run.RunSetup` that
:func:`~pneuservo.sim.instance.instantiate` builds from the plan (the scenario's seed). Past the end of
the tables (a HIL server kept running longer than its scenario) the plant goes on with no
sensor noise and the last disturbance row, and flags its samples.
"""

from __future__ import annotations

import math

import numpy as np

from ..constants import SAFE_COMMAND
from ..layouts import N_INPUT, N_MEAS, Meas, RigInput, RigState
from ..plant import rig_advance_sample
from ..sim.closed_loop import N_COL, RecordColumn, apply_command, command_memory, read_sensors, state_is_finite
from .io import N_TRUTH

__all__ = ["SimPlant", "PlantDiverged"]

_TRUTH_STATE = (RigState.X, RigState.V, RigState.P1, RigState.P2, RigState.Z1, RigState.Z2)
_F_EXT, _P_SUPPLY = 6, 7  # positions of f_ext, p_supply in pneuservo.rt.io.TRUTH_NAMES


class PlantDiverged(RuntimeError):
    """The simulated plant's state became non-finite."""


class SimPlant:
    """The plant of one :class:`~pneuservo.sim.run.RunSetup`, advanced sample by sample.

    Parameters
    ----------
    setup : RunSetup
        A plan's set-up (:func:`pneuservo.sim.instance.instantiate`); its arrays (state, sensor
        state, plant parameters) advance in place.
    """

    def __init__(self, setup):
        a = setup.arrays
        self.arrays = a
        self.setup = setup
        self.period = a.period
        self.n = a.n_samples
        self.k = 0
        self.meas = np.empty(N_MEAS)
        self.truth = np.full(N_TRUTH, np.nan)
        self.last_inputs = np.full(4, np.nan)  # u1, u2 at the valves, f_ext, p_supply during the last period
        self._inp = np.empty(N_INPUT)
        self._cmd = np.full(2, SAFE_COMMAND)
        self._u_hist, self._supply_lag = command_memory(a.delay, a.line_delay)
        self._rec = np.empty((self.n, N_COL))
        # one-row tables for samples past the end of the scenario
        self._noise_tail = np.zeros((1, a.noise.shape[1]))
        self._dist_tail = np.ascontiguousarray(a.dist[-1:])
        self._rec_tail = np.empty((1, N_COL))
        self.diverged = False
        self._warm_up()

    def _warm_up(self) -> None:
        """Load every kernel of a sample now, on scratch copies: a first call can take seconds (the
        Numba cache), which must not happen in the first period of a real-time run."""
        a = self.arrays
        x, sstate, plant_p = a.x.copy(), a.sstate.copy(), a.plant_p.copy()
        meas, inp = np.empty(N_MEAS), np.empty(N_INPUT)
        read_sensors(0, a.period, sstate, a.sensor_p, self._noise_tail, meas)
        apply_command(0, x, self._cmd.copy(), self._u_hist.copy(), bool(a.delay), int(a.line_delay), self._supply_lag.copy(),
                      float(a.droop), float(a.droop_decay), plant_p, a.sensor_p, self._dist_tail, a.drift_idx, a.drift_base,
                      inp, self._rec_tail, meas)
        rig_advance_sample(0.0, x, inp, plant_p, a.sensor_p, a.h, a.n_sub, sstate)
        state_is_finite(x)

    @property
    def past_end(self) -> bool:
        """The plant is past the end of its scenario's tables."""
        return self.k >= self.n

    def sample(self) -> np.ndarray:
        """The sensors' reading at the current sample (``meas``, layout :class:`~pneuservo.layouts.Meas`);
        :attr:`truth` holds the plant state at that instant."""
        a = self.arrays
        k = self.k
        if k < self.n:
            read_sensors(k, a.period, a.sstate, a.sensor_p, a.noise, self.meas)
        else:
            read_sensors(0, a.period, a.sstate, a.sensor_p, self._noise_tail, self.meas)
            self.meas[Meas.T] = k * a.period
        x, tr = a.x, self.truth
        for j, s in enumerate(_TRUTH_STATE):
            tr[j] = x[s]
        tr[_F_EXT] = tr[_P_SUPPLY] = math.nan  # known once the period's inputs are applied
        return self.meas

    def apply(self, u1: float, u2: float) -> tuple[float, float]:
        """Apply the commands (V) for the current period and advance the plant by one period.

        Returns the voltages the valves get (after the 12-bit DAC and the optional
        computation delay; with lines, the chambers see them ``line_delay`` periods later).

        Raises
        ------
        PlantDiverged
            The plant state became non-finite during the period.
        """
        a = self.arrays
        k = self.k
        cmd = self._cmd
        cmd[0] = u1
        cmd[1] = u2
        inp = self._inp
        if k < self.n:
            apply_command(k, a.x, cmd, self._u_hist, bool(a.delay), int(a.line_delay), self._supply_lag, float(a.droop),
                          float(a.droop_decay), a.plant_p, a.sensor_p, a.dist, a.drift_idx, a.drift_base, inp, self._rec,
                          self.meas)
        else:
            apply_command(0, a.x, cmd, self._u_hist, bool(a.delay), int(a.line_delay), self._supply_lag, float(a.droop),
                          float(a.droop_decay), a.plant_p, a.sensor_p, self._dist_tail, a.drift_idx, a.drift_base, inp,
                          self._rec_tail, self.meas)
        rig_advance_sample(k * a.period, a.x, inp, a.plant_p, a.sensor_p, a.h, a.n_sub, a.sstate)
        self.k = k + 1
        last = self.last_inputs
        # the valves' commands as the run's record has them (the lines delay them further on the way to the chambers)
        row = self._rec[k] if k < self.n else self._rec_tail[0]
        last[0], last[1] = row[RecordColumn.U1], row[RecordColumn.U2]
        last[2], last[3] = inp[RigInput.F_EXT], inp[RigInput.P_SUPPLY]
        self.truth[_F_EXT], self.truth[_P_SUPPLY] = last[2], last[3]
        if not state_is_finite(a.x):
            self.diverged = True
            raise PlantDiverged(f"the simulated plant's state became non-finite during sample {k} "
                                f"(t = {k * a.period:.4f} s)")
        return last[0], last[1]
