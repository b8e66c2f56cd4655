"""Vectorised blocks of runs: every lane equals its single run bit for bit."""

import dataclasses

import numpy as np
import pytest

from pneuservo.layouts import N_STATE, RigState
from pneuservo.plant import Rig, default_rig, rig_advance_sample, rig_step
from pneuservo.plant.block import (
    BLOCK_SIZE,
    FILTER_COEFS,
    LANES,
    N_FILTER,
    N_ROWS,
    ROW_FILTER,
    ROW_INPUT,
    ROW_PARAM,
    block_advance,
    block_incompatibility,
    block_substep,
)
from pneuservo.plant.sensors import new_sensor_state, sensors_init
from pneuservo.sim.block import block_key, run_block, run_setups
from pneuservo.sim.closed_loop import run_kernel_loop
from pneuservo.sim.disturbances import ValveWear
from pneuservo.sim.instance import instantiate
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, ControllerKind, builtin_scenario

BASE = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.4, metrics_start=0.1)


def _single(setup) -> np.ndarray:
    c = setup.controller
    idx = np.array([i for _, _, i in c.record], dtype=np.int64)
    rec, failed = run_kernel_loop(setup.arrays, c.kind, c.state, c.params, idx)
    assert failed == -1
    return rec


def _lanes_block(rig):
    """A block of LANES different rig states (spools in different flow regimes per lane: closed,
    part open, reverse flow; rod moving), their filters at rest, and the lanes' (x, inp, sstate)."""
    W = np.empty(BLOCK_SIZE)
    lanes = []
    for j in range(LANES):
        x = rig.initial_state(p1=250e3 + 3e4 * j, p2=400e3 - 2e4 * j, velocity=0.02 * (j - 4))
        x[RigState.Z1], x[RigState.Z2] = -2.0 + 0.6 * j, 1.5 - 0.5 * j
        inp = rig.inputs(2.0 + j, 8.0 - 0.7 * j)
        sstate = new_sensor_state()
        sensors_init(x, rig.sp, 0.0, sstate)
        lanes.append((x, inp, sstate))
        W[j::LANES] = np.concatenate([x, inp, rig.p, sstate[:N_FILTER], rig.sp[list(FILTER_COEFS)]])
    return W, lanes


def test_block_substep_equals_the_single_rig_step_in_every_lane():
    rig = Rig(default_rig())
    W, lanes = _lanes_block(rig)
    for _ in range(200):
        block_substep(W, rig.h)
    for j, (x, inp, _) in enumerate(lanes):
        rig_step(0.0, x, inp, rig.p, rig.h, 200)
        assert np.array_equal(W[j:N_STATE * LANES:LANES], x), f"lane {j}"
    assert N_ROWS * LANES == BLOCK_SIZE and ROW_INPUT == N_STATE and ROW_PARAM > ROW_INPUT


def test_block_advance_equals_the_single_rig_sample_with_its_filters():
    """The plant and the anti-alias filters of every lane, after 20 samples of 10 substeps."""
    rig = Rig(default_rig())
    W, lanes = _lanes_block(rig)
    for _ in range(20):
        block_advance(W, rig.h, rig.n_sub)
    for j, (x, inp, sstate) in enumerate(lanes):
        for k in range(20):
            rig_advance_sample(k * 1e-3, x, inp, rig.p, rig.sp, rig.h, rig.n_sub, sstate)
        assert np.array_equal(W[j:N_STATE * LANES:LANES], x), f"lane {j}"
        assert np.array_equal(W[j + ROW_FILTER * LANES:(ROW_FILTER + N_FILTER) * LANES:LANES], sstate[:N_FILTER])
    assert not np.array_equal(lanes[0][2][:N_FILTER], lanes[1][2][:N_FILTER])  # the lanes' filters differ


def test_block_incompatibility_names_the_parameter():
    rig = default_rig()
    assert block_incompatibility(rig.pack()) is None
    pow_valve = dataclasses.replace(rig, valve_rod=dataclasses.replace(rig.valve_rod, subsonic_index=0.6))
    assert "valve_rod.subsonic_index = 0.6" in block_incompatibility(pow_valve.pack())
    shaped = dataclasses.replace(rig, valve_base=dataclasses.replace(rig.valve_base, opening_shape=0.5))
    assert "valve_base.opening_shape = 0.5" in block_incompatibility(shaped.pack())
    stribeck = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, static_friction=2.0))
    assert "static_friction" in block_incompatibility(stribeck.pack())
    bow = dataclasses.replace(rig, sensors=dataclasses.replace(rig.sensors, pot_linearity_error=0.01))
    assert block_incompatibility(bow.pack(), rig.pack_sensors()) is None
    assert "pot_linearity_error" in block_incompatibility(bow.pack(), bow.pack_sensors())


def _mixed_setups():
    """Blocks of the three controller kernels, a partial block, and runs that must run alone."""
    out = []
    for seed in range(LANES + 2):  # one full block plus a padded one
        out.append(instantiate(prepare(BASE.replace(seed=seed, rig={"supply": {"pressure": 560e3 + 7e3 * seed}}))))
    for seed, kind in ((0, ControllerKind.PID), (1, ControllerKind.PID), (0, ControllerKind.SMC),
                       (1, ControllerKind.SMC), (2, ControllerKind.PID_DEADBAND)):
        out.append(instantiate(prepare(BASE.replace(seed=seed, controller=kind))))
    out.append(instantiate(prepare(BASE.replace(seed=3, rig={"valve_base": {"subsonic_index": 0.55}}))))
    out.append(instantiate(prepare(BASE.replace(seed=4, rig={"mechanics": {"static_friction": 1.6}}))))
    out.append(instantiate(prepare(BASE.replace(seed=6, rig={"sensors": {"pot_linearity_error": 0.01}}))))
    out.append(instantiate(prepare(BASE.replace(seed=5, duration=0.3))))  # a key of its own
    return out


def test_run_setups_equals_single_runs_bit_for_bit():
    blocked = _mixed_setups()
    alone = _mixed_setups()
    assert block_key(blocked[-4]) is None and block_key(blocked[-3]) is None and block_key(blocked[-2]) is None
    recs = run_setups(blocked)
    for i, (a, b) in enumerate(zip(blocked, alone)):
        rec = _single(b)
        assert recs[i][1] == -1
        assert np.array_equal(recs[i][0], rec, equal_nan=True), f"setup {i}"
        # and the state a run leaves behind (a learned deadband is read from it)
        assert np.array_equal(a.controller.state, b.controller.state), f"controller state {i}"
        assert np.array_equal(a.arrays.x, b.arrays.x) and np.array_equal(a.arrays.sstate, b.arrays.sstate)


def test_valve_wear_drift_reaches_the_block():
    sc = BASE.replace(disturbances=(ValveWear(rate=0.5, start=0.1),))
    blocked = [instantiate(prepare(sc.replace(seed=s))) for s in range(3)]
    alone = [instantiate(prepare(sc.replace(seed=s))) for s in range(3)]
    for (rec, failed), b in zip(run_setups(blocked), alone):
        assert failed == -1 and np.array_equal(rec, _single(b), equal_nan=True)
    assert not np.array_equal(blocked[0].arrays.plant_p, instantiate(prepare(sc)).arrays.plant_p)  # it drifted


def test_run_block_rejects_mixed_or_too_many_setups():
    a = instantiate(prepare(BASE))
    b = instantiate(prepare(BASE.replace(controller=ControllerKind.PID)))
    with pytest.raises(ValueError, match="block_key"):
        run_block([a, b])
    with pytest.raises(ValueError, match="1 to"):
        run_block([a] * (LANES + 1))


def test_block_substep_compiles_to_packed_simd_instructions():
    """Regression guard: a libm call (tanh, pow, exp) or an IntEnum index in the plant
    equations stops LLVM from vectorising the lane loop; the results stay right, only
    the speed falls back to scalar. A fresh, uncached compile of the same source."""
    import llvmlite.binding as ll
    import numba

    if "+avx2" not in ll.get_host_cpu_features().flatten().split(","):
        pytest.skip("no AVX2 on this CPU: LLVM would not vectorise the 4-double lanes")
    fresh = numba.njit(error_model="numpy", _nrt=False, boundscheck=False)(block_substep.py_func)
    W = np.zeros(BLOCK_SIZE)
    fresh(W, 1e-4)
    asm = fresh.inspect_asm(fresh.signatures[0])
    packed = sum(asm.count(op) for op in ("vmulpd", "vaddpd", "vsubpd", "vdivpd", "vsqrtpd"))
    scalar = sum(asm.count(op) for op in ("vmulsd", "vaddsd", "vsubsd", "vdivsd", "vsqrtsd"))
    assert packed > 300 and packed > 5 * scalar, (packed, scalar)
    # and no libm call left in the loop (LLVM would vectorise around it, scalarised: 2× slower)
    import re

    called = set(re.findall(r"movabsq\s+\$(\w+)", asm))
    assert not called & {"tanh", "exp", "pow", "log", "sin", "cos", "atan2"}, called
