"""A runtime log's result: its sample times are k·T of the samples read; a device that repeats a
sample index gives times the metrics must check again (and refuse), not take as valid."""

import numpy as np
import pytest

from pneuservo.params import ParameterError
from pneuservo.rt.recorder import log_columns
from pneuservo.rt.results import result_from_log
from pneuservo.sim.instance import instantiate
from pneuservo.sim.metrics import scenario_metrics
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario

pytestmark = pytest.mark.untimed  # no wall-clock waits: the first pass (tests/conftest.py)

SC = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=1.0, metrics_start=0.2)


def _result(k):
    setup = instantiate(prepare(SC))
    names = [n for n, _ in log_columns(setup.controller.record)]
    table = np.zeros((len(k), len(names)))
    table[:, names.index("k")] = k
    table[:, names.index("x_meas")] = 0.05
    return result_from_log(setup, names, table, {}, truth=False)


def test_a_log_with_increasing_indices_is_measured():
    result = _result(np.arange(1000))
    assert result.valid_times is result.t
    assert np.isfinite(scenario_metrics(result, SC)["rms_error"])


def test_a_repeated_index_makes_the_metrics_check_and_refuse_the_times():
    k = np.arange(1000)
    k[500] = 499  # the device handed the same sample twice
    result = _result(k)
    assert result.valid_times is None
    with pytest.raises(ParameterError, match="strictly increasing"):
        scenario_metrics(result, SC)
