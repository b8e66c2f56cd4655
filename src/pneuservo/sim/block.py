"""The closed loop for a block of runs at once, the plant vectorised across runs.

A batch of similar runs (same controller, duration and step sizes; different rigs,
seeds, references or gains) spends nearly all its time in the plant's RK4 substeps.
Here :data:`~pneuservo.plant.block.LANES` runs advance together: per control sample,
each run's sensor sampling, controller, DAC and recording run exactly as in
:mod:`~pneuservo.sim.closed_loop` (the same compiled functions, one lane after the
other), then :func:`~pneuservo.plant.block.block_advance` advances all plants and their
anti-alias filters at once with SIMD instructions. Results equal single runs bit for bit
(tested).

:func:`run_setups` is the entry point: it groups :class:`~pneuservo.sim.run.RunSetup`
objects into blocks (:func:`block_key`), pads a short block with copies of its last run,
runs blocks through the block kernel and anything else through the single-run kernel.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from .._jit import kernel
from .._numba_cache import is_cached
from ..constants import SAFE_COMMAND
from ..control.apc_kernel import apc_step
from ..control.baselines import pid_step, smc_step
from ..layouts import N_INPUT, N_MEAS, N_STATE
from ..plant.block import (
    BLOCK_SIZE,
    FILTER_COEFS,
    LANES,
    N_FILTER,
    N_FILTER_COEF,
    ROW_FILTER,
    ROW_FILTER_COEF,
    ROW_INPUT,
    ROW_PARAM,
    ROW_STATE,
    block_advance,
    block_incompatibility,
    lane_rows,
)
from ..plant.rig_params import N_PARAM
from ..plant.sensors import SensorParam, SensorState
from ..plant.valve import INV_SPAN_OFFSET
from .closed_loop import N_COL, _record_controller, apply_command, command_memory, read_sensors, run_kernel_loop
from .disturbances import DistColumn

__all__ = ["block_key", "run_block", "run_setups", "kernels_compiled"]


@kernel
def _lane_to_block(W, j, inp, plant_p, drift_idx):
    """Write lane j's inputs and the parameters :func:`.closed_loop.apply_command` may change (the valve
    overlaps under wear, with their derived 1/span) into the block."""
    for i in range(N_INPUT):
        W[(ROW_INPUT + i) * LANES + j] = inp[i]
    for v in range(2):
        for q in range(2):
            i = drift_idx[v, q]
            W[(ROW_PARAM + i) * LANES + j] = plant_p[i]
            W[(ROW_PARAM + i + INV_SPAN_OFFSET) * LANES + j] = plant_p[i + INV_SPAN_OFFSET]


@kernel
def _lane_state(W, j, x):
    """Copy lane j's plant state out of the block into ``x``."""
    for i in range(N_STATE):
        x[i] = W[(ROW_STATE + i) * LANES + j]


@kernel
def _check_lanes(W, k, n_active, diverged):
    """Mark in ``diverged`` (int64[LANES], -1 = finite so far) the active lanes whose plant state is no
    longer finite after sample k (their first non-finite sample is k + 1)."""
    for j in range(n_active):
        if diverged[j] < 0:
            for i in range(N_STATE):
                if not math.isfinite(W[(ROW_STATE + i) * LANES + j]):
                    diverged[j] = k + 1
                    break


@kernel
def _advance_block(W, n_active, sstate, h, n_sub):
    """Step 4 for every lane: n_sub vectorised RK4 substeps with the anti-alias filters
    (:func:`~pneuservo.plant.block.block_advance`), then the active lanes' filter states
    and time into their sensor state (where sampling reads them)."""
    block_advance(W, h, n_sub)
    for j in range(n_active):
        _lane_filters(W, j, sstate[j])
        for _ in range(n_sub):
            sstate[j][SensorState.T] += h


@kernel
def _lane_filters(W, j, sstate):
    """Copy lane j's filter memories and outputs out of the block into its sensor state."""
    for i in range(N_FILTER):
        sstate[i] = W[(ROW_FILTER + i) * LANES + j]


# One block kernel per controller, as in closed_loop (a first batch compiles only the
# controller it uses; a factory closing over the step function would give the three one
# shared cache entry, which Numba then overwrites in turn: tried, recompiled every run).
# Per-lane arrays are stacked along a first axis of length LANES (among them each lane's
# lines' delay, command history and supply droop: lanes may differ in them); the reference and
# disturbance tables are shared (``ref[ref_lane[j]]``: runs of one scenario read one table).
# Only the first ``n_active`` lanes are runs: the others (padding of a short block) keep
# their initial inputs and are neither sampled, controlled nor recorded. Each lane's record
# table is ``rec[j]``, (n, columns) in row order.
# Without reference counting (_nrt=False, scratch arrays passed in), like the single-run
# loop's pieces: the kernels take ~15 per-lane views per sample, none of which needs it.


@kernel
def _block_apc(n, n_active, period, W, plant_p, sensor_p, sstate, cstate, cparams, ref, ref_lane, dist, dist_lane,
               noise, drift_idx, drift_base, n_sub, h, delay, line_delay, u_hist, supply_lag, droop, droop_decay,
               rec_state_idx, rec, meas, out, inp, x, diverged):
    """n samples of up to LANES runs with the paper's controller, all state in place."""
    for k in range(n):
        for j in range(n_active):
            _lane_state(W, j, x)
            read_sensors(k, period, sstate[j], sensor_p[j], noise[j], meas)
            apc_step(cstate[j], cparams[j], meas, ref[ref_lane[j], k], out)
            _record_controller(k, cstate[j], rec_state_idx, rec[j])
            apply_command(k, x, out, u_hist[j], delay, line_delay[j], supply_lag[j], droop[j], droop_decay[j], plant_p[j],
                          sensor_p[j], dist[dist_lane[j]], drift_idx[j], drift_base[j], inp, rec[j], meas)
            _lane_to_block(W, j, inp, plant_p[j], drift_idx[j])
        _advance_block(W, n_active, sstate, h, n_sub)
        _check_lanes(W, k, n_active, diverged)


@kernel
def _block_pid(n, n_active, period, W, plant_p, sensor_p, sstate, cstate, cparams, ref, ref_lane, dist, dist_lane,
               noise, drift_idx, drift_base, n_sub, h, delay, line_delay, u_hist, supply_lag, droop, droop_decay,
               rec_state_idx, rec, meas, out, inp, x, diverged):
    """As :func:`_block_apc` with the PID baselines."""
    for k in range(n):
        for j in range(n_active):
            _lane_state(W, j, x)
            read_sensors(k, period, sstate[j], sensor_p[j], noise[j], meas)
            pid_step(cstate[j], cparams[j], meas, ref[ref_lane[j], k], out)
            _record_controller(k, cstate[j], rec_state_idx, rec[j])
            apply_command(k, x, out, u_hist[j], delay, line_delay[j], supply_lag[j], droop[j], droop_decay[j], plant_p[j],
                          sensor_p[j], dist[dist_lane[j]], drift_idx[j], drift_base[j], inp, rec[j], meas)
            _lane_to_block(W, j, inp, plant_p[j], drift_idx[j])
        _advance_block(W, n_active, sstate, h, n_sub)
        _check_lanes(W, k, n_active, diverged)


@kernel
def _block_smc(n, n_active, period, W, plant_p, sensor_p, sstate, cstate, cparams, ref, ref_lane, dist, dist_lane,
               noise, drift_idx, drift_base, n_sub, h, delay, line_delay, u_hist, supply_lag, droop, droop_decay,
               rec_state_idx, rec, meas, out, inp, x, diverged):
    """As :func:`_block_apc` with the sliding-mode baseline."""
    for k in range(n):
        for j in range(n_active):
            _lane_state(W, j, x)
            read_sensors(k, period, sstate[j], sensor_p[j], noise[j], meas)
            smc_step(cstate[j], cparams[j], meas, ref[ref_lane[j], k], out)
            _record_controller(k, cstate[j], rec_state_idx, rec[j])
            apply_command(k, x, out, u_hist[j], delay, line_delay[j], supply_lag[j], droop[j], droop_decay[j], plant_p[j],
                          sensor_p[j], dist[dist_lane[j]], drift_idx[j], drift_base[j], inp, rec[j], meas)
            _lane_to_block(W, j, inp, plant_p[j], drift_idx[j])
        _advance_block(W, n_active, sstate, h, n_sub)
        _check_lanes(W, k, n_active, diverged)


_BLOCK_KERNELS = {0: _block_apc, 1: _block_pid, 2: _block_smc}


def kernels_compiled(kinds: Any = None) -> bool:
    """Whether the block kernels of the controllers ``kinds`` (an iterable of
    :class:`~pneuservo.sim.closed_loop.KernelController`; None: all three) are ready without
    compiling (in this process or this machine's kernel cache): False before a first batch
    with them, which compiles the vectorised kernels for several seconds."""
    blocks = _BLOCK_KERNELS.values() if kinds is None else [_BLOCK_KERNELS[int(k)] for k in kinds]
    return all(is_cached(k) for k in blocks)


def block_key(setup: Any) -> tuple | None:
    """What runs must share to run in one block, or None if this run must run alone.

    Equal: controller kernel, number of samples, control period, substeps, step size,
    computation delay, recorded controller columns and the controller's array sizes (the
    lines' delay and the supply droop may differ: each lane has its own).
    A rig with a subsonic index other than 0.5 or a Stribeck peak runs alone
    (:func:`~pneuservo.plant.block.block_incompatibility`).
    """
    a, c = setup.arrays, setup.controller
    if block_incompatibility(a.plant_p, a.sensor_p) is not None:
        return None
    if abs(a.h - a.sensor_p[SensorParam.H]) > 1e-9 * a.sensor_p[SensorParam.H]:
        return None  # the single-run kernel raises the clear error
    return (int(c.kind), a.n_samples, a.period, a.n_sub, a.h, bool(a.delay), tuple(c.record_index),
            c.state.shape, c.params.shape, a.dist.shape[1])


class Workspace:
    """Arrays reused from block to block (fresh memory costs a page fault per 4 kB, which
    on a virtual machine is a third of a block's run time)."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}

    def clear(self) -> None:
        """Release the arrays."""
        self._arrays.clear()

    @property
    def nbytes(self) -> int:
        """Bytes held."""
        return sum(a.nbytes for a in self._arrays.values())

    def get(self, name: str, shape: tuple[int, ...], dtype: Any = np.float64) -> np.ndarray:
        a = self._arrays.get(name)
        if a is None or a.shape != shape or a.dtype != dtype:
            a = self._arrays[name] = np.empty(shape, dtype=dtype)
        return a


def _shared_tables(ws: Workspace, name: str, tables: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The distinct tables of a block's lanes as one (n_tables, n, columns) array and each
    lane's index into it: a view of the one table when all lanes share it (no copy)."""
    distinct: dict[int, int] = {}
    lane = np.zeros(LANES, dtype=np.int64)
    for j, tab in enumerate(tables):
        lane[j] = distinct.setdefault(id(tab), len(distinct))
    if len(distinct) == 1 and tables[0].flags.c_contiguous:
        return tables[0][np.newaxis], lane
    first = {i: tab for tab in tables for i in (distinct[id(tab)],)}
    out = ws.get(name, (len(distinct), *tables[0].shape))
    for i, tab in first.items():
        out[i] = tab
    return out, lane


def run_block(setups: Sequence[Any], workspace: Workspace | None = None) -> list[tuple[np.ndarray, int]]:
    """Run up to :data:`LANES` setups with equal :func:`block_key` together.

    Returns each one's record table and first non-finite sample (-1: none), as
    :func:`~pneuservo.sim.closed_loop.run_kernel_loop` does (a lane whose state turns
    non-finite keeps running on NaN; its table is not valid from that sample on), and leaves each setup's plant, sensor and controller state where a single run
    would (so, e.g., a learned deadband can be read from the controller afterwards).
    A setup whose noise is not drawn yet (a batch's: :mod:`pneuservo.sim.batch`)
    gets it drawn into the block's memory. With a ``workspace`` the tables (and such
    noise) are views into its arrays, valid until its next use.
    """
    from .noise import draw_noise

    setups = list(setups)
    n_active = len(setups)
    if not 1 <= n_active <= LANES:
        raise ValueError(f"run_block: {n_active} setups; a block holds 1 to {LANES}")
    keys = {block_key(s) for s in setups}
    if None in keys or len(keys) != 1:
        raise ValueError("run_block: the setups do not share one block_key")
    ws = Workspace() if workspace is None else workspace
    lanes = setups + [setups[-1]] * (LANES - n_active)  # padding lanes: plant only, from the last run's start
    a0, c0 = lanes[0].arrays, lanes[0].controller
    n = a0.n_samples

    def stack(name: str, get: Callable[[Any], np.ndarray], dtype: Any = np.float64) -> np.ndarray:
        first = np.asarray(get(lanes[0]))
        out = ws.get(name, (LANES, *first.shape), dtype)
        for j, s in enumerate(lanes):
            out[j] = get(s)
        return out

    plant_p = stack("plant_p", lambda s: s.arrays.plant_p)
    sensor_p = stack("sensor_p", lambda s: s.arrays.sensor_p)
    sstate = stack("sstate", lambda s: s.arrays.sstate)
    cstate = stack("cstate", lambda s: s.controller.state)
    cparams = stack("cparams", lambda s: s.controller.params)
    drift_idx = stack("drift_idx", lambda s: s.arrays.drift_idx, np.int64)
    drift_base = stack("drift_base", lambda s: s.arrays.drift_base)
    ref, ref_lane = _shared_tables(ws, "ref", [s.arrays.ref for s in lanes])
    dist, dist_lane = _shared_tables(ws, "dist", [s.arrays.dist for s in lanes])
    noise = ws.get("noise", (LANES, n, 3))
    for j, s in enumerate(setups):
        if s.arrays.noise is None:
            draw_noise(s, noise[j])
        else:
            noise[j] = s.arrays.noise
    W = ws.get("W", (BLOCK_SIZE,))
    for j, s in enumerate(lanes):
        W[lane_rows(ROW_STATE, N_STATE, j)] = s.arrays.x
        W[lane_rows(ROW_PARAM, N_PARAM, j)] = s.arrays.plant_p
        W[lane_rows(ROW_FILTER, N_FILTER, j)] = s.arrays.sstate[:N_FILTER]
        W[lane_rows(ROW_FILTER_COEF, N_FILTER_COEF, j)] = s.arrays.sensor_p[list(FILTER_COEFS)]
    # the padding lanes' inputs stay as set here: valves centred, the first sample's load and supply
    first = lanes[-1].arrays.dist[0]
    for j in range(n_active, LANES):
        W[lane_rows(ROW_INPUT, N_INPUT, j)] = (SAFE_COMMAND, SAFE_COMMAND, first[DistColumn.F_EXT],
                                               first[DistColumn.P_SUPPLY])
    idx = c0.record_index
    rec = ws.get("rec", (LANES, n, N_COL + len(idx)))
    line_delay = np.array([int(s.arrays.line_delay) for s in lanes], dtype=np.int64)
    droop = np.array([float(s.arrays.droop) for s in lanes])
    droop_decay = np.array([float(s.arrays.droop_decay) for s in lanes])
    memories = [command_memory(a0.delay, d) for d in line_delay]
    u_hist = ws.get("u_hist", (LANES, max(m[0].shape[0] for m in memories), 2))
    u_hist[:] = 5.0
    supply_lag = ws.get("supply_lag", (LANES, 1))
    supply_lag[:] = 0.0
    kernel = _BLOCK_KERNELS[int(c0.kind)]
    diverged = np.full(LANES, -1, dtype=np.int64)
    kernel(n, n_active, a0.period, W, plant_p, sensor_p, sstate, cstate, cparams, ref, ref_lane, dist, dist_lane,
           noise, drift_idx, drift_base, a0.n_sub, a0.h, bool(a0.delay), line_delay, u_hist, supply_lag, droop,
           droop_decay, idx, rec,
           np.empty(N_MEAS), np.empty(2), np.empty(N_INPUT), np.empty(N_STATE), diverged)
    out = []
    for j, s in enumerate(setups):  # padding lanes are dropped
        s.arrays.x[:] = W[lane_rows(ROW_STATE, N_STATE, j)]
        s.arrays.plant_p[:] = plant_p[j]
        s.arrays.sstate[:] = sstate[j]
        s.controller.state[:] = cstate[j]
        # own copies without a workspace, so that padding lanes are not kept alive
        out.append((rec[j] if workspace is not None else rec[j].copy(), int(diverged[j])))
    return out


def run_setups(setups: Sequence[Any], vectorise: bool = True,
               on_result: Callable[[int, np.ndarray, int], Any] | None = None,
               workspace: Workspace | None = None) -> list[tuple[np.ndarray, int]] | None:
    """Record tables of many setups: blocks of equal :func:`block_key`, the rest alone.

    With ``vectorise=False`` every setup runs through the single-run kernel (same numbers).
    Without ``on_result`` the ``(table, first non-finite sample)`` pairs are returned, in
    setup order. With it, ``on_result(i, table, failed)`` is called as each run finishes
    and the memory is reused for the next block (``table`` is valid only during the call;
    copy what you keep), and None is returned; pass a ``workspace`` to reuse its memory
    across calls too.
    """
    setups = list(setups)
    recs: list[tuple[np.ndarray, int] | None] = [None] * len(setups)
    ws = None if on_result is None else (Workspace() if workspace is None else workspace)

    def done(i: int, rec: np.ndarray, failed: int) -> None:
        if on_result is None:
            recs[i] = (rec, failed)
        else:
            on_result(i, rec, failed)

    def alone(i: int) -> None:
        from .noise import draw_noise

        s = setups[i]
        if s.arrays.noise is None:
            draw_noise(s, None if ws is None else ws.get("noise_single", (s.arrays.n_samples, 3)))
        buf = None if ws is None else ws.get("rec_single", (s.arrays.n_samples, N_COL + len(s.controller.record)))
        done(i, *run_kernel_loop(s.arrays, s.controller.kind, s.controller.state, s.controller.params,
                                 s.controller.record_index, rec=buf))

    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(setups):
        key = block_key(s) if vectorise else None
        if key is None:
            alone(i)
        else:
            groups.setdefault(key, []).append(i)
    for members in groups.values():
        if len(members) == 1:  # a block of one is slower than the single-run kernel
            alone(members[0])
            continue
        for b in range(0, len(members), LANES):
            part = members[b:b + LANES]
            for i, (rec, failed) in zip(part, run_block([setups[i] for i in part], ws)):
                done(i, rec, failed)
    return recs if on_result is None else None  # type: ignore[return-value]
