"""Sensor noise kept for repeated seeds (sim/noise.py): the same numbers as a fresh draw, each run its own copy."""

import numpy as np

from pneuservo.plant.sensors import draw_sensor_noise
from pneuservo.sim.caches import CACHES
from pneuservo.sim.instance import instantiate
from pneuservo.sim.noise import draw_noise
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario

SC = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.5, metrics_start=0.1,
                                                         seed=12345)


def _fresh(scenario, setup):
    # the definition: seed → Generator → N(0, 1) → scaled by the sensors' standard deviations
    return draw_sensor_noise(np.random.default_rng(scenario.seed), setup.rig.sensors, setup.arrays.n_samples)


def test_a_kept_table_is_the_fresh_draw_and_each_run_owns_its_copy():
    CACHES.noise.clear()
    CACHES.noise_seen.clear()
    setups = [instantiate(prepare(SC)) for _ in range(4)]  # the second draw of the key keeps the table
    key_kept = len(CACHES.noise)
    assert key_kept == 1
    expected = _fresh(SC, setups[0])
    for s in setups:
        assert np.array_equal(s.arrays.noise, expected)
    setups[3].arrays.noise[:] = 0.0  # a caller writing its run's table changes no other run
    again = instantiate(prepare(SC))
    assert np.array_equal(again.arrays.noise, expected) and not np.shares_memory(again.arrays.noise,
                                                                                 setups[2].arrays.noise)


def test_another_seed_duration_or_sensor_noise_is_another_table():
    CACHES.noise.clear()
    CACHES.noise_seen.clear()
    for _ in range(2):
        base = instantiate(prepare(SC))
    for other in (SC.replace(seed=SC.seed + 1), SC.replace(duration=0.6),
                  SC.replace(rig={"sensors": {"noise_position": 2e-5}})):
        for _ in range(3):
            s = instantiate(prepare(other))
        assert np.array_equal(s.arrays.noise, _fresh(other, s))
        assert s.arrays.noise.shape != base.arrays.noise.shape or not np.array_equal(s.arrays.noise,
                                                                                    base.arrays.noise)


def test_a_batch_block_gets_the_kept_numbers_in_its_own_memory():
    CACHES.noise.clear()
    CACHES.noise_seen.clear()
    for _ in range(2):
        instantiate(prepare(SC))
    setup = instantiate(prepare(SC))  # a run's own noise table, replaced by the block's
    block = np.full((setup.arrays.n_samples, 3), np.nan)
    got = draw_noise(setup, block)
    assert got is block and np.array_equal(block, _fresh(SC, setup))
