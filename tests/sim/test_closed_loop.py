"""The compiled closed loop: Python-controller path agreement, seeds, latency, disturbances."""

import dataclasses

import numpy as np
import pytest

from pneuservo.control import apc_step
from pneuservo.runs import run
from pneuservo.sim.disturbances import Impacts, SensorNoise, ValveWear
from pneuservo.sim.instance import instantiate
from pneuservo.sim.plan import prepare
from pneuservo.sim.run import run_setup
from pneuservo.sim.scenario import Calibration, builtin_scenario


def _short(name="position_adaptive", **changes):
    base = {"calibration": Calibration.NONE, "duration": 1.5, "metrics_start": 0.5}
    return dataclasses.replace(builtin_scenario(name), **{**base, **changes})


class PythonApc:
    """The paper's controller called sample by sample from Python (the slow path)."""

    def __init__(self, ctrl):
        self.ctrl = ctrl

    def step_array(self, meas, ref, out):
        apc_step(self.ctrl.state, self.ctrl.params, meas, ref, out)


def test_python_controller_path_matches_compiled_loop():
    sc = _short()
    compiled = run_setup(instantiate(prepare(sc)))
    setup = instantiate(prepare(sc))
    python = run_setup(setup, python_controller=PythonApc(setup.controller.obj))
    for name in ("x", "p1", "p2", "u1", "u2", "x_meas"):
        np.testing.assert_array_equal(python[name], compiled[name], err_msg=name)


def test_same_seed_same_run_other_seed_differs():
    sc = _short(disturbances=(SensorNoise(position_std=2e-5, pressure_std=300.0),))
    a, b = run(prepare(sc)), run(prepare(sc))
    np.testing.assert_array_equal(a["u1"], b["u1"])
    c = run(prepare(dataclasses.replace(sc, seed=sc.seed + 1)))
    assert not np.array_equal(a["x_meas"], c["x_meas"])


def test_computation_delay_applies_commands_one_sample_late():
    sc = _short(duration=0.3, metrics_start=0.1)
    setup = instantiate(prepare(dataclasses.replace(sc, computation_delay=True)))
    ctrl = setup.controller
    # record what the controller asked for (raw command before saturation/DAC), per sample
    from pneuservo.control import ApcState

    ctrl.record = ctrl.record + (("u1_raw", "V", int(ApcState.U1_RAW)),)
    res = run_setup(setup)
    asked = np.clip(res["u1_raw"], 0.0, 10.0)
    lsb = 10.0 / 4095
    # the plant's command at sample k is the controller's output of sample k−1 (after the DAC)
    np.testing.assert_allclose(res["u1"][1:], asked[:-1], atol=lsb)
    assert res["u1"][0] == 5.0


def test_impacts_reach_the_rod():
    sc = _short(duration=1.0, disturbances=(Impacts(times=(0.6,), amplitude=-40.0, width=0.02),))
    res = run(prepare(sc))
    hit = (res.t >= 0.6) & (res.t < 0.62)
    assert res["f_ext"][hit].min() < -39.0
    quiet = run(prepare(dataclasses.replace(sc, disturbances=())))
    assert np.abs(res["x"] - quiet["x"])[res.t > 0.6].max() > 1e-4


def test_valve_wear_drifts_the_plant_overlap():
    sc = _short(duration=1.0, disturbances=(ValveWear(rate=0.2, start=0.0, valve="base"),))
    setup = instantiate(prepare(sc))
    before = setup.arrays.plant_p[setup.arrays.drift_idx].copy()
    run_setup(setup)
    after = setup.arrays.plant_p[setup.arrays.drift_idx]
    np.testing.assert_allclose(after[0] - before[0], 0.2 * 0.999, rtol=1e-9)
    np.testing.assert_array_equal(after[1], before[1])


def test_result_metadata_describes_the_run():
    res = run(prepare(_short(duration=0.2, metrics_start=0.1)))
    meta = res.metadata
    assert meta["scenario"]["name"] == "position_adaptive"
    assert meta["rig"]["cylinder"]["stroke"] == pytest.approx(0.0508)
    assert "gains" in meta["controller"]
    assert res.units["x"] == "m" and res.units["p1"] == "Pa" and res.units["d_n1"] == "V"


def test_the_loop_kernels_differ_only_in_their_controller_call():
    # the three loops (and the three block loops) are written out on purpose (one cached
    # kernel each); this keeps the copies honest: same body but for the controller's step
    import inspect
    import re

    from pneuservo.sim import block, closed_loop

    for module, names in ((closed_loop, ("_loop_apc", "_loop_pid", "_loop_smc")),
                          (block, ("_block_apc", "_block_pid", "_block_smc"))):
        bodies = []
        for name in names:
            src = inspect.getsource(getattr(module, name).py_func)
            body = src.split('"""', 2)[2]  # after the docstring
            bodies.append(re.sub(r"\b(apc|pid|smc)_step\(", "STEP(", body))
        assert bodies[0] == bodies[1] == bodies[2], names


def test_prepared_runs_share_nothing_a_user_can_write():
    """A scenario's tables are built once (a batch prepares many seeds of it), but every set-up
    instantiate returns owns its arrays: writing one changes no other run."""
    sc = _short(duration=0.3, metrics_start=0.1)
    a, b = instantiate(prepare(sc)), instantiate(prepare(sc.replace(seed=sc.seed + 1)))
    for name in ("x", "plant_p", "sstate", "ref", "dist", "noise", "sensor_p", "drift_base"):
        assert not np.shares_memory(getattr(a.arrays, name), getattr(b.arrays, name)), name
    assert not np.shares_memory(a.t, b.t) and not np.shares_memory(a.controller.state, b.controller.state)
    assert a.controller.obj.state is a.controller.state  # the controller object runs on the setup's state
    a.arrays.dist[:, 0] = 40.0  # a user's own disturbance, in one setup only
    c = instantiate(prepare(sc))
    assert np.array_equal(c.arrays.dist, b.arrays.dist) and not np.array_equal(c.arrays.dist, a.arrays.dist)
    # a run the caller never sees shares the scenario's tables and draws its noise later: the same run
    assert np.array_equal(run(prepare(sc))["x"], run_setup(instantiate(prepare(sc)))["x"])


def test_the_plant_side_helper_compiles_what_the_loops_call():
    """start_plant_compile's helper compiles the plant-side kernels for the argument types the
    loops use; if a loop passed other types, the helper's work would be wasted (a second compile).
    A fresh process: the helper's signatures first, then what two runs add (nothing)."""
    import subprocess
    import sys

    code = """
from pneuservo.plant.rig import rig_advance_sample
from pneuservo.sim import closed_loop as cl
from pneuservo.runs import run
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario
kernels = (rig_advance_sample, cl.read_sensors, cl.apply_command, cl._record_controller, cl.state_is_finite)
cl._compile_plant_side(glue=False)  # what the helper compiles ...
cl._compile_loop_glue()  # ... and what the run compiles itself meanwhile
before = [set(k.signatures) for k in kernels]
sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.2, metrics_start=0.1)
run(prepare(sc))
run(prepare(sc.replace(controller="smc")))
added = [k.py_func.__name__ for k, b in zip(kernels, before) if set(k.signatures) != b or not b]
print("ADDED", added)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ADDED []" in out.stdout, out.stdout


def test_the_compiled_loop_equals_its_source_run_as_python():
    # the same source executed by the interpreter (Numba's JIT off) is an independent check
    # of the compiler's work: explicit fma keeps one rounding in both, so every recorded
    # value agrees to the bit
    import os
    import subprocess
    import sys

    code = """
import sys, numpy as np
from pneuservo.runs import run
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario
sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.04, metrics_start=0.02)
rows = []
for controller in ("apc", "pid_deadband", "smc"):
    r = run(prepare(sc.replace(controller=controller)))
    rows += [r[name] for name in ("x", "v", "p1", "p2", "x_meas", "u1", "u2")]
np.save(sys.argv[1], np.stack(rows))
"""
    import tempfile

    import numpy as np

    with tempfile.TemporaryDirectory() as tmp:
        out = {}
        for jit in ("on", "off"):
            env = dict(os.environ)
            env.pop("NUMBA_DISABLE_JIT", None)
            if jit == "off":
                env["NUMBA_DISABLE_JIT"] = "1"
            path = os.path.join(tmp, f"{jit}.npy")
            proc = subprocess.run([sys.executable, "-c", code, path], capture_output=True, text=True, timeout=600, env=env)
            assert proc.returncode == 0, proc.stderr[-2000:]
            out[jit] = np.load(path)
    assert out["on"].shape == out["off"].shape and np.isfinite(out["on"]).all()
    assert np.array_equal(out["on"], out["off"])
