"""One run function: :func:`pneuservo.run` of one plan or many (sim/execute.py, runs.py)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import pneuservo
from pneuservo.params import ParameterError
from pneuservo.sim.metrics import scenario_metrics
from pneuservo.sim.plan import prepare, prepare_learning, prepare_open_loop


@pytest.fixture(scope="module")
def short_plan():
    return prepare("position_adaptive", overrides=["duration=2.0", "metrics_start=1.0"])


def _same(a, b) -> bool:
    return a.names == b.names and all(np.array_equal(a[n], b[n], equal_nan=True) for n in a.names)


def test_the_package_exports_the_run_api_lazily():
    assert pneuservo.run is pneuservo.runs.run
    assert pneuservo.prepare is prepare


def test_a_plan_runs_the_same_twice_and_is_not_written(short_plan):
    before = pickle.dumps(short_plan)
    first, second = pneuservo.run(short_plan), pneuservo.run(short_plan)
    assert _same(first, second)
    assert pickle.dumps(short_plan) == before


def test_a_batch_row_is_the_single_run_of_the_same_plan(short_plan):
    plans = [short_plan, short_plan.with_seed(7)]
    batch = pneuservo.run(plans, workers=1)
    for row, plan in zip(batch.rows, plans):
        alone = scenario_metrics(pneuservo.run(plan), plan.scenario)
        assert row["rms_error"] == alone["rms_error"]
        assert row["seed"] == plan.seed
    assert batch.rows[0]["rms_error"] != batch.rows[1]["rms_error"]  # the seed changes the noise


def test_a_learning_plan_ends_with_its_calibration_alone_and_in_a_batch():
    plan = prepare_learning()
    alone = pneuservo.run(plan).final.calibration
    many = pneuservo.run([plan, plan], workers=1)
    assert many.finals is not None and len(many.finals) == 2
    for final in many.finals:
        assert (final.calibration.valve1, final.calibration.valve2) == (alone.valve1, alone.valve2)
    assert alone.valve1.d_n != pytest.approx(0.45, abs=1e-3)  # it learned: not the initial guess


def test_a_calibration_learned_first_is_the_learning_plans_own():
    plan = prepare("position_adaptive", overrides=["duration=1.0", "metrics_start=0.5", 'calibration="learn"'])
    assert plan.learning is not None
    learned = pneuservo.run(plan.learning).final.calibration
    given = prepare("position_adaptive", overrides=["duration=1.0", "metrics_start=0.5"], calibration=learned)
    assert _same(pneuservo.run(plan), pneuservo.run(given))
    batch = pneuservo.run([plan, given], workers=1)
    assert batch.rows[0]["rms_error"] == batch.rows[1]["rms_error"]


def test_the_final_state_is_read_only(short_plan):
    final = pneuservo.run(short_plan).final
    assert final.controller_state is not None and not final.controller_state.flags.writeable
    assert final.calibration is not None


def test_an_open_loop_plan_runs_alone():
    plan = prepare_open_loop(None, 5.5, 4.5, duration=0.2, seed=1)
    result = pneuservo.run(plan)
    assert len(result.t) == plan.n_samples + 1
    assert result.final.calibration is None
    assert np.ptp(result["x"]) > 0  # the valves open: the rod moves


@pytest.mark.parametrize("call, text", [
    (lambda p: pneuservo.run([]), "no plans"),
    (lambda p: pneuservo.run("position_adaptive"), "RunPlan"),
    (lambda p: pneuservo.run([p, prepare_learning()]), "one kind at a time"),
    (lambda p: pneuservo.run([p], controller=object()), "one plan at a time"),
    (lambda p: pneuservo.run(p, out=pneuservo.RunOutput()), "only a plan with io"),
    (lambda p: pneuservo.run([p.replace(io="x")]), "one plan at a time"),
])
def test_bad_input_names_the_field(short_plan, call, text):
    with pytest.raises(ParameterError, match=text):
        call(short_plan)
