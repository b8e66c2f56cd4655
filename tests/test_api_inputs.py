"""The library's own inputs (not the CLI's): wrong types, values and shapes are ParameterErrors, and a
frozen scenario never changes behind its back."""

import re

import numpy as np
import pytest

from pneuservo.control import ApcGains
from pneuservo.files import OutputExistsError
from pneuservo.params import ParameterError
from pneuservo.plant import Rig, default_rig
from pneuservo.plant.rig_params import RigParams
from pneuservo.sim.scenario import apply_overrides, builtin_scenario


@pytest.mark.parametrize("make, words", [
    (lambda: builtin_scenario("position_adaptive").replace(duration=True), "Scenario.duration = True: expected a number"),
    (lambda: ApcGains(k=True), "ApcGains.k = True: expected a number"),
    (lambda: builtin_scenario("position_adaptive").replace(seed=1.5), "Scenario.seed = 1.5: expected a whole number"),
    (lambda: RigParams(substeps=10.5), "RigParams.substeps = 10.5: expected a whole number in [1, 10000]"),
    (lambda: builtin_scenario("position_adaptive").replace(sed=3), "Scenario.replace: no field 'sed'"),
])
def test_a_flag_for_a_number_a_fraction_for_a_count_or_a_misspelt_field_is_refused(make, words):
    with pytest.raises(ParameterError) as err:
        make()
    assert words in str(err.value)


def test_a_whole_float_count_becomes_an_int():
    assert type(RigParams(substeps=10.0).substeps) is int  # the kernels count with it


def test_overrides_and_replace_leave_the_callers_tables_alone():
    s = builtin_scenario("position_adaptive")
    t = apply_overrides(s, ["rig.mechanics.payload_mass=0.5", "controller='pid'", "baseline.kp=1"])
    assert s.rig == {} and s.baseline == {} and t.rig == {"mechanics": {"payload_mass": 0.5}}
    mine = {"mechanics": {"payload_mass": 0.2}}
    u = s.replace(rig=mine)
    mine["mechanics"]["payload_mass"] = 9.0
    assert u.rig == {"mechanics": {"payload_mass": 0.2}}


def test_a_truthy_overwrite_that_is_not_true_replaces_nothing(tmp_path):
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare
    from pneuservo.sim.scenario import Calibration

    r = run(prepare(builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.1,
                                                                  metrics_start=0.05)))
    path = r.save(tmp_path / "r.parquet")
    before = path.read_bytes()
    with pytest.raises(OutputExistsError, match="overwrite = 'no': expected true or false"):
        r.save(path, overwrite="no")
    assert path.read_bytes() == before


@pytest.mark.parametrize("call, words", [
    (lambda rig: rig.initial_state(position=1.0), "position = 1.0 m: allowed range is [0, 0.0508]"),
    (lambda rig: rig.inputs(u1=float("nan")), "u1 = nan V: allowed range is [0, 10]"),
    (lambda rig: rig.inputs(u2=50.0), "u2 = 50.0 V: allowed range is [0, 10]"),
    (lambda rig: rig.deriv(np.zeros(3), rig.inputs()), "x has shape (3,); expected (10,)"),
    (lambda rig: rig.step(np.zeros(10, dtype=np.float32), rig.inputs()), "x must be a float64 array"),
])
def test_the_rig_refuses_states_and_inputs_its_kernels_cannot_take(call, words):
    with pytest.raises(ParameterError) as err:
        call(Rig(default_rig()))
    assert words in str(err.value)


def test_flags_take_true_or_false_only():
    from pneuservo.control import AdaptiveController
    from pneuservo.experiments.robustness import robustness_study
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare

    ctrl = AdaptiveController(default_rig().cylinder)
    with pytest.raises(ParameterError, match="set_adaptation: b0 = 'no'"):
        ctrl.set_adaptation(b0="no")
    assert ctrl.adaptation["b0"]  # unchanged
    with pytest.raises(ParameterError, match="valve = True"):
        ctrl.set_deadband(True, 0.4, 0.4)
    with pytest.raises(ParameterError, match="deadband d_n = '0.4': expected a number"):
        ctrl.set_deadband(1, "0.4", 0.4)
    plans = [prepare(builtin_scenario("position_adaptive").replace(calibration="none"))]
    with pytest.raises(ParameterError, match="keep_traces = 'no'"):
        run(plans, keep_traces="no")
    with pytest.raises(ParameterError, match="progress = 5"):
        run(plans, progress=5)
    with pytest.raises(ParameterError, match="calibrate = 'no'"):
        robustness_study(2, calibrate="no")


def test_a_baseline_run_still_checks_the_scenario_s_apc_table():
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare

    sc = builtin_scenario("position_adaptive").replace(controller="pid", apc={"foo": 3}, duration=0.1, metrics_start=0.05)
    with pytest.raises(ParameterError, match="scenario.apc: unknown key 'foo'"):
        run(prepare(sc))


@pytest.mark.parametrize("table, words", [
    ({"bogus": 1}, "pid and pid_deadband: baseline: unknown key 'bogus'"),
    ({"kp": -1.0}, "baseline.kp = -1.0 V/m: allowed range is [0, 100000]"),
])
def test_a_run_of_the_paper_s_controller_still_checks_the_scenario_s_baseline_table(table, words):
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare

    sc = builtin_scenario("position_adaptive").replace(baseline=table, duration=0.1, metrics_start=0.05)
    with pytest.raises(ParameterError, match=re.escape(words)):
        run(prepare(sc))
    run(prepare(sc.replace(baseline={"kp": 100.0})))  # a table of one baseline (pid's) is accepted
