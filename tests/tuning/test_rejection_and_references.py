"""A trial that fails or chatters on any rig of the set is rejected; the g_f box; --amplitude / --offset."""

import math
from pathlib import Path

import pytest

from pneuservo.params import ParameterError
from pneuservo.plant.rig_params import default_rig, load_rig
from pneuservo.sim.rig_defaults import rig_gains
from pneuservo.tuning.objective import (
    CHATTER_LIMIT_FLOOR,
    FAIL_COST,
    REFERENCE_SATURATION_MAX,
    RMS_LIMIT_FACTOR,
    Objective,
    chatter_limit,
    rms_limit,
)
from pneuservo.tuning.space import default_space
from pneuservo.tuning.tune import build_objective, tuning_scenarios

ROOT = Path(__file__).resolve().parents[2]
BIG = ROOT / "examples" / "rigs" / "bore40_stroke100.toml"


def _row(trial, rig, scenario=0, rms=0.01, chatter=0.01, saturation=0.0, finite=True):
    return {"trial": trial, "rig": rig, "scenario": scenario, "finite": finite, "rms_norm": rms, "chatter": chatter,
            "saturation": saturation}


def _two_rigs(short_scenario, limits=((0.05,), (0.05,))):
    rig = default_rig()
    return Objective("apc", (short_scenario,), (1.0,), (rig, rig), (None, None), chatter_limits=limits,
                     rig_labels=("fitted", "plausible 1"))


def test_chatter_limit_rule():
    assert chatter_limit(0.03) == pytest.approx(0.05)  # small chatter: + 0.02 V
    assert chatter_limit(1.0) == pytest.approx(1.5)  # large: 1.5 times
    assert chatter_limit(math.nan) == math.inf and chatter_limit(math.inf) == math.inf


def test_a_reference_that_hardly_moves_its_valves_sets_no_near_zero_limit():
    """A reference run pinned at a stop (valves resting, chatter 0) or saturating sets the floor or no limit."""
    assert chatter_limit(0.0) == pytest.approx(CHATTER_LIMIT_FLOOR) and chatter_limit(0.002) == CHATTER_LIMIT_FLOOR
    assert CHATTER_LIMIT_FLOOR > 0.03  # above what a smooth run chatters (docs/tuning.md)
    assert chatter_limit(0.0, saturation=1.0) == math.inf  # the rod sat at a stop with a valve at a rail
    assert chatter_limit(0.6, saturation=REFERENCE_SATURATION_MAX + 0.01) == math.inf
    assert chatter_limit(0.6, saturation=REFERENCE_SATURATION_MAX) == pytest.approx(0.9)
    assert chatter_limit(0.01, saturation=math.nan) == math.inf


def test_a_trial_chattering_on_one_rig_costs_fail_cost_not_a_mean(short_scenario):
    obj = _two_rigs(short_scenario)
    rows = [_row(0, 0), _row(0, 1),  # smooth on both
            _row(1, 0, rms=0.001, chatter=0.001), _row(1, 1, chatter=0.2),  # great on one, chatters on the other
            _row(2, 0), _row(2, 1, finite=False)]  # diverged on one
    costs = obj.trial_costs(rows)
    assert costs[0][0] == pytest.approx(0.01 + 0.05 * 0.01)
    assert costs[1][0] == FAIL_COST and costs[2][0] == FAIL_COST
    # the per-run grid is kept for the record: the chattering run's own cost is its ordinary one
    assert costs[1][1][1][0] == pytest.approx(0.01 + 0.05 * 0.2)
    assert obj.rejection(rows[3]).startswith("chatter 0.2 V > limit 0.05 V")
    assert obj.rejection(rows[5]) == "failed" and obj.rejection(rows[0]) is None
    # without limits only the failed run rejects
    free = _two_rigs(short_scenario, limits=None)
    c = free.trial_costs(rows)
    assert c[1][0] < 1.0 and c[2][0] == FAIL_COST


def test_a_missing_run_rejects_the_trial(short_scenario):
    obj = _two_rigs(short_scenario)
    assert obj.trial_costs([_row(0, 0)])[0][0] == FAIL_COST


def test_bad_limits_and_labels_are_refused(short_scenario):
    with pytest.raises(ParameterError, match="chatter_limits"):
        _two_rigs(short_scenario, limits=((0.05,),))
    with pytest.raises(ParameterError, match="chatter_limits"):
        _two_rigs(short_scenario, limits=((0.05,), (0.0,)))
    with pytest.raises(ParameterError, match="one label per rig"):
        Objective("apc", (short_scenario,), (1.0,), (default_rig(),), (None,), rig_labels=("a", "b"))


def test_the_limits_are_measured_with_the_starting_gains_on_each_rig(short_scenario):
    """``build_objective`` runs the starting gains once per rig and scenario; a gain set that chatters
    (G_f far beyond the box) is rejected, the starting gains are not."""
    from pneuservo.runs import run
    from pneuservo.tuning.objective import tuning_metrics

    obj = build_objective("pid", default_rig(), scenarios=[short_scenario], robust=2, robust_seed=3)
    assert obj.rig_labels == ("rig", "sampled 1")
    rows = run(obj.plans(0, {"apc": {}, "baseline": {}}), metrics=tuning_metrics, workers=1).rows
    for r in rows:
        assert obj.chatter_limits[r["rig"]][r["scenario"]] == pytest.approx(chatter_limit(r["chatter"], r["saturation"]))
    assert obj.trial_costs(rows)[0][0] < 1.0
    wild = run(obj.plans(1, {"apc": {}, "baseline": {"kp": 3000.0, "kd": 1.0}}), metrics=tuning_metrics,
               workers=1).rows
    assert any(obj.rejection(r) for r in wild) and obj.trial_costs(wild)[1][0] == FAIL_COST


@pytest.mark.parametrize("rig", [default_rig(), load_rig(BIG)], ids=["paper", "bore40"])
def test_the_force_gain_box_ends_below_the_cliff(rig):
    """G_f's box: the shipped 0.15 (≈ 31.5 /s · G_fd,0) inside, the 0.58 that chattered on a real rig out."""
    box = {d.name: d for d in default_space("apc", rig)}["g_f"]
    g0 = rig_gains(rig).g_fd
    assert box.lo <= 0.15 <= box.hi and box.hi < 45.0 * g0 < 0.58  # the 40 mm rig's limit cycle from ≈ 45 /s


def test_amplitude_and_offset_move_the_catalogue_references():
    rig = load_rig(BIG)  # 100 mm stroke
    moved = tuning_scenarios("apc", rig, ["position_adaptive", "position_sine_5hz"], amplitude=0.01, offset=0.03)
    assert all(sc.reference.amplitude == 0.01 and sc.reference.offset == 0.03 for sc in moved)
    only = tuning_scenarios("apc", rig, ["position_adaptive"], amplitude=0.02)[0]
    default = tuning_scenarios("apc", rig, ["position_adaptive"])[0]
    assert only.reference.offset == default.reference.offset and only.reference.amplitude == 0.02
    assert default.reference.amplitude > 0.03  # the paper's share of the stroke: 75 % p-p


@pytest.mark.parametrize("kwargs, words", [
    ({"amplitude": 0.06}, "--amplitude 0.06 m: must lie in (0, 0.05] m"),
    ({"amplitude": 0.0}, "--amplitude 0 m"),
    ({"offset": 0.11}, "--offset 0.11 m: must lie in [0, 0.1] m"),
    ({"offset": 0.01}, "--offset 0.01 m: with the amplitude 0.0374016 m the reference leaves"),
    ({"amplitude": 0.03, "offset": 0.08}, "--amplitude 0.03 m: about the offset 0.08 m the reference leaves the "
                                          "rig's stroke [0, 0.1] m; allowed: (0, 0.02] m"),
    ({"amplitude": math.nan}, "--amplitude nan"),
])
def test_a_reference_outside_the_stroke_is_refused(kwargs, words):
    with pytest.raises(ParameterError) as exc:
        tuning_scenarios("apc", load_rig(BIG), ["position_adaptive"], **kwargs)
    assert words in str(exc.value), str(exc.value)


def test_amplitude_is_refused_for_a_scenario_run_as_written(short_scenario):
    with pytest.raises(ParameterError, match="--amplitude: sets the reference of catalogue scenarios"):
        tuning_scenarios("apc", default_rig(), [short_scenario], amplitude=0.01)
    with pytest.raises(ParameterError, match="--offset: sets the reference"):
        tuning_scenarios("apc", default_rig(), ["position_adaptive"], move=False, offset=0.02)


def test_a_trial_worse_than_the_starting_gains_on_one_scenario_is_rejected(short_scenario):
    """The RMS limit: 1.1 × the starting gains' RMS on the same rig and scenario (none where that run failed)."""
    assert rms_limit(0.02) == pytest.approx(RMS_LIMIT_FACTOR * 0.02)
    assert rms_limit(math.nan) == math.inf and rms_limit(1.0) == math.inf  # a failed reference sets no bar
    rig = default_rig()
    obj = Objective("apc", (short_scenario, short_scenario), (1.0, 1.0), (rig,), (None,),
                    rms_limits=((rms_limit(0.01), rms_limit(0.1)),))
    better_on_mean = [_row(1, 0, 0, rms=0.0111), _row(1, 0, 1, rms=0.02)]  # 11 % worse on the first scenario
    within = [_row(2, 0, 0, rms=0.0109), _row(2, 0, 1, rms=0.09)]
    costs = obj.trial_costs(better_on_mean + within)
    assert costs[1][0] == FAIL_COST and costs[2][0] < 0.1
    assert "1.1 × the starting gains'" in obj.rejection(better_on_mean[0])
    with pytest.raises(ParameterError, match="rms_limits"):
        Objective("apc", (short_scenario,), (1.0,), (rig,), (None,), rms_limits=((0.0,),))


def test_build_objective_measures_the_rms_limits_with_the_starting_gains(short_scenario):
    from pneuservo.runs import run
    from pneuservo.tuning.objective import tuning_metrics

    obj = build_objective("pid", default_rig(), scenarios=[short_scenario], robust=2, robust_seed=3)
    rows = run(obj.plans(0, {"apc": {}, "baseline": {}}), metrics=tuning_metrics, workers=1).rows
    for r in rows:
        assert obj.rms_limits[r["rig"]][r["scenario"]] == pytest.approx(rms_limit(r["rms_norm"]))
