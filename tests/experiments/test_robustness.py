"""Robustness study: seeded sampler within its ranges, per-rig calibration, summary, files."""

import dataclasses
import math

import numpy as np
import pytest

from pneuservo.experiments.robustness import (
    OUTPUT_FILES,
    SAMPLE_KEYS,
    RobustnessRanges,
    rig_from_sample,
    robustness_study,
    sample_rigs,
)
from pneuservo.files import OutputExistsError
from pneuservo.params import ParameterError


def _values(samples):
    return np.array([[s[k] for k, _ in SAMPLE_KEYS] for s in samples])


def test_sampler_is_reproducible_from_the_seed_and_prefix_stable():
    a, b = sample_rigs(50, seed=7), sample_rigs(50, seed=7)
    assert a == b
    assert sample_rigs(10, seed=7) == a[:10]  # the first rigs do not depend on n
    c = sample_rigs(50, seed=8)
    assert not np.array_equal(_values(a), _values(c))
    assert len({s["noise_seed"] for s in a}) == 50


def test_sampler_respects_its_ranges_and_covers_them():
    ranges = RobustnessRanges(overlap=(0.3, 0.4), supply_pressure=(600e3, 610e3), load_force=(-1.0, 1.0))
    v = _values(sample_rigs(400, seed=1, ranges=ranges))
    bounds = np.array(ranges.bounds())
    assert np.all(v >= bounds[:, 0]) and np.all(v <= bounds[:, 1])
    width = bounds[:, 1] - bounds[:, 0]
    assert np.all(v.max(axis=0) - v.min(axis=0) > 0.9 * width)  # spread over the range, not stuck
    fixed = _values(sample_rigs(5, seed=1, ranges=dataclasses.replace(ranges, payload_mass=(0.2, 0.2))))
    assert np.all(fixed[:, [k for k, _ in SAMPLE_KEYS].index("payload_mass")] == 0.2)


def test_bad_ranges_and_arguments_are_named():
    with pytest.raises(ParameterError, match="overlap"):
        RobustnessRanges(overlap=(0.6, 0.3))
    with pytest.raises(ParameterError, match="supply_pressure"):
        RobustnessRanges(supply_pressure=(1.0, 2.0))
    with pytest.raises(ParameterError, match="leakage"):
        RobustnessRanges(leakage=(0.1,))
    with pytest.raises(ParameterError, match="n = 0"):
        sample_rigs(0)
    with pytest.raises(ParameterError, match="unknown controller 'lqr'"):
        robustness_study(1, controllers=["lqr"])
    with pytest.raises(ParameterError, match="force_chamber"):
        robustness_study(1, scenario="force_sine_1hz")


def test_rig_from_sample_sets_every_sampled_quantity():
    s = sample_rigs(1, seed=3)[0]
    rig = rig_from_sample(s)
    assert rig.valve_base.overlap_negative == s["overlap_neg_1"] and rig.valve_rod.overlap_positive == s["overlap_pos_2"]
    assert rig.valve_base.leakage_fraction == s["leakage_1"] and rig.valve_rod.leakage_fraction == s["leakage_2"]
    assert rig.supply.pressure == s["supply_pressure"] and rig.mechanics.payload_mass == s["payload_mass"]
    m = rig.mechanics
    assert m.coulomb_friction == m.static_friction == s["coulomb_friction"]
    assert m.viscous_friction == s["viscous_friction"] and m.load_force == s["load_force"]


def test_tiny_study_calibrates_each_rig_and_writes_its_files(tmp_path):
    seen = []
    st = robustness_study(2, seed=5, controllers=["apc", "pid"], duration=1.5, workers=1,
                          progress=lambda d, n: seen.append((d, n)))
    assert seen[-1] == (6, 6)  # 2 calibrations + 2 rigs × 2 controllers
    assert [(r["rig"], r["controller"]) for r in st.rows] == [(0, "apc"), (0, "pid"), (1, "apc"), (1, "pid")]
    apc = [r for r in st.rows if r["controller"] == "apc"]
    assert apc[0]["cal_d_n1"] != apc[1]["cal_d_n1"]  # each rig learned its own deadband
    assert all(math.isnan(r["cal_d_n1"]) for r in st.rows if r["controller"] == "pid")
    summary = {s["controller"]: s for s in st.summary()}
    assert summary["pid"]["runs"] == 2 and summary["apc"]["median_mm"] > 0
    assert "| apc |" in st.summary_markdown()
    fig, axes = st.plot()
    assert len(axes) == 1 and axes[0].get_ylabel().startswith("RMS")
    paths = st.save(tmp_path)
    assert sorted(p.name for p in paths) == sorted(OUTPUT_FILES)
    with pytest.raises(OutputExistsError):
        st.save(tmp_path)
    again = robustness_study(2, seed=5, controllers=["apc", "pid"], duration=1.5, workers=2)
    assert again.to_pandas().equals(st.to_pandas())  # same seed, another worker count: the same table
