"""The run plan: frozen, picklable, a plain table and back; instantiated and run, it gives what simulating it gives, bit for
bit."""

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from pneuservo.params import ParameterError
from pneuservo.runs import run
from pneuservo.sim import (
    PlanKind,
    RunPlan,
    instantiate,
    prepare,
    prepare_learning,
    prepare_open_loop,
    prepare_programme,
)
from pneuservo.sim.run import build_rig, learned_calibration, run_setup
from pneuservo.sim.scenario import apply_overrides, builtin_scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
RIG40 = EXAMPLES / "rigs" / "bore40_stroke100.toml"


def _same(a, b):
    assert a.names == b.names
    assert np.array_equal(a.t, b.t)
    for name in a.names:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def _sc(name="position_adaptive", *overrides):
    return apply_overrides(builtin_scenario(name), list(overrides))


@pytest.fixture(scope="module")
def calibration_file(tmp_path_factory):
    """A calibration file of the paper's controller, off its initial guess (so that loading it shows)."""
    from pneuservo.control.calibration import calibration_from_controller, save_calibration
    from pneuservo.sim.run import build_controller

    sc = _sc()
    ctrl = build_controller(sc, build_rig(sc)).obj
    cal = calibration_from_controller(ctrl, note="test")
    cal = dataclasses.replace(cal, valve1=dataclasses.replace(cal.valve1, d_n=0.41, d_p=0.33, b0=0.02),
                              valve2=dataclasses.replace(cal.valve2, d_n=0.37, d_p=0.44, b0=-0.01))
    path = tmp_path_factory.mktemp("cal") / "deadband.toml"
    save_calibration(cal, path)
    return path


@pytest.fixture(scope="module")
def plans(calibration_file):
    return {
        "learn": prepare("position_adaptive", overrides=["duration=4", "metrics_start=1"]),
        "file": prepare("position_adaptive", calibration=calibration_file),
        "pid": prepare(_sc("position_adaptive", "controller=pid", "calibration=none", "duration=4", "metrics_start=1")),
        "learning": prepare_learning(RIG40),
        "programme": prepare_programme(_programme(), RIG40, seed=3),
        "open_loop": prepare_open_loop(None, np.linspace(4.0, 6.0, 500), np.full(500, 5.5), seed=2),
    }


def _programme():
    from pneuservo.sim.programme import Programme, Segment

    return Programme("short", "a hold, a ramp and a chirp", True,
                     (Segment("hold", 0.05, 6.0, 4.0), Segment("ramp", 0.1, 6.0, 4.0, 4.0, 6.0),
                      Segment("chirp", 0.2, 5.0, 5.0, amplitude1=0.8, amplitude2=-0.8, f0=2.0, f1=20.0)))


# ------------------------------------------------------------------------------------------- the plan as a value
def test_a_plan_is_frozen(plans):
    p = plans["learn"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.scenario = None
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.controller.calibration = None
    with pytest.raises(ValueError, match="read-only"):
        plans["open_loop"].commands[0][0] = 1.0


@pytest.mark.parametrize("name", ["learn", "file", "pid", "learning", "programme", "open_loop"])
def test_pickle_and_the_plain_table_give_the_same_plan(plans, name):
    p = plans[name]
    back = pickle.loads(pickle.dumps(p))
    assert back == p and back is not p
    table = p.to_dict()
    assert RunPlan.from_dict(table) == p
    assert RunPlan.from_dict(json.loads(json.dumps(table))) == p  # plain values only: a file or a request body
    for arr in back.commands or ():
        assert not arr.flags.writeable


def test_equality_sees_every_field(plans):
    p = plans["open_loop"]
    assert p != p.with_seed(3) and p.with_seed(3).seed == 3
    u1 = p.commands[0].copy()
    u1[-1] = 5.0
    assert p != p.replace(commands=(u1, p.commands[1]))
    q = plans["pid"]
    assert q.with_seed(7) == prepare(q.scenario.replace(seed=7)) and q.with_seed(7).learning is None


def test_replace_rebuilds_what_the_scenario_gives_and_refuses_a_rig_of_its_own(plans):
    p = plans["pid"]
    q = p.replace(scenario=p.scenario.replace(baseline={"kp": 150.0}))
    assert q.controller.gains.kp == 150.0 and q == prepare(p.scenario.replace(baseline={"kp": 150.0}))
    with pytest.raises(ParameterError, match=r"RunPlan\.rig: not the rig"):
        p.replace(rig=plans["learning"].rig)
    with pytest.raises(ParameterError, match=r"RunPlan\.controller: not the controller"):
        p.replace(controller=plans["file"].controller)
    with pytest.raises(ParameterError, match=r"RunPlan\.replace: no field 'seed'"):
        p.replace(seed=3)


# ------------------------------------------------------------------------------ instantiate = the simulated run's set-up
def test_an_instance_is_the_setup_of_the_same_run_array_by_array(plans, calibration_file):
    from pneuservo.control.calibration import load_calibration

    p = plans["file"]
    new, old = instantiate(p), instantiate(prepare(p.scenario, calibration=load_calibration(calibration_file)))
    assert new.scenario == old.scenario and new.rig == old.rig
    for f in dataclasses.fields(old.arrays):
        a, b = getattr(new.arrays, f.name), getattr(old.arrays, f.name)
        if isinstance(b, np.ndarray):
            assert a is not b and a.dtype == b.dtype and np.array_equal(a, b), f.name
        else:
            assert a == b, f.name
    assert np.array_equal(new.t, old.t)
    assert np.array_equal(new.controller.state, old.controller.state)
    assert np.array_equal(new.controller.params, old.controller.params)
    assert new.controller.record == old.controller.record and new.controller.description == old.controller.description
    assert instantiate(p).arrays.x is not new.arrays.x  # a fresh instance every time


def test_the_paper_controller_with_a_calibration_file_runs_as_the_simulated_plan(plans, calibration_file):
    from pneuservo.control.calibration import load_calibration

    p = plans["file"]
    assert p.learning is None and p.controller.calibration == load_calibration(calibration_file)
    _same(run_setup(instantiate(p)), run(prepare(builtin_scenario("position_adaptive"),
                                                 calibration=load_calibration(calibration_file))))


def test_calibration_learn_is_a_nested_learning_plan_and_runs_as_the_simulated_plan(plans):
    p = plans["learn"]
    assert p.learning.kind is PlanKind.LEARNING and p.controller.calibration is None
    assert p.learning.rig == build_rig(p.learning.scenario, p.learning.rig_base)
    _same(run_setup(instantiate(p)), run(prepare(p.scenario)))
    setup = instantiate(p.learning)  # the learning run itself, as simulating its plan runs it
    learned = run(prepare_learning(build_rig(p.scenario)))
    _same(run_setup(setup), learned)
    assert _learned(learned_calibration(setup)) == _learned(learned.final.calibration)


def test_pid_and_a_force_scenario_run_as_the_simulated_plan(plans):
    p = plans["pid"]
    assert p.controller.settings is None and p.controller.calibration is None
    _same(run_setup(instantiate(p)), run(prepare(p.scenario)))
    force = prepare("force_sine_3hz", overrides=["duration=2", "metrics_start=0.5"])
    assert force.rig.mechanics.blocked and force.learning is not None
    _same(run_setup(instantiate(force)), run(prepare(force.scenario)))


def test_a_moved_scenario_with_gains_and_set_values_runs_as_the_simulate_command(tmp_path):
    from cli_runner import run_cli
    from pneuservo.control import GainsFile, save_gains
    from pneuservo.sim.logs import open_log

    gains = tmp_path / "gains.toml"
    save_gains(GainsFile.from_gains("apc", {"k": 3.0, "lam": 40.0}, {"theta_leakage": 0.2}), gains)
    sets = ["duration=4", "metrics_start=1", "reference.amplitude=0.02", "apc.gains.k=2.5"]
    cli = run_cli(["simulate", "position_adaptive", "--rig", RIG40, "--gains", gains, "--out", tmp_path / "out",
                   *[a for s in sets for a in ("--set", s)]])
    assert cli.exit_code == 0, cli.output
    p = prepare("position_adaptive", rig=RIG40, gains=gains, overrides=sets)
    assert p.scenario.reference.amplitude == 0.02 and p.controller.gains.k == 2.5 and p.controller.gains.lam == 40.0
    assert p.rig.cylinder.bore == 0.040 and p.learning.rig_base.cylinder.bore == 0.040
    _same(run_setup(instantiate(p)), open_log(tmp_path / "out" / "position_adaptive.parquet"))


def test_which_rig_the_deadband_is_learned_on():
    """prepare learns where a run on hardware learns (rt.session.learning_first, what `run --io` plays first):
    on the scenario's built rig (R with the scenario's rig changes: here its sensor noise), blocked, with R's
    calibration programme. So `simulate --rig R` and `run --io` (rig R) learn the same deadband."""
    from pneuservo.plant.rig_params import load_rig
    from pneuservo.rt.session import learning_first
    from pneuservo.sim.rig_defaults import calibration_scenario

    rig = load_rig(RIG40)
    p = prepare("position_adaptive", rig=rig, overrides=["duration=4", "metrics_start=1",
                                                          "rig.sensors.noise_pressure=2000.0"])
    assert p.learning == prepare_learning(build_rig(p.scenario, rig), calibration_scenario(rig))
    assert p.learning.rig.sensors.noise_pressure == 2000.0
    on_rig = learning_first(p)
    assert on_rig.replace(io=None, description={}) == p.learning.replace(description={})
    simulate_cal = run(p.learning).final.calibration
    assert _learned(learned_calibration(_ran(instantiate(p.learning)))) == _learned(simulate_cal)
    # the comparison can tell rigs apart: R itself (without the scenario's noise) learns another deadband
    other = run(prepare_learning(rig, calibration_scenario(rig))).final.calibration
    assert _learned(other) != _learned(simulate_cal)
    # without a rig, the learning runs on the scenario's built rig with the built-in programme
    assert prepare("position_adaptive", overrides=["rig.sensors.noise_pressure=2000.0"]).learning.rig.sensors \
        .noise_pressure == 2000.0


def _learned(cal):
    """What a calibration learned (not when)."""
    return dataclasses.replace(cal, created="")


def _ran(setup):
    run_setup(setup)
    return setup


# ---------------------------------------------------------------------------------------------------- open loop
def test_a_programme_and_given_commands_run_as_simulate_open_loop(plans):
    from pneuservo.identify.excitation import simulate_programme
    from pneuservo.plant.rig_params import default_rig, load_rig
    from pneuservo.sim.open_loop import simulate_open_loop

    def run(setup):
        r = simulate_open_loop(setup.rig, setup.u1, setup.u2, setup.duration, seed=setup.seed, noise=setup.noise)
        r.metadata.update(setup.metadata)
        return r

    p = plans["programme"]
    assert p.rig.mechanics.blocked and p.n_samples == 350
    old = simulate_programme(load_rig(RIG40), _programme(), seed=3)
    new = run(instantiate(p))
    _same(new, old)
    assert new.metadata == old.metadata
    q = plans["open_loop"]
    _same(run(instantiate(q)), simulate_open_loop(default_rig(), np.linspace(4.0, 6.0, 500), 5.5, 0.5, seed=2))
    held = prepare_open_loop(None, 5.2, 4.8, 1, duration=0.25)
    _same(run(instantiate(held)), simulate_open_loop(default_rig(), 5.2, 4.8, 0.25, seed=1))


# ------------------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("call, field", [
    (lambda: prepare(42), "scenario = 42"),
    (lambda: prepare("position_adaptive", overrides="duration=3"), "overrides = 'duration=3'"),
    (lambda: prepare("position_adaptive", overrides=["nope=3"]), "unknown key 'nope'"),
    (lambda: prepare("position_adaptive", rig=3.0), "rig = 3.0"),
    (lambda: prepare("position_adaptive", gains=1), "gains = 1"),
    (lambda: prepare("position_adaptive", calibration=1), "calibration = 1"),
    (lambda: prepare("position_adaptive", move="yes"), "move = 'yes'"),
    (lambda: prepare("position_adaptive", overrides=["apc.gains.k=-1"]), "apc.gains.k"),
    (lambda: prepare_learning(None, "deadband_learning"), "scenario = 'deadband_learning'"),
    (lambda: prepare_programme("p.toml"), "programme = 'p.toml'"),
    (lambda: prepare_open_loop(None, 11.0, 5.0, duration=1.0), "RunPlan.commands.u1"),
    (lambda: prepare_open_loop(None, [5.0, 5.0], [5.0], 0), "RunPlan.commands: u1 has 2 samples"),
    (lambda: prepare_open_loop(None, 5.0, 5.0), "duration = None"),
    (lambda: prepare_open_loop(None, 5.0, 5.0, -1, duration=1.0), "RunPlan.noise_seed = -1"),
    (lambda: instantiate("plan"), "plan = 'plan'"),
    (lambda: RunPlan.from_dict({"kind": "closed"}), "plan.kind = 'closed'"),
    (lambda: RunPlan.from_dict([]), "plan: expected a table"),
])
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ParameterError) as exc:
        call()
    assert field in str(exc.value)
    assert "\n" not in str(exc.value)


def test_a_plan_of_one_kind_has_none_of_the_other_kinds_fields(plans):
    with pytest.raises(ParameterError, match=r"RunPlan\.commands: a closed_loop plan has none"):
        plans["pid"].replace(commands=plans["open_loop"].commands)
    with pytest.raises(ParameterError, match=r"RunPlan\.learning: only the paper's controller"):
        plans["pid"].replace(learning=plans["learning"])
    with pytest.raises(ParameterError, match=r"RunPlan\.learning: expected a learning plan"):
        plans["learn"].replace(learning=plans["pid"])
    table = plans["pid"].to_dict()
    table["extra"] = 1
    with pytest.raises(ParameterError, match="plan: unknown key 'extra'"):
        RunPlan.from_dict(table)


def test_a_plan_keeps_the_runtime_io_and_writes_it_as_a_table():
    from pneuservo.rt.config import IoConfig, load_io_config

    io = load_io_config(EXAMPLES / "io_sim.toml")
    p = prepare("position_adaptive", io=io, overrides=["calibration=none"])
    table = json.loads(json.dumps(p.to_dict()))
    assert RunPlan.from_dict(table, io_type=IoConfig) == p
    assert RunPlan.from_dict(table).io == table["io"] != io  # without the type the table stays a table
    assert pickle.loads(pickle.dumps(p)).io == io


@pytest.mark.parametrize("overrides, words", [
    (["reference.offset=0.1"], "81 … 119 mm, outside the rig's stroke [0, 50.8] mm"),
    (["reference.amplitude=0.03"], "-4.6 … 55.4 mm"),
    # a 0.1 Hz sine about 35 mm: inside for the first 1.5 s, its crest (54 mm) at 2.5 s: every sample is checked
    (["reference.offset=0.035", "reference.frequency=0.1"], "16 … 54 mm"),
    # 80 s, more than one chunk of samples: the 0.01 Hz sine's crest at 25 s … its trough (16 mm) at 75 s
    (["reference.offset=0.035", "reference.frequency=0.01", "duration=80"], "16 … 54 mm"),
])
def test_a_position_reference_that_leaves_the_stroke_is_refused(overrides, words):
    with pytest.raises(ParameterError, match="reference: the position reference spans") as err:
        prepare("position_adaptive", overrides=overrides)
    assert words in str(err.value) and "end stop" in str(err.value) and "\n" not in str(err.value)
    prepare("position_adaptive", overrides=["reference.offset=0.0315", "reference.amplitude=0.0193"])  # 12.2 … 50.8 mm
    assert "set reference.offset and reference.amplitude" in str(err.value)


def test_the_refusal_of_a_constant_reference_names_its_value():
    """A constant reference has no offset and amplitude to set."""
    with pytest.raises(ParameterError, match=r"spans 60 … 60 mm.*; set reference\.value so that it stays inside$"):
        prepare("position_adaptive", overrides=['reference={kind = "constant", value = 0.06}'])


def test_a_negative_chamber_force_reference_is_refused_and_a_saturating_one_runs():
    # a negative chamber force (what ran the learning to 99 % and then failed on its initial pressures); the 1 Hz
    # sine swings ±67.5 N about its offset
    with pytest.raises(ParameterError, match="reference: the force_chamber reference spans") as err:
        prepare("force_sine_1hz", overrides=["reference.offset=-1000"])
    assert "-1068 … -932.5 N; a chamber's absolute force p·a is never negative" in str(err.value)
    assert "\n" not in str(err.value)
    # above what the supply makes (354.7 N in the bore at 620 kPa), or a net force beyond it: the valves saturate
    prepare("force_sine_1hz", overrides=["reference.offset=330", "reference.amplitude=10"])
    prepare("force_sine_1hz", overrides=["mode='force_net'", "reference.offset=-1000"])
    # the README's example and the robustness study's low supplies: the built-in learning programme (177.5 …
    # 312.5 N) on a rig whose supply cannot reach its top is not refused
    prepare("position_adaptive", overrides=["rig.supply.pressure=5.2e5"])


def test_a_calibration_that_does_not_fit_the_run_s_controller_is_refused_by_prepare():
    """Another cylinder, or the other leakage law (b0 means another thing): refused as the plan is made, not as
    the run starts (after a progress bar, on a real rig after its set-up)."""
    from pneuservo.control import AdaptiveController, ApcSettings

    other_law = AdaptiveController(settings=ApcSettings(leakage_model="constant"))  # the shipped law: "pressure"
    other_law.set_deadband(1, 0.6, 0.5, 0.03)
    with pytest.raises(ParameterError, match="learned with leakage_model = 'constant'"):
        prepare("position_adaptive", calibration=other_law.calibration())
    same = AdaptiveController()
    same.set_deadband(1, 0.6, 0.5, 0.03)
    plan = prepare("position_adaptive", calibration=same.calibration())
    assert plan.controller.calibration == same.calibration()
    with pytest.raises(ParameterError, match="the deadband was learned on another cylinder"):
        prepare("position_adaptive", calibration=same.calibration(), overrides=["rig.cylinder.bore=0.032"])


def test_a_scenario_file_s_calibration_file_is_found_from_its_own_folder(tmp_path, monkeypatch, calibration_file):
    """As an I/O file's paths: a relative ``calibration_file`` was read from the folder the command ran in."""
    import shutil

    from pneuservo.control.calibration import load_calibration
    from pneuservo.params import ParameterError
    from pneuservo.sim.scenario import load_scenario

    (tmp_path / "cal").mkdir()
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "elsewhere").mkdir()
    shutil.copy(calibration_file, tmp_path / "cal" / "mine.toml")
    body = 'calibration = "file"\nduration = 0.2\nmetrics_start = 0.1\ncalibration_file = "{}"\n'
    (tmp_path / "scenarios" / "mine.toml").write_text(body.format("../cal/mine.toml"))
    (tmp_path / "scenarios" / "gone.toml").write_text(body.format("nothere.toml"))
    monkeypatch.chdir(tmp_path / "elsewhere")
    plan = prepare(load_scenario("../scenarios/mine.toml"))
    assert plan.controller.calibration == load_calibration(calibration_file)
    with pytest.raises(ParameterError, match=r"^scenario\.calibration_file: .*nothere\.toml: no such calibration file"):
        prepare(load_scenario("../scenarios/gone.toml"))
