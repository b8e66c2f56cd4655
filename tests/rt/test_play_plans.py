"""rt.session.play takes a plan: what `run --io` prepares, what it refuses before the rig moves, and the learning
run before a scenario (learning_first), whose plant a HIL server builds from the RESET body as the client does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pneuservo
from pneuservo.control import GainsFile, save_gains
from pneuservo.params import ParameterError
from pneuservo.plant import load_rig
from pneuservo.rt.config import IoConfig
from pneuservo.rt.session import RunOutput, learning_first, play, with_calibration
from pneuservo.sim.instance import instantiate
from pneuservo.sim.own_loop import scenario_on_rig
from pneuservo.sim.plan import prepare, prepare_learning, prepare_open_loop, prepare_programme
from pneuservo.sim.programme import Programme, Segment
from pneuservo.sim.rig_defaults import calibration_scenario
from pneuservo.sim.run import build_rig
from pneuservo.sim.scenario import Calibration, apply_overrides, builtin_scenario_names, resolve_scenario

RIG40 = Path(__file__).resolve().parents[2] / "examples" / "rigs" / "bore40_stroke100.toml"
IO40 = IoConfig(rig=str(RIG40))


def _as_run_io_assembled(name: str, rig, gains, overrides: list[str]):
    """The scenario `run NAME --io` assembled before it prepared a plan: the --set values, the move to the rig
    (a catalogue name only), the gains file, the --set values again."""
    sc = resolve_scenario(name)
    if overrides:
        sc = apply_overrides(sc, overrides)
    sc = scenario_on_rig(sc, rig, gains, move=name in builtin_scenario_names())
    if overrides:
        sc = apply_overrides(sc, overrides)
    return sc


@pytest.mark.parametrize("case", ["catalogue on the 40 mm rig", "a scenario file on the 40 mm rig",
                                  "a baseline with gains", "no rig"])
def test_prepare_assembles_the_scenario_run_io_ran(case, tmp_path):
    rig = load_rig(RIG40)
    gains, overrides, name = None, ["duration=2", "metrics_start=1"], "position_sine_5hz"
    if case == "a scenario file on the 40 mm rig":
        name = str(tmp_path / "mine.toml")
        Path(name).write_text('name = "mine"\nmode = "position"\nduration = 3.0\nmetrics_start = 1.0\ncalibration = "learn"\n'
                              '[reference]\nkind = "sine"\namplitude = 0.01\noffset = 0.05\nfrequency = 1.0\n')
    elif case == "a baseline with gains":
        gains = GainsFile.from_gains("pid", {"kp": 150.0})
        overrides = [*overrides, "controller=pid", "reference.amplitude=0.01"]
    elif case == "no rig":
        rig = None
        overrides = [*overrides, "reference.amplitude=0.01"]
    want = _as_run_io_assembled(name, rig, gains, overrides)
    plan = prepare(name, rig=rig, gains=gains, overrides=overrides, io=IoConfig(rig=str(RIG40) if rig else ""))
    assert plan.scenario == want
    assert plan.rig_base == rig and plan.rig == build_rig(want, rig)
    if case == "a baseline with gains":
        assert plan.controller.gains.kp == 150.0 and plan.learning is None
    else:  # calibration = "learn": the learning plan the run on a rig runs first is on the scenario's rig
        learning = learning_first(plan)
        assert learning == prepare_learning(build_rig(want, rig), calibration_scenario(rig)).replace(
            io=plan.io, description={"rig_scenario": plan.to_dict()["scenario"]})


def test_a_gains_file_path_is_what_run_gains_loads(tmp_path):
    from pneuservo.control import load_gains

    path = save_gains(GainsFile.from_gains("pid", {"kp": 120.0}), tmp_path / "gains.toml")
    sets = ["controller=pid", "duration=2", "metrics_start=1"]
    plan = prepare("position_adaptive", rig=load_rig(RIG40), gains=path, overrides=sets, io=IO40)
    assert plan.scenario == _as_run_io_assembled("position_adaptive", load_rig(RIG40), load_gains(path), sets)


POSITION = resolve_scenario("position_adaptive").replace(calibration=Calibration.NONE)
PROGRAMME = Programme("hold", "5 V", True, (Segment("hold", 0.05, u1=5.0, u2=5.0),))


@pytest.mark.parametrize("bad, words", [
    (lambda: play("position_adaptive"), "expected a RunPlan"),
    (lambda: play(prepare("position_adaptive")), "plan.io"),
    (lambda: play(prepare("position_adaptive", io=IoConfig()).replace(learning=None), out={"dir": "x"}),
     "expected a RunOutput"),
    (lambda: play(prepare("position_adaptive", io=IoConfig())), "calibration = 'learn'"),
    (lambda: play(prepare("position_adaptive", rig=RIG40, io=IoConfig())), "plan.rig_base: not the rig"),
    (lambda: play(prepare("position_adaptive", io=IO40)), "plan.rig_base: not the rig"),
    (lambda: play(prepare_open_loop(None, 5.0, 5.0, duration=0.1).replace(io=IoConfig())), "prepare_programme"),
    (lambda: play(prepare_programme(PROGRAMME, noise=False).replace(io=IoConfig())), "plan.noise"),
    (lambda: play(prepare_learning(None, POSITION).replace(io=IoConfig())), "force scenario"),
    (lambda: learning_first(prepare("position_adaptive", overrides=["calibration=none"], io=IoConfig())),
     "learns no deadband first"),
    (lambda: with_calibration(prepare("position_adaptive", io=IoConfig()), "deadband.toml"),
     "expected a DeadbandCalibration"),
    (lambda: pneuservo.run(prepare("position_adaptive", io=IoConfig()), controller=object()), "controller"),
])
def test_what_play_refuses_before_the_rig_moves(bad, words):
    with pytest.raises(ParameterError) as err:
        bad()
    assert words in str(err.value) and "\n" not in str(err.value)


def test_run_output_is_one_class_wherever_it_is_named():
    import pneuservo.rt as rt
    import pneuservo.runs as runs

    assert pneuservo.RunOutput is runs.RunOutput is rt.RunOutput is RunOutput
    assert rt.play is play


def test_a_hil_server_builds_the_learning_plant_the_client_plans():
    """The RESET body of learning_first's plan (its scenario, learning, rig_scenario) gives the server, on the same
    base rig, the set-up the client's plan instantiates: same rig, same initial state, same noise."""
    from pneuservo.rt.hil import HilServer
    from pneuservo.sim.scenario import scenario_to_dict

    plan = prepare("position_adaptive", rig=RIG40, overrides=["duration=1", "metrics_start=0.5",
                                                              "rig.sensors.noise_pressure=2000.0"], io=IO40)
    learning = learning_first(plan, calibration_scenario(load_rig(RIG40)).replace(duration=0.5, metrics_start=0.0))
    body = {"scenario": scenario_to_dict(learning.scenario), "learning": True,
            "rig_scenario": learning.description["rig_scenario"], "faults": []}
    server = HilServer(rig_base=load_rig(RIG40), port=0)
    try:
        setup, _, name = server._build(body)
        plain, _, _ = server._build({"scenario": scenario_to_dict(plan.scenario), "learning": False, "faults": []})
    finally:
        server.close()
    mine = instantiate(learning)
    assert name == learning.scenario.name and setup.rig == mine.rig and setup.rig.sensors.noise_pressure == 2000.0
    for field in ("x", "noise", "dist", "plant_p"):
        assert np.array_equal(getattr(setup.arrays, field), getattr(mine.arrays, field)), field
    # the scenario itself (calibration = 'learn'): the server neither learns nor loads a deadband for its plant
    client = instantiate(plan.replace(learning=None))
    assert np.array_equal(plain.arrays.x, client.arrays.x) and np.array_equal(plain.arrays.noise, client.arrays.noise)
