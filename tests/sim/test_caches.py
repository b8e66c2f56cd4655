"""CACHES (sim/caches.py): clear() empties every memo of the process, and a run after it is the same, bit for bit."""

import numpy as np

from pneuservo.runs import run
from pneuservo.sim.caches import CACHES
from pneuservo.sim.metrics import scenario_metrics
from pneuservo.sim.plan import prepare
from pneuservo.sim.scenario import Calibration, builtin_scenario
from pneuservo.sim.signal_metrics import amplitude_phase

SC = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.6, metrics_start=0.1,
                                                   seed=4242)


def _fill():
    """Runs and metrics that reach every cache; returns the single run's result."""
    first = run(prepare(SC))
    run(prepare(SC))  # the seed's second draw keeps its noise table
    run([prepare(SC.replace(seed=4243))], workers=1)  # a batch's block memory
    amplitude_phase(first.t, first["x"], first["x_d"], 2.0, 0.1)  # the reference's fit
    first.metadata  # noqa: B018 - the rig's metadata, memoised as JSON
    return first


def _same(a, b):
    assert a.names == b.names
    assert np.array_equal(a.t, b.t)
    for name in a.names:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_clear_empties_every_cache_and_a_run_after_it_is_the_same_bit_for_bit():
    CACHES.clear()
    before = _fill()
    filled = {name: len(memo) for name, memo in CACHES.memos().items()}
    assert set(filled) == {"rigs", "apc_parts", "templates", "tables", "checked", "noise", "noise_seen",
                           "record_json", "reference_fits"}
    assert all(filled.values()), filled  # the fill reached every memo: the test below can fail
    assert CACHES.workspace is not None and CACHES.workspace.nbytes > 0
    assert CACHES.nbytes >= CACHES.templates.nbytes + CACHES.workspace.nbytes > 0

    CACHES.clear()
    assert {name: len(memo) for name, memo in CACHES.memos().items()} == dict.fromkeys(filled, 0)
    assert CACHES.workspace is None and CACHES.nbytes == 0

    after = run(prepare(SC))  # everything built again
    _same(before, after)
    assert scenario_metrics(before, SC) == scenario_metrics(after, SC)
    kept = run(prepare(SC))  # and from the caches again
    _same(before, kept)
