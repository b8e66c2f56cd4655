"""A log's valve commands replayed on many candidate rigs at once: the compiled batch of open-loop runs of the fit.

The fit needs, for every candidate parameter set, what the rig's sensors would have read
had the rig been driven by the logged commands (the open loop of ``sim/open_loop.py``,
one run per candidate). Candidates run in blocks of :data:`~pneuservo.plant.block.LANES`
(the structure-of-arrays block of ``plant/block.py``, one vectorised RK4 substep for all
lanes by :func:`~pneuservo.plant.block.block_substep`), each substep followed by every
lane's anti-alias filters (:func:`~pneuservo.plant.sensors.sensors_update`); a rig that
cannot join a block (:func:`~pneuservo.plant.block.block_incompatibility`) runs alone
through :func:`~pneuservo.plant.rig.rig_advance_sample`. No plant equation is written
here.

What is compared with the log is the anti-alias filter's output at each sample (the
sensor reading before noise and the ADC's 12-bit steps, which would make the fit's
finite differences jump), clipped to the ADC's range as the ADC saturates.

The rig's lines (``RigParams.lines``, ``plant/lines.py``) enter as in the closed loop: their
volume through :meth:`~pneuservo.plant.rig_params.RigParams.pack` (in each chamber's dead
volume), their transport delay as a shift of the logged commands by ``D`` whole control
periods (:meth:`LogReplay.delayed_inputs`; the first ``D`` samples take the first logged
command, at which the replay's spools start). A regulator's droop is not replayed: the
logged supply pressure has it (a start rig with ``supply.droop`` needs ``p_supply`` logged).

Initial state of a replay: the rod at rest at the first measured position (the clamp
position for a blocked rod), the chamber pressures measured at the first sample, the gas
at ambient temperature, each spool at rest where its first command puts it. A log that
starts at rest (the recommended programmes do, ``identify/excitation.py``) meets this.

Synchronisation at standstills (:func:`find_rests`, :meth:`LogReplay.synchronise`): a free
rod driven open loop meets the end stops, and the plant's end stop pushes with
``max(k·δ − c·δ̇, 0)`` (``plant/mechanics.py``), which jumps by ``c·|v|`` the instant the
rod touches; the simulated outcome of an impact then depends on which RK4 stage meets the
stop, so it is not smooth in the parameters, and neither is anything after it. Where the
measured rod has stood still for :data:`REST_SAMPLES` samples the replay's rod is put at
the measured position, at rest (its chambers keep their pressure and temperature); once
both measured pressures stand still too, the chambers are set to them as well. The arrival
before each standstill is left out of the comparison (:meth:`LogReplay.excluded`). This also
keeps an open-loop rod's replay from drifting away from the measured one over a long log.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .._jit import allocating_nogil
from ..layouts import N_INPUT, N_STATE, RigInput, RigState
from ..params import ParameterError
from ..plant.block import (
    BLOCK_SIZE,
    LANES,
    ROW_INPUT,
    ROW_PARAM,
    ROW_STATE,
    block_incompatibility,
    block_substep,
    lane_rows,
)
from ..plant.rig import Rig, rig_advance_sample
from ..plant.rig_params import N_PARAM, RigParams
from ..plant.sensors import SensorState, new_sensor_state, sensors_init, sensors_update
from ..plant.valve import SPOOL_TRAVEL
from ..sim.parallel import planned_workers
from .logs import MeasuredLog

__all__ = ["LogReplay", "Rest", "find_rests", "READINGS", "REST_SAMPLES", "REST_TOLERANCE",
           "REST_PRESSURE_TOLERANCE", "ARRIVAL_SAMPLES", "SETTLE_SAMPLES"]

#: what a replay returns per sample: the filtered position (m) and chamber pressures (Pa)
READINGS = ("x", "p1", "p2")

_X, _P1, _P2 = int(RigState.X), int(RigState.P1), int(RigState.P2)
_XY, _P1Y, _P2Y = int(SensorState.X_Y), int(SensorState.P1_Y), int(SensorState.P2_Y)
_PS = int(RigInput.P_SUPPLY)
_PRESSURE_FILTER = [int(SensorState.P1_W1), int(SensorState.P1_W2), int(SensorState.P2_W1), int(SensorState.P2_W2),
                    _P1Y, _P2Y]
#: a rest: this many samples (10 ms at 1 kHz) in which the measured rod ...
REST_SAMPLES = 10
#: ... moves less than this, m (a few ADC steps of the default potentiometer) ...
REST_TOLERANCE = 4.0e-5
#: ... and each chamber pressure less than this, Pa
REST_PRESSURE_TOLERANCE = 3.0e3
#: samples before a standstill left out of the comparison (the arrival, possibly an impact) ...
ARRIVAL_SAMPLES = 20
#: ... and after the replay's rod was put there (the chambers settle from the impact)
SETTLE_SAMPLES = 30


@allocating_nogil
def _replay_block(W, inputs, lane_supply, sp, h, n_sub, sstates, out, k0, k1):
    """Run every lane of block ``W`` from sample ``k0`` to ``k1``.

    ``W`` holds each lane's state and packed parameters (float64[BLOCK_SIZE]); ``inputs``
    (n, N_INPUT) the logged inputs, shared by the lanes, held over each sample;
    ``lane_supply`` (LANES,) each lane's supply pressure, Pa, or NaN to take the logged one;
    ``sstates`` (LANES, N_SENSOR_STATE) the lanes' filter states. Writes the filtered
    position and pressures of samples k0 … k1 into ``out[j, k]`` (shape (LANES, n + 1, 3)).
    """
    xl = np.zeros(N_STATE)
    for k in range(k0, k1 + 1):
        for j in range(LANES):
            out[j, k, 0] = sstates[j, _XY]
            out[j, k, 1] = sstates[j, _P1Y]
            out[j, k, 2] = sstates[j, _P2Y]
        if k == k1:
            break
        for i in range(N_INPUT):
            v = inputs[k, i]
            for j in range(LANES):
                W[(ROW_INPUT + i) * LANES + j] = v
        for j in range(LANES):
            if lane_supply[j] == lane_supply[j]:  # not NaN: the lane's own supply
                W[(ROW_INPUT + _PS) * LANES + j] = lane_supply[j]
        for _ in range(n_sub):
            block_substep(W, h)
            for j in range(LANES):
                xl[_X] = W[(ROW_STATE + _X) * LANES + j]
                xl[_P1] = W[(ROW_STATE + _P1) * LANES + j]
                xl[_P2] = W[(ROW_STATE + _P2) * LANES + j]
                sensors_update(xl, sp, h, sstates[j])


@allocating_nogil
def _replay_one(x, inputs, supply, p, sp, h, n_sub, sstate, out, k0, k1):
    """One rig from sample ``k0`` to ``k1`` (:func:`rig_advance_sample`); ``supply`` Pa, or NaN for
    the logged one. Writes the filtered readings of samples k0 … k1 into ``out[k]`` (shape (n + 1, 3))."""
    period = h * n_sub
    inp = np.zeros(N_INPUT)
    for k in range(k0, k1 + 1):
        out[k, 0] = sstate[_XY]
        out[k, 1] = sstate[_P1Y]
        out[k, 2] = sstate[_P2Y]
        if k == k1:
            break
        for i in range(N_INPUT):
            inp[i] = inputs[k, i]
        if supply == supply:
            inp[_PS] = supply
        rig_advance_sample(k * period, x, inp, p, sp, h, n_sub, sstate)


def _line_value(values: np.ndarray, idx: np.ndarray, at: int) -> float:
    """A line fitted through ``values[idx]`` (finite ones), evaluated at sample ``at``."""
    idx = idx[np.isfinite(values[idx])]
    if idx.size == 0:
        return float("nan")
    if idx.size < 3:
        return float(values[idx[-1]])
    slope, intercept = np.polyfit(idx.astype(np.float64), values[idx], 1)
    return float(intercept + slope * at)


@dataclass(frozen=True)
class Rest:
    """A moment at which the replay of a free-rod log is put where the measured rod stands.

    Attributes
    ----------
    arrival : int
        First sample of the stretch in which the measured rod stood still (after its
        arrival, perhaps an impact on an end stop).
    sync : int
        Sample at which the replay's rod is set to the measured position, at rest.
    position : float
        The measured position there, m.
    p1, p2 : float
        The measured pressures there, Pa, when they too stood still (the chambers are then
        set as well); NaN otherwise.
    """

    arrival: int
    sync: int
    position: float
    p1: float = float("nan")
    p2: float = float("nan")

    @property
    def full(self) -> bool:
        """The chambers are synchronised too."""
        return self.p1 == self.p1


def _spans(values: np.ndarray) -> np.ndarray:
    """For each sample k ≥ REST_SAMPLES − 1: max − min of the trailing window of REST_SAMPLES (NaN if any is NaN)."""
    win = np.lib.stride_tricks.sliding_window_view(values, REST_SAMPLES)
    with np.errstate(invalid="ignore"):
        return np.max(win, axis=1) - np.min(win, axis=1)


def find_rests(log: MeasuredLog, position_lsb: float, pressure_lsb: float) -> list[Rest]:
    """Where the replay of a free-rod log is synchronised to the measurement.

    A stretch of standing still begins where the measured position has moved less than
    :data:`REST_TOLERANCE` (or three ADC steps) over :data:`REST_SAMPLES` samples and ends
    where it moves more than twice that (hysteresis: noise at the threshold does not start
    a new stretch). In each stretch the replay's rod is put at the measured position once,
    at its first still window; and once more, with both chambers, at the first window in
    which each pressure also moved less than :data:`REST_PRESSURE_TOLERANCE` (or ten ADC
    steps): the chambers are then near equilibrium, so the measured values are their state
    (the anti-alias filter's lag no longer matters).
    """
    if log.blocked:
        return []
    x_tol = max(REST_TOLERANCE, 3.0 * position_lsb)
    p_tol = max(REST_PRESSURE_TOLERANCE, 10.0 * pressure_lsb)
    x_span = _spans(log.x)
    p_still = (_spans(log.p1) <= p_tol) & (_spans(log.p2) <= p_tol)
    rests: list[Rest] = []
    arrival = -1
    full = False
    for w in range(len(x_span)):
        k = w + REST_SAMPLES - 1
        if arrival >= 0 and not x_span[w] <= 2.0 * x_tol:  # NaN ends a stretch too
            arrival = -1
        if arrival < 0:
            if x_span[w] <= x_tol and k < log.n - 1:
                arrival, full = w, False
                rests.append(Rest(arrival=w, sync=k, position=float(np.mean(log.x[w:k + 1]))))
            continue
        if not full and p_still[w] and k < log.n - 1:
            idx = np.arange(w, k + 1)
            rests.append(Rest(arrival=arrival, sync=k, position=float(np.mean(log.x[idx])),
                              p1=_line_value(log.p1, idx, k), p2=_line_value(log.p2, idx, k)))
            full = True
    return rests


def _start_value(values: np.ndarray) -> float:
    """The signal at the start: its first finite sample (a fit through the first few is biased when a
    chamber starts filling at once, as from atmosphere through the leakage)."""
    finite = np.flatnonzero(np.isfinite(values))
    return float(values[finite[0]]) if finite.size else float("nan")


class LogReplay:
    """One log, ready to be replayed on candidate rigs.

    Parameters
    ----------
    log : MeasuredLog
        The log.
    start : RigParams
        The starting rig: its control period, substeps and sensors are those of every
        candidate (they are not fitted).

    Raises
    ------
    ParameterError
        The start rig's supply has a ripple (``supply.ripple_amplitude``, Pa) but the log has
        no supply pressure to take it from.
    """

    def __init__(self, log: MeasuredLog, start: RigParams):
        # the replay's supply is the logged one or a constant: a ripple it cannot reproduce
        # is refused here, before the fit, rather than ignored (the ripple is not fitted, so
        # every candidate has the start's)
        if log.p_supply is None and start.supply.ripple_amplitude != 0.0:
            raise ParameterError(f"{log.source}: no supply pressure logged (p_supply), but the start rig's supply has a "
                                 f"ripple (supply.ripple_amplitude = {start.supply.ripple_amplitude:g} Pa); log p_supply "
                                 "or set ripple_amplitude = 0 in the --start rig")
        if log.p_supply is None and start.supply.droop != 0.0:
            raise ParameterError(f"{log.source}: no supply pressure logged (p_supply), but the start rig's supply droops "
                                 f"(supply.droop = {start.supply.droop:g} Pa/(kg/s)), which the replay does not simulate; "
                                 "log p_supply or set droop = 0 in the --start rig")
        self.log = log
        self.n = log.n
        inputs = np.zeros((log.n - 1, N_INPUT))
        inputs[:, RigInput.U1] = log.u1[:-1]
        inputs[:, RigInput.U2] = log.u2[:-1]
        inputs[:, RigInput.F_EXT] = log.f_ext[:-1]
        inputs[:, RigInput.P_SUPPLY] = log.p_supply[:-1] if log.p_supply is not None else np.nan
        self.inputs = np.ascontiguousarray(inputs)
        self._delayed = {0: self.inputs}
        self.supply_logged = log.p_supply is not None
        self.sp = start.pack_sensors()
        self.h = start.substep
        self.n_sub = start.substeps
        self.period = start.control_period
        self.position0 = log.clamp_position() if log.blocked else _start_value(log.x)
        self.p10 = _start_value(log.p1)
        self.p20 = _start_value(log.p2)
        self.z10 = float(np.clip(log.u1[0] - SPOOL_TRAVEL, -SPOOL_TRAVEL, SPOOL_TRAVEL))
        self.z20 = float(np.clip(log.u2[0] - SPOOL_TRAVEL, -SPOOL_TRAVEL, SPOOL_TRAVEL))
        sensors = start.sensors
        self.low = np.array([0.0, sensors.pressure_min, sensors.pressure_min])
        self.high = np.array([sensors.position_range, sensors.pressure_max, sensors.pressure_max])
        self.rests = find_rests(log, sensors.position_lsb, sensors.pressure_lsb)

    def excluded(self) -> np.ndarray:
        """True at the samples left out of the comparison: each arrival at a standstill (where an
        end-stop impact may be: its simulated outcome is not continuous in the parameters, as the
        stop's damper engages at once, ``plant/mechanics.py``) until :data:`SETTLE_SAMPLES` after
        the replay's rod was put there."""
        mask = np.zeros(self.n, dtype=bool)
        for r in self.rests:
            if not r.full:
                mask[max(r.arrival - ARRIVAL_SAMPLES, 0):r.sync + SETTLE_SAMPLES + 1] = True
        return mask

    def rig_for(self, rig: RigParams) -> RigParams:
        """``rig`` as it was during this log: clamped at the measured position for a blocked-rod log."""
        mech = rig.mechanics
        if self.log.blocked:
            position = min(max(self.position0, 0.0), rig.cylinder.stroke)
            if not mech.blocked or mech.blocked_position != position:
                return dataclasses.replace(rig, mechanics=dataclasses.replace(mech, blocked=True, blocked_position=position))
        elif mech.blocked:
            return dataclasses.replace(rig, mechanics=dataclasses.replace(mech, blocked=False))
        return rig

    def initial_state(self, rig: RigParams) -> np.ndarray:
        """The replay's initial state on ``rig`` (this log's variant, :meth:`rig_for`)."""
        position = min(max(self.position0, 0.0), rig.cylinder.stroke)
        x = Rig(rig).initial_state(position=position, p1=max(self.p10, 1.0), p2=max(self.p20, 1.0))
        x[RigState.Z1] = self.z10
        x[RigState.Z2] = self.z20
        return x

    def synchronise(self, rig: Rig, x: np.ndarray, sstate: np.ndarray, rest: Rest) -> None:
        """Put the replay (state ``x``, filters ``sstate``, in place) where the measured rod stands at ``rest``.

        Position := the measured one, velocity := 0; with a full rest the pressures too.
        Each chamber's gas keeps the replay's temperature (its air mass follows, by the ideal
        gas law as in :meth:`Rig.initial_state`); the spools go on. The position's
        anti-alias filter restarts in steady state (the rod stood still for
        :data:`REST_SAMPLES` samples), the pressures' only at a full rest.
        """
        t1, t2 = rig.temperatures(x)
        position = min(max(rest.position, 0.0), rig.params.cylinder.stroke)
        v1, v2 = rig.volumes(position)
        r_gas = rig.params.gas.gas_constant
        x[RigState.X] = position
        x[RigState.V] = 0.0
        if rest.full:
            x[RigState.P1] = rest.p1
            x[RigState.P2] = rest.p2
        x[RigState.M1] = x[RigState.P1] * v1 / (r_gas * t1)
        x[RigState.M2] = x[RigState.P2] * v2 / (r_gas * t2)
        kept = sstate[_PRESSURE_FILTER].copy()
        sensors_init(x, self.sp, sstate[SensorState.T], sstate)
        if not rest.full:
            sstate[_PRESSURE_FILTER] = kept

    def delayed_inputs(self, periods: int) -> np.ndarray:
        """The logged inputs with the valve commands ``periods`` control periods late (the lines'
        transport delay): sample k takes the command of k − periods, the first ``periods``
        samples the first logged command. Built once per delay."""
        out = self._delayed.get(periods)
        if out is None:
            out = self.inputs.copy()
            n = out.shape[0]
            for col in (RigInput.U1, RigInput.U2):
                out[min(periods, n):, col] = self.inputs[:max(n - periods, 0), col]
                out[:periods, col] = self.inputs[0, col]
            out = self._delayed[periods] = np.ascontiguousarray(out)
        return out

    def supply_of(self, rig: RigParams) -> float:
        """Supply pressure of the replay on ``rig``, Pa: NaN when the log's own is used."""
        return np.nan if self.supply_logged else rig.supply.pressure + 0.0

    def _segments(self) -> list[tuple[int, int, Rest | None]]:
        """``(k0, k1, rest at k0)``: the stretches between synchronisations."""
        bounds = [0] + [r.sync for r in self.rests] + [self.n - 1]
        rests: list[Rest | None] = [None, *self.rests]
        return [(bounds[i], bounds[i + 1], rests[i]) for i in range(len(bounds) - 1)]

    def run(self, rigs: list[RigParams], delay: int | None = None, workers: int | None = None) -> np.ndarray:
        """The filtered readings of every rig, shape (len(rigs), n, 3): x (m), p1, p2 (Pa), clipped to the ADC range.

        ``rigs`` are this log's variants (:meth:`rig_for`). A run whose state became
        non-finite has NaN from there on. ``delay``: the lines' transport delay of every run,
        whole control periods (default: each rig's own, ``RigParams.line_delay_periods``).
        ``workers``: threads running the independent runs (each block, each rig alone) at once,
        default one per CPU; the readings do not depend on it (each run is computed as alone).
        """
        out = np.empty((len(rigs), self.n, 3))
        packed = [r.pack() for r in rigs]
        if not self.supply_logged and any(r.supply.ripple_amplitude != 0.0 or r.supply.droop != 0.0 for r in rigs):
            # the start rig's ripple and droop are refused in __init__; this is a caller's rig with its own
            raise ValueError("LogReplay.run: a supply ripple or droop needs the logged supply pressure")
        delays = [r.line_delay_periods if delay is None else int(delay) for r in rigs]
        together = [i for i, p in enumerate(packed) if block_incompatibility(p) is None]
        if len(together) <= 2:  # a block costs about three single runs: not worth it for one or two
            together = []
        alone = [i for i in range(len(rigs)) if i not in set(together)]
        # the lanes of a block share their inputs: one block per delay
        by_delay: dict[int, list[int]] = {}
        for i in together:
            by_delay.setdefault(delays[i], []).append(i)
        chunks = [(d, members[first:first + LANES]) for d, members in by_delay.items()
                  for first in range(0, len(members), LANES)]
        for d in set(delays):
            self.delayed_inputs(d)  # built here, before the threads share the cache
        tasks = [(self._run_block, (rigs, packed, d, chunk, out)) for d, chunk in chunks]
        tasks += [(self._run_alone, (rigs[i], packed[i], delays[i], out[i])) for i in alone]
        threads = planned_workers(workers, "local", len(tasks))
        if threads <= 1:
            for fn, args in tasks:
                fn(*args)
        else:
            # the kernels release the GIL (allocating_nogil); the pool ends with this call, so no
            # thread outlives it (a later process pool may then fork: sim/parallel.py)
            with ThreadPoolExecutor(max_workers=threads) as pool:
                for future in [pool.submit(fn, *args) for fn, args in tasks]:
                    future.result()
        np.clip(out, self.low, self.high, out=out)
        return out

    def _run_alone(self, rig: RigParams, packed: np.ndarray, delay: int, out: np.ndarray) -> None:
        """One rig's run through every segment into ``out`` (n, 3)."""
        plant = Rig(rig)
        x = self.initial_state(rig)
        sstate = new_sensor_state()
        supply = self.supply_of(rig)
        inputs = self.delayed_inputs(delay)
        sensors_init(x, self.sp, 0.0, sstate)
        for k0, k1, rest in self._segments():
            if rest is not None:
                self.synchronise(plant, x, sstate, rest)
            _replay_one(x, inputs, supply, packed, self.sp, self.h, self.n_sub, sstate, out, k0, k1)

    def _run_block(self, rigs: list[RigParams], packed: list[np.ndarray], delay: int, chunk: list[int],
                   out: np.ndarray) -> None:
        """The rigs ``chunk`` (indices into ``rigs``, at most LANES, all with ``delay``) as one block, into ``out[chunk]``."""
        inputs = self.delayed_inputs(delay)
        lanes = chunk + [chunk[0]] * (LANES - len(chunk))  # spare lanes repeat the first run
        plants = [Rig(rigs[i]) for i in lanes]
        block = np.zeros(BLOCK_SIZE)
        sstates = np.zeros((LANES, len(new_sensor_state())))
        supply = np.array([self.supply_of(rigs[i]) for i in lanes])
        for j, i in enumerate(lanes):
            x0 = self.initial_state(rigs[i])
            block[lane_rows(ROW_STATE, N_STATE, j)] = x0
            block[lane_rows(ROW_PARAM, N_PARAM, j)] = packed[i]
            sensors_init(x0, self.sp, 0.0, sstates[j])
        lane_out = np.empty((LANES, self.n, 3))
        for k0, k1, rest in self._segments():
            for j in range(LANES):
                if rest is not None:
                    rows = lane_rows(ROW_STATE, N_STATE, j)
                    x = block[rows].copy()
                    self.synchronise(plants[j], x, sstates[j], rest)
                    block[rows] = x
            _replay_block(block, inputs, supply, self.sp, self.h, self.n_sub, sstates, lane_out, k0, k1)
        out[chunk] = lane_out[: len(chunk)]
