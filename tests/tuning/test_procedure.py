"""tuning.procedure: a short coordinate search improves the cost; bad arguments are clear errors."""

import pytest

from pneuservo.params import ParameterError
from pneuservo.sim.scenario import ControllerKind, builtin_scenario
from pneuservo.tuning import procedure as tn


def _short_pid_stage():
    sc = builtin_scenario("position_adaptive").replace(controller=ControllerKind.PID, duration=2.0, metrics_start=1.0)
    params = (tn.Param("kp", 1.0, 2000.0, "baseline", 5.0), tn.Param("ki", 1.0, 1e5, "baseline", 50.0),
              tn.Param("kd", 1e-4, 1.0, "baseline", 0.01))
    return tn.Stage("pid-short", params, (sc,))


def test_short_tuning_run_improves_cost_within_budget():
    res = tn.tune_stage(_short_pid_stage(), budget=8, factor=3.0)
    assert res.n_evaluations <= 8
    assert res.best_cost < 0.8 * res.start_cost
    assert min(e.cost for e in res.evaluations) == pytest.approx(res.best_cost)
    for p in _short_pid_stage().params:
        assert p.lo <= res.best[p.name] <= p.hi


def test_cost_parts_and_values_written_into_the_scenario():
    st = _short_pid_stage()
    sc = tn.apply_values(st.scenarios[0], {"kp": 7.0, "ki": 70.0, "kd": 0.02}, st.params)
    assert sc.baseline == {"kp": 7.0, "ki": 70.0, "kd": 0.02}
    cost, parts = tn.stage_cost(st, {"kp": 7.0, "ki": 70.0, "kd": 0.02})
    assert parts[0]["ok"] and cost == pytest.approx(parts[0]["rms_norm"] + tn.CHATTER_WEIGHT * parts[0]["chatter"]
                                                    + tn.SATURATION_WEIGHT * parts[0]["saturation"])


@pytest.mark.parametrize("kwargs, match", [
    ({"budget": 0}, "budget"), ({"budget": 2.5}, "budget"), ({"factor": 1.0}, "factor"),
    ({"min_factor": 1.0}, "min_factor"), ({"min_factor": 5.0}, "min_factor"),
])
def test_bad_tune_arguments(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        tn.tune_stage(_short_pid_stage(), **kwargs)


def test_bad_params_and_stages():
    with pytest.raises(ParameterError, match="lo < hi"):
        tn.Param("g_f", 1.0, 0.5)
    with pytest.raises(ParameterError, match="lo < hi"):
        tn.Param("g_f", 0.0, 1.0)
    with pytest.raises(ParameterError, match="section"):
        tn.Param("g_f", 0.1, 1.0, "gain")
    with pytest.raises(ParameterError, match="outside"):
        tn.Param("g_f", 0.1, 1.0, start=2.0)
    with pytest.raises(ParameterError, match="no parameters"):
        tn.Stage("x", (), ("position_adaptive",))
    with pytest.raises(ParameterError, match="no scenarios"):
        tn.Stage("x", (tn.Param("k", 1.0, 2.0),), ())
    with pytest.raises(ParameterError, match="repeat"):
        tn.Stage("x", (tn.Param("k", 1.0, 2.0), tn.Param("k", 1.0, 2.0)), ("position_adaptive",))
    with pytest.raises(ParameterError, match="kind"):
        tn.baseline_stage("pidd")
    with pytest.raises(ParameterError, match="Stage"):
        tn.tune_stage("force")


def test_paper_stages_in_paper_order():
    names = [s.name for s in tn.apc_stages()]
    assert names == ["force", "position", "deadband", "model"]
    assert [p.name for p in tn.apc_stages()[0].params] == ["g_f", "g_fd"]
