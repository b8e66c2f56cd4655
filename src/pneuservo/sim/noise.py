"""A run's sensor noise: drawn from its scenario's seed, kept for seeds that repeat.

The noise of a run is a function of its seed, its number of samples and its sensors'
standard deviations (:func:`pneuservo.plant.sensors.draw_sensor_noise`); runs that repeat a
seed (every trial of a tuning study) copy it instead of drawing it again.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..plant.sensors import check_noise_table, draw_sensor_noise
from .caches import CACHES

__all__ = ["draw_noise"]


# Sensor noise tables by (seed, samples, standard deviations) are kept in CACHES.noise from the
# second draw of a key on (CACHES.noise_seen holds the keys drawn once): a tuning study re-runs
# its scenarios' seeds in every trial (drawing 10 s of noise takes ≈ 0.5 ms, a copy ≈ 0.03 ms),
# while a batch over fresh seeds never repeats one and so copies nothing. Never handed out:
# each run gets its own copy.


def draw_noise(setup: Any, out: np.ndarray | None = None) -> np.ndarray:
    """Draw a setup's sensor noise (from its scenario's seed) into ``out`` (or a new array) and
    make it the setup's noise table (the same numbers for the same seed, rig sensors and
    duration every time).

    ``setup`` is a :class:`~pneuservo.sim.run.RunSetup` (its ``scenario.seed``, ``rig.sensors``
    and ``arrays``); ``out`` a C-contiguous float64 array of shape (samples, 3), e.g. a batch
    block's memory.
    """
    sensors, n = setup.rig.sensors, setup.arrays.n_samples
    key = (setup.scenario.seed, n, tuple(sensors.noise_std().tolist()))
    kept = CACHES.noise.get(key)
    if kept is not None:
        if out is None:
            noise = kept.copy()
        else:
            check_noise_table(out, n)
            np.copyto(out, kept)
            noise = out
    else:
        noise = draw_sensor_noise(np.random.default_rng(setup.scenario.seed), sensors, n, out)
        if CACHES.noise_seen.get(key) is None:
            CACHES.noise_seen.put(key, True)
        else:
            CACHES.noise.put(key, noise.copy(), noise.nbytes)
    setup.arrays.noise = noise
    return noise
