"""Multirate closed loop: controller at 1 kHz, plant in fixed RK4 substeps.

One control sample ``k`` (period ``T``, time ``t_k = k T``):

1. sample the sensors (anti-alias filter state → noise → 12-bit ADC) → ``meas``;
2. the controller computes two valve voltages from ``meas`` and ``ref[k]``;
3. the 12-bit DAC quantises them; with ``computation_delay`` the valves receive the
   previous sample's command (one-sample latency, as on a real rig); with lines
   (``RigParams.lines``) the chambers receive the valves' command ``line_delay`` whole
   periods later still (the lines' transport delay, ``plant/lines.py``); with a drooping
   regulator (``supply.droop``) the supply input is lowered by the flow the valves draw
   (:func:`~pneuservo.plant.supply.regulated_supply_pressure`);
4. the plant integrates ``n_sub`` RK4 substeps with the command held (zero-order hold),
   the analog anti-alias filters advancing with it.

The whole loop runs in one compiled kernel per controller (:data:`_LOOP_KERNELS`:
:func:`_loop_apc`, :func:`_loop_pid`, :func:`_loop_smc`) that calls the plant, sensor
and controller kernels; one kernel per controller means a first run compiles only the
controller it uses (each controller kernel is 1–3 s of compilation). A controller written in Python (any object
with ``reset()`` and ``step_array(meas, ref, out)``) runs through
:func:`run_python_controller`, which calls the same compiled per-sample plant pieces,
so both paths produce the same results object (and the same numbers for the same
controller).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Callable

import numpy as np

from .._jit import kernel
from .._numba_cache import is_cached
from ..control.apc_kernel import apc_step
from ..control.baselines import pid_step, smc_step
from ..layouts import N_INPUT, N_MEAS, Meas, RigInput, RigState
from ..plant.lines import MAX_LINE_DELAY_PERIODS
from ..plant.rig import rig_advance_sample
from ..plant.sensors import dac_quantise, sensors_sample
from ..plant.supply import regulated_supply_pressure
from ..plant.valve import set_overlap
from .disturbances import DistColumn

__all__ = ["KernelController", "RecordColumn", "N_COL", "PLANT_COLUMNS", "LoopArrays", "run_kernel_loop",
           "run_python_controller", "state_is_finite", "kernels_compiled", "command_memory", "read_sensors",
           "apply_command"]


class KernelController(IntEnum):
    """Controllers the compiled loop can dispatch to (their kernels share one signature)."""

    APC = 0
    PID = 1
    SMC = 2


class RecordColumn(IntEnum):
    """Fixed columns of the record table (controller-state columns follow)."""

    X = 0        #: true rod position, m
    V = 1        #: true rod velocity, m/s
    P1 = 2       #: true base-chamber pressure, Pa
    P2 = 3       #: true rod-chamber pressure, Pa
    Z1 = 4       #: spool position valve 1, V from centre
    Z2 = 5       #: spool position valve 2, V from centre
    X_MEAS = 6   #: measured position, m
    P1_MEAS = 7  #: measured base pressure, Pa
    P2_MEAS = 8  #: measured rod pressure, Pa
    U1 = 9       #: command valve 1 receives (after the DAC and any computation delay; before the lines' delay), V
    U2 = 10      #: command valve 2 receives, V
    F_EXT = 11   #: external force on the rod, N
    P_S = 12     #: supply pressure at the valves (after any regulator droop), Pa


N_COL = len(RecordColumn)

#: name, unit of each fixed column
PLANT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("x", "m"), ("v", "m/s"), ("p1", "Pa"), ("p2", "Pa"), ("z1", "V"), ("z2", "V"),
    ("x_meas", "m"), ("p1_meas", "Pa"), ("p2_meas", "Pa"), ("u1", "V"), ("u2", "V"),
    ("f_ext", "N"), ("p_supply", "Pa"),
)


@kernel
def read_sensors(k, period, sstate, sensor_p, noise, meas):
    """Step 1: the sensors' reading at sample k (after anti-alias filter, noise row ``noise[k]``, ADC) into
    ``meas`` (m, Pa; ``meas[Meas.T]`` = k·period, s). One of the plant steps the runtime's simulated rig
    (:class:`pneuservo.rt.simplant.SimPlant`) takes too."""
    sensors_sample(sstate, sensor_p, noise[k], meas)
    meas[Meas.T] = k * period


@kernel
def apply_command(k, x, u_cmd, u_hist, delay, line_delay, supply_lag, droop, droop_decay, plant_p, sensor_p, dist,
                  drift_idx, drift_base, inp, rec, meas):
    """Step 3: DAC, latency (computation delay ``delay`` of 0 or 1 period, then the lines'
    ``line_delay`` periods), supply droop, disturbances and valve wear into ``inp`` and
    ``plant_p``; record sample k (state ``x`` before the period).

    ``u_hist`` (float64[≥ delay + line_delay, 2]) is a shift register of past DAC outputs,
    V: ``u_hist[i]`` the command of sample k − 1 − i. ``supply_lag`` (float64[1]) the
    regulator's droop, Pa; ``droop`` Pa/(kg/s) (0: ideal supply), ``droop_decay`` its lag's
    factor per sample (:func:`~pneuservo.plant.supply.regulated_supply_pressure`).
    """
    u1 = dac_quantise(u_cmd[0], sensor_p)
    u2 = dac_quantise(u_cmd[1], sensor_p)
    c = 1 if delay else 0
    n = c + line_delay
    if n == 0:
        inp[RigInput.U1] = u1
        inp[RigInput.U2] = u2
        valve1 = u1
        valve2 = u2
    else:
        # the chambers see the command of sample k − n; the valves (recorded) that of k − c
        inp[RigInput.U1] = u_hist[n - 1, 0]
        inp[RigInput.U2] = u_hist[n - 1, 1]
        if c:
            valve1 = u_hist[0, 0]
            valve2 = u_hist[0, 1]
        else:
            valve1 = u1
            valve2 = u2
        for i in range(n - 1, 0, -1):
            u_hist[i, 0] = u_hist[i - 1, 0]
            u_hist[i, 1] = u_hist[i - 1, 1]
        u_hist[0, 0] = u1
        u_hist[0, 1] = u2
    inp[RigInput.F_EXT] = dist[k, DistColumn.F_EXT]
    inp[RigInput.P_SUPPLY] = dist[k, DistColumn.P_SUPPLY]
    if droop != 0.0:
        inp[RigInput.P_SUPPLY] = regulated_supply_pressure(x, dist[k, DistColumn.P_SUPPLY], supply_lag, droop,
                                                           droop_decay, plant_p)
    # valve wear: the plant's overlap parameters drift with time
    for v in range(2):
        drift = dist[k, DistColumn.OVERLAP_DRIFT_1 + v]
        if drift != 0.0 or plant_p[drift_idx[v, 0]] != drift_base[v, 0]:
            for j in range(2):
                set_overlap(plant_p, drift_idx[v, j], drift_base[v, j] + drift)

    rec[k, RecordColumn.X] = x[RigState.X]
    rec[k, RecordColumn.V] = x[RigState.V]
    rec[k, RecordColumn.P1] = x[RigState.P1]
    rec[k, RecordColumn.P2] = x[RigState.P2]
    rec[k, RecordColumn.Z1] = x[RigState.Z1]
    rec[k, RecordColumn.Z2] = x[RigState.Z2]
    rec[k, RecordColumn.X_MEAS] = meas[Meas.X]
    rec[k, RecordColumn.P1_MEAS] = meas[Meas.P1]
    rec[k, RecordColumn.P2_MEAS] = meas[Meas.P2]
    rec[k, RecordColumn.U1] = valve1
    rec[k, RecordColumn.U2] = valve2
    rec[k, RecordColumn.F_EXT] = inp[RigInput.F_EXT]
    rec[k, RecordColumn.P_S] = inp[RigInput.P_SUPPLY]


@kernel
def _record_controller(k, cstate, rec_state_idx, rec):
    for j in range(rec_state_idx.shape[0]):
        rec[k, N_COL + j] = cstate[rec_state_idx[j]]


@kernel
def state_is_finite(x):
    """True if every entry of the rig state ``x`` is finite (the loops stop at the first that is not)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


# One loop kernel per controller: same body, only the controller call differs. (A single
# kernel dispatching on the kind compiles all three controllers on a first run; passing
# the controller as a first-class function would stop Numba from inlining it.) Each
# returns the index of the first sample whose plant state is non-finite, or -1. The
# caller passes the per-sample scratch arrays ``meas``, ``out``, ``inp``: a kernel that
# allocates nothing needs no reference counting (and compiles no allocator).


@kernel
def _loop_apc(k_start, k_stop, period, x, plant_p, sensor_p, sstate, cstate, cparams, ref, dist, noise,
              drift_idx, drift_base, n_sub, h, delay, line_delay, u_hist, supply_lag, droop, droop_decay,
              rec_state_idx, rec, meas, out, inp):
    """Samples ``k_start`` … ``k_stop - 1`` with the paper's controller, all state in place."""
    for k in range(k_start, k_stop):
        read_sensors(k, period, sstate, sensor_p, noise, meas)
        apc_step(cstate, cparams, meas, ref[k], out)
        _record_controller(k, cstate, rec_state_idx, rec)
        apply_command(k, x, out, u_hist, delay, line_delay, supply_lag, droop, droop_decay, plant_p, sensor_p, dist,
                      drift_idx, drift_base, inp, rec, meas)
        rig_advance_sample(k * period, x, inp, plant_p, sensor_p, h, n_sub, sstate)
        if not state_is_finite(x):
            return k + 1
    return -1


@kernel
def _loop_pid(k_start, k_stop, period, x, plant_p, sensor_p, sstate, cstate, cparams, ref, dist, noise,
              drift_idx, drift_base, n_sub, h, delay, line_delay, u_hist, supply_lag, droop, droop_decay,
              rec_state_idx, rec, meas, out, inp):
    """As :func:`_loop_apc` with the PID baselines (with or without the deadband inverse)."""
    for k in range(k_start, k_stop):
        read_sensors(k, period, sstate, sensor_p, noise, meas)
        pid_step(cstate, cparams, meas, ref[k], out)
        _record_controller(k, cstate, rec_state_idx, rec)
        apply_command(k, x, out, u_hist, delay, line_delay, supply_lag, droop, droop_decay, plant_p, sensor_p, dist,
                      drift_idx, drift_base, inp, rec, meas)
        rig_advance_sample(k * period, x, inp, plant_p, sensor_p, h, n_sub, sstate)
        if not state_is_finite(x):
            return k + 1
    return -1


@kernel
def _loop_smc(k_start, k_stop, period, x, plant_p, sensor_p, sstate, cstate, cparams, ref, dist, noise,
              drift_idx, drift_base, n_sub, h, delay, line_delay, u_hist, supply_lag, droop, droop_decay,
              rec_state_idx, rec, meas, out, inp):
    """As :func:`_loop_apc` with the sliding-mode baseline."""
    for k in range(k_start, k_stop):
        read_sensors(k, period, sstate, sensor_p, noise, meas)
        smc_step(cstate, cparams, meas, ref[k], out)
        _record_controller(k, cstate, rec_state_idx, rec)
        apply_command(k, x, out, u_hist, delay, line_delay, supply_lag, droop, droop_decay, plant_p, sensor_p, dist,
                      drift_idx, drift_base, inp, rec, meas)
        rig_advance_sample(k * period, x, inp, plant_p, sensor_p, h, n_sub, sstate)
        if not state_is_finite(x):
            return k + 1
    return -1


#: the loop kernel of each :class:`KernelController`
_LOOP_KERNELS = {0: _loop_apc, 1: _loop_pid, 2: _loop_smc}


@dataclass
class LoopArrays:
    """Everything a run needs, as arrays (the kernel's arguments)."""

    period: float
    n_sub: int
    h: float
    x: np.ndarray
    plant_p: np.ndarray
    sensor_p: np.ndarray
    sstate: np.ndarray
    ref: np.ndarray
    dist: np.ndarray
    noise: np.ndarray
    drift_idx: np.ndarray
    drift_base: np.ndarray
    delay: bool
    #: the lines' transport delay, whole control periods (``RigParams.line_delay_periods``)
    line_delay: int = 0
    #: the supply regulator's droop, Pa/(kg/s) (``supply.droop``; 0: ideal supply)
    droop: float = 0.0
    #: the regulator lag's factor per sample (``RigParams.droop_decay``)
    droop_decay: float = 0.0

    @property
    def n_samples(self) -> int:
        return self.ref.shape[0]


def command_memory(delay: bool, line_delay: int) -> tuple[np.ndarray, np.ndarray]:
    """A run's fresh command history (float64[max(1, delay + line_delay), 2], the safe command
    5 V: the valves centred before the run) and regulator droop (float64[1], 0 Pa) for
    :func:`apply_command`.

    Raises
    ------
    ValueError
        ``line_delay`` outside 0 … :data:`~pneuservo.plant.lines.MAX_LINE_DELAY_PERIODS`.
    """
    line_delay = int(line_delay)
    if not 0 <= line_delay <= MAX_LINE_DELAY_PERIODS:
        raise ValueError(f"line_delay = {line_delay} control periods: allowed range is [0, {MAX_LINE_DELAY_PERIODS}] "
                         "(RigParams.lines)")
    return np.full((max(1, int(bool(delay)) + line_delay), 2), 5.0), np.zeros(1)


def run_kernel_loop(arrays: LoopArrays, kind: KernelController, cstate: np.ndarray, cparams: np.ndarray,
                    rec_state_idx: np.ndarray, progress: Callable[[int], Any] | None = None,
                    chunk: int = 2000, rec: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Run the compiled closed loop; returns the record table (N, N_COL + len(rec_state_idx)) and
    the index of the first sample whose plant state is non-finite (-1 if none: the run ended).

    A run stops at that sample (the table's later rows are not written). ``progress(n)``
    is called with the number of samples done after each chunk. ``rec`` (optional) is
    an array of that shape to write the table into.
    """
    await_plant_compile()
    n = arrays.n_samples
    shape = (n, N_COL + len(rec_state_idx))
    if rec is None:
        rec = np.empty(shape)
    elif rec.shape != shape or rec.dtype != np.float64 or not rec.flags.c_contiguous:
        raise ValueError(f"run_kernel_loop: rec must be a C-contiguous float64 array of shape {shape}")
    u_hist, supply_lag = command_memory(arrays.delay, arrays.line_delay)
    meas, out, inp = np.empty(N_MEAS), np.empty(2), np.empty(N_INPUT)
    idx = np.ascontiguousarray(rec_state_idx, dtype=np.int64)
    kernel = _LOOP_KERNELS[int(kind)]
    step = n if progress is None else chunk  # no progress: one call for the whole run
    for k0 in range(0, n, step):
        k1 = min(n, k0 + step)
        failed = kernel(k0, k1, arrays.period, arrays.x, arrays.plant_p, arrays.sensor_p, arrays.sstate, cstate,
                        cparams, arrays.ref, arrays.dist, arrays.noise, arrays.drift_idx, arrays.drift_base,
                        arrays.n_sub, arrays.h, bool(arrays.delay), int(arrays.line_delay), u_hist, supply_lag,
                        float(arrays.droop), float(arrays.droop_decay), idx, rec, meas, out, inp)
        if progress is not None:
            progress(k1 - k0)
        if failed >= 0:
            return rec, int(failed)
    return rec, -1


def run_python_controller(arrays: LoopArrays, controller: Any,
                          progress: Callable[[int], Any] | None = None) -> tuple[np.ndarray, int]:
    """The same loop with a controller written in Python (slower, same numbers).

    ``controller`` needs ``step_array(meas, ref, out)`` writing the two valve voltages
    into ``out``. Returns the plant columns of the record table and the first non-finite
    sample (as :func:`run_kernel_loop`).
    """
    await_plant_compile()
    n = arrays.n_samples
    rec = np.empty((n, N_COL))
    meas = np.empty(N_MEAS)
    out = np.empty(2)
    inp = np.empty(N_INPUT)
    u_hist, supply_lag = command_memory(arrays.delay, arrays.line_delay)
    for k in range(n):
        read_sensors(k, arrays.period, arrays.sstate, arrays.sensor_p, arrays.noise, meas)
        controller.step_array(meas, arrays.ref[k], out)
        apply_command(k, arrays.x, out, u_hist, bool(arrays.delay), int(arrays.line_delay), supply_lag,
                      float(arrays.droop), float(arrays.droop_decay), arrays.plant_p, arrays.sensor_p, arrays.dist,
                      arrays.drift_idx, arrays.drift_base, inp, rec, meas)
        rig_advance_sample(k * arrays.period, arrays.x, inp, arrays.plant_p, arrays.sensor_p, arrays.h,
                           arrays.n_sub, arrays.sstate)
        if not state_is_finite(arrays.x):
            return rec, k + 1
        if progress is not None and (k + 1) % 2000 == 0:
            progress(2000)
    return rec, -1


# ---- a first run's compilation on two CPUs
# A first run in a fresh environment compiles the controller (≈ 2.5 s) and the plant side
# of the loop (the RK4 plant, sensors, DAC, recording: ≈ 3.5 s) before the loop kernel
# itself links them (≈ 0.6 s). Numba compiles one function at a time per process, so on a
# machine with a second CPU, start_plant_compile() has a helper process compile the plant
# side into Numba's on-disk cache while this process compiles the controller; the loop
# kernel then loads the plant side from the cache (the same compiled code: the cache
# holds what this process would have built). The loop's glue (command, recording) this
# process compiles itself while it waits, so that the two CPUs finish about together.
# docs/performance.md, "Compile time".

_HELPER: list[subprocess.Popen] = []
#: non-empty once this process knows the plant side is compiled or cached (or shared no other way)
_PLANT_READY: list[bool] = []
_HELPER_CODE = "from pneuservo.sim.closed_loop import _compile_plant_side; _compile_plant_side(glue=False)"


def kernels_compiled(kinds: Any = None) -> bool:
    """Whether the plant kernel and the loop kernels of the controllers ``kinds`` (an iterable
    of :class:`KernelController`; None: all three) are ready without compiling (compiled in
    this process or in this machine's kernel cache). False before a first run, which compiles
    for several seconds before the loop starts (docs/performance.md, "Compile time")."""
    loops = _LOOP_KERNELS.values() if kinds is None else [_LOOP_KERNELS[int(k)] for k in kinds]
    return is_cached(rig_advance_sample) and all(is_cached(k) for k in loops)


def _plant_side_compiled() -> bool:
    """Whether the plant side of the loops is compiled in this process or in the on-disk cache
    (or there is no cache to share it through)."""
    if is_cached(rig_advance_sample):
        return True
    try:
        folder = rig_advance_sample._cache.cache_path
    except AttributeError:  # a Numba without this cache layout: nothing to share
        return True
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return True
    return not os.access(folder, os.W_OK)


def start_plant_compile() -> None:
    """Start compiling the plant side of the closed loop in a helper process, if this is a
    first run (nothing compiled or cached yet) on a machine with more than one CPU.

    Idempotent and cheap otherwise (one file check). :func:`await_plant_compile`, called
    by the loops before their first kernel call, waits for the helper.
    """
    if _HELPER or _PLANT_READY:
        return
    if (os.cpu_count() or 1) < 2 or os.environ.get("NUMBA_DISABLE_JIT") == "1" or _plant_side_compiled():
        _PLANT_READY.append(True)  # settled for this process: later runs skip the file checks
        return
    import atexit

    package_parent = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_parent, env.get("PYTHONPATH", "")) if p)
    try:
        proc = subprocess.Popen([sys.executable, "-c", _HELPER_CODE], env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return
    _HELPER.append(proc)
    atexit.register(_stop_helper, proc)


def await_plant_compile(timeout: float = 300.0) -> None:
    """Wait for a helper started by :func:`start_plant_compile` (if any) to finish, compiling
    the loop's glue kernels here meanwhile (the helper leaves them to this process)."""
    if _HELPER:
        _compile_loop_glue()
    while _HELPER:
        proc = _HELPER.pop()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:  # compile here instead
            _stop_helper(proc)


def _stop_helper(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _default_rig_arguments() -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
    """The default rig with a state, inputs and parameters of the types the loops pass (for
    compiling their kernels ahead of a first run)."""
    from ..plant.rig import Rig
    from ..plant.rig_params import default_rig

    rig = Rig(default_rig())
    return rig, rig.initial_state(), rig.inputs(), rig.p.copy()


def _compile_plant_side(glue: bool = True) -> None:
    """The helper's job: compile (into the cache) the plant-side kernels the loops call, for
    the argument types the loops call them with; ``glue=False`` leaves the loop's command and
    recording kernels to :func:`_compile_loop_glue` in the run's own process."""
    from ..plant.sensors import new_sensor_state, sensors_init

    rig, x, inp, p = _default_rig_arguments()
    sstate = new_sensor_state()
    sensors_init(x, rig.sp, 0.0, sstate)
    rig_advance_sample(0.0, x, inp, p, rig.sp, rig.h, rig.n_sub, sstate)
    meas = np.empty(N_MEAS)
    read_sensors(0, 1e-3, sstate, rig.sp, np.zeros((2, 3)), meas)
    if glue:
        _compile_loop_glue()


def _compile_loop_glue() -> None:
    """Compile the loop's command, recording and finiteness kernels (DAC, disturbances, valve
    wear, record rows) for the argument types the loops call them with. A first run does this
    itself while the helper compiles the plant: the two CPUs then finish about together
    (docs/performance.md, "Compile time")."""
    from .disturbances import N_DIST

    rig, x, inp, p = _default_rig_arguments()
    meas = np.zeros(N_MEAS)
    rec = np.zeros((2, N_COL + 1))
    drift_idx = np.zeros((2, 2), dtype=np.int64)
    u_hist, supply_lag = command_memory(False, 0)
    apply_command(0, x, np.full(2, 5.0), u_hist, False, 0, supply_lag, 0.0, 0.0, p, rig.sp, np.zeros((2, N_DIST)),
                  drift_idx, p[drift_idx], inp, rec, meas)
    _record_controller(0, np.zeros(4), np.zeros(1, dtype=np.int64), rec)
    state_is_finite(x)
