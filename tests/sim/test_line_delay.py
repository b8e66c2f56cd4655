"""The lines' transport delay and the regulator's droop in every loop that advances the plant."""

import dataclasses

import numpy as np
import pytest

from pneuservo.control import apc_step
from pneuservo.layouts import N_INPUT, N_MEAS, RigInput
from pneuservo.plant import Rig, default_rig
from pneuservo.plant.lines import LineParams
from pneuservo.plant.sensors import dac_quantise
from pneuservo.runs import run
from pneuservo.sim.block import run_block
from pneuservo.sim.closed_loop import N_COL, RecordColumn, apply_command, command_memory, run_kernel_loop
from pneuservo.sim.disturbances import N_DIST, DistColumn
from pneuservo.sim.instance import instantiate
from pneuservo.sim.open_loop import simulate_open_loop
from pneuservo.sim.plan import prepare
from pneuservo.sim.run import run_setup
from pneuservo.sim.scenario import Calibration, builtin_scenario

r_ = dataclasses.replace
BASE = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.3, metrics_start=0.1)
#: 1.5 m of 4 mm line: 18.8 cm³ and 4.4 ms, i.e. 4 periods at 1 kHz
LINES = {"lines": {"length": 1.5}}
DROOP = {"supply": {"droop": 4e6, "regulator_time_constant": 0.015}}


def _single(setup) -> np.ndarray:
    c = setup.controller
    rec, failed = run_kernel_loop(setup.arrays, c.kind, c.state, c.params, c.record_index)
    assert failed == -1
    return rec


@pytest.mark.parametrize("delay", [False, True])
@pytest.mark.parametrize("line_delay", [0, 3])
def test_command_history_delays_the_chambers_by_computation_plus_line_delay(delay, line_delay):
    """The chambers get the DAC output of sample k − c − D (5 V before the run), the record the valves' (k − c)."""
    rig = Rig(default_rig())
    x = rig.initial_state()
    n = 12
    commands = np.linspace(1.0, 9.0, n)
    dist = np.zeros((n, N_DIST))
    dist[:, DistColumn.P_SUPPLY] = 620e3
    drift_idx = np.zeros((2, 2), dtype=np.int64)
    p = rig.p.copy()
    u_hist, lag = command_memory(delay, line_delay)
    inp, meas, rec = np.empty(N_INPUT), np.zeros(N_MEAS), np.zeros((n, N_COL))
    dac = np.array([dac_quantise(u, rig.sp) for u in commands])
    c = int(delay)
    for k in range(n):
        apply_command(k, x, np.array([commands[k], 10.0 - commands[k]]), u_hist, delay, line_delay, lag, 0.0, 0.0, p,
                      rig.sp, dist, drift_idx, p[drift_idx], inp, rec, meas)
        j = k - c - line_delay
        assert inp[RigInput.U1] == (dac[j] if j >= 0 else 5.0)
        assert inp[RigInput.U2] == (dac_quantise(10.0 - commands[j], rig.sp) if j >= 0 else 5.0)
        assert rec[k, RecordColumn.U1] == (dac[k - c] if k >= c else 5.0)
        assert inp[RigInput.P_SUPPLY] == 620e3 and lag[0] == 0.0


def test_command_history_is_bounded_with_one_clear_error():
    assert command_memory(True, 50)[0].shape == (51, 2)
    with pytest.raises(ValueError, match=r"line_delay = 51 control periods: allowed range is \[0, 50\]"):
        command_memory(False, 51)


def _first_change(values: np.ndarray) -> int:
    return int(np.flatnonzero(values != values[0])[0])


def test_a_command_step_reaches_the_chamber_exactly_D_periods_later():
    """Leak-free valves at rest: the chamber pressure holds exactly until the opened spool lets air in."""
    d = default_rig()
    leak_free = r_(d, valve_base=r_(d.valve_base, leakage_fraction=0.0), valve_rod=r_(d.valve_rod, leakage_fraction=0.0))
    lined = r_(leak_free, lines=LineParams(length=1.5))
    D = lined.line_delay_periods
    assert D == 4
    v_l = lined.lines.volume  # the same volume without the delay
    same_volume = r_(leak_free, cylinder=r_(d.cylinder, dead_volume_base=d.cylinder.dead_volume_base + v_l,
                                            dead_volume_rod=d.cylinder.dead_volume_rod + v_l))
    u1 = np.r_[np.full(10, 5.0), np.full(30, 8.0)]
    a = simulate_open_loop(lined, u1, 5.0, 0.04, noise=False)
    b = simulate_open_loop(same_volume, u1, 5.0, 0.04, noise=False)
    assert _first_change(b["p1"]) == 11  # the step at sample 10 opens the spool within that period
    assert _first_change(a["p1"]) == _first_change(b["p1"]) + D
    assert np.array_equal(a["u1"], b["u1"])  # the record has the valves' command, not the delayed one
    # after the delay the lined chamber follows the same course, D periods late (its spool started from a
    # slightly different place: 5 V exactly before the run, not the DAC's 5.0012 V)
    np.testing.assert_allclose(a["p1"][D + 11:], b["p1"][11:-D], rtol=2e-3)


def test_lines_of_length_zero_are_the_paper_rig_bit_for_bit():
    sc = BASE.replace(rig={"lines": {"length": 0.0, "inner_diameter": 8e-3}, "supply": {"droop": 0.0}})
    a, b = run(prepare(BASE)), run(prepare(sc))
    for name in a.names:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_lines_and_droop_change_the_closed_loop():
    a = run(prepare(BASE))
    b = run(prepare(BASE.replace(rig={**LINES, **DROOP})))
    assert not np.array_equal(a["x"], b["x"])
    assert np.all(b["p_supply"] <= a["p_supply"]) and b["p_supply"].min() < a["p_supply"].min() - 1e3


class _PythonApc:
    """The paper's controller called sample by sample from Python (the loop's slow path)."""

    def __init__(self, ctrl):
        self.ctrl = ctrl

    def step_array(self, meas, ref, out):
        apc_step(self.ctrl.state, self.ctrl.params, meas, ref, out)


def test_python_controller_loop_equals_the_compiled_loop_with_lines_and_droop():
    sc = BASE.replace(rig={**LINES, **DROOP}, computation_delay=True)
    compiled = run_setup(instantiate(prepare(sc)))
    setup = instantiate(prepare(sc))
    python = run_setup(setup, python_controller=_PythonApc(setup.controller.obj))
    for name in ("x", "p1", "p2", "u1", "u2", "p_supply", "x_meas"):
        assert np.array_equal(compiled[name], python[name]), name


def test_block_lanes_equal_single_runs_with_lines_and_droop_each_lane_its_own():
    rigs = [{}, LINES, {"lines": {"length": 0.7}}, {**LINES, **DROOP}, DROOP, {"lines": {"length": 3.0}, **DROOP}]
    scenarios = [BASE.replace(seed=3 + i, rig=rig) for i, rig in enumerate(rigs)]
    delays = [instantiate(prepare(sc)).arrays.line_delay for sc in scenarios]
    assert sorted(set(delays)) == [0, 2, 4, 9]
    singles = [_single(instantiate(prepare(sc))) for sc in scenarios]
    setups = [instantiate(prepare(sc)) for sc in scenarios]
    for (rec, failed), single in zip(run_block(setups), singles):
        assert failed == -1
        assert np.array_equal(rec, single)
    # and the setups are left where the single runs leave them
    for sc, s in zip(scenarios, setups):
        alone = instantiate(prepare(sc))
        _single(alone)
        assert np.array_equal(s.arrays.x, alone.arrays.x)


def test_runtime_sim_backend_equals_the_simulated_run_with_lines_and_droop():
    from pneuservo.rt.config import IoConfig

    sc = BASE.replace(rig={**LINES, **DROOP}, computation_delay=True)
    simulated = run(prepare(sc))
    report = run(prepare(sc, io=IoConfig()))  # the runtime's simulated backend
    assert report.exit_code == 0 and report.outcome.completed
    for name in simulated.names:
        assert np.array_equal(simulated[name], report.result[name], equal_nan=True), name
