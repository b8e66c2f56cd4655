"""Batch runner: rows equal single runs, seeds reproduce, Dask = local, bounded memory, errors."""

import math
import tracemalloc

import numpy as np
import pytest

from pneuservo.params import ParameterError
from pneuservo.sim.batch import BatchError, Variant, parallel_map, run_batch
from pneuservo.sim.metrics import scenario_metrics
from pneuservo.sim.result import SimResult
from pneuservo.sim.run import run_scenario
from pneuservo.sim.scenario import Calibration, ControllerKind, builtin_scenario

BASE = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=1.5, metrics_start=0.5)


def _variants(seeds=(0, 1), controllers=(ControllerKind.APC, ControllerKind.PID)):
    out = []
    for s in seeds:
        for c in controllers:
            sc = BASE.replace(seed=s, controller=c, rig={"supply": {"pressure": 560e3 + 20e3 * s}})
            out.append(Variant(sc, description={"seed": s, "controller": c.value, "supply": 560e3 + 20e3 * s}))
    return out


def _same(a: dict, b: dict) -> bool:
    """Row equality with NaN equal to NaN (bit-exact otherwise)."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def test_batch_rows_equal_single_runs_exactly():
    variants = _variants()
    res = run_batch(variants, workers=2)  # process pool
    assert [r["variant"] for r in res.rows] == list(range(len(variants)))
    for v, row in zip(variants, res.rows):
        single = scenario_metrics(run_scenario(v.scenario), v.scenario)
        assert {k: row[k] for k in v.description} == v.description
        assert _same({k: row[k] for k in single}, single), v.description
    assert res.simulated_time == pytest.approx(1.5 * len(variants))
    assert res.traces is None


def test_seeds_reproduce_and_differ():
    variants = _variants(seeds=(3,), controllers=(ControllerKind.APC,))
    a = run_batch(variants, workers=1).rows
    b = run_batch(variants, workers=1).rows
    assert all(_same(x, y) for x, y in zip(a, b))
    other = run_batch([Variant(v.scenario.replace(seed=4), description=v.description) for v in variants], workers=1).rows
    assert other[0]["rms_error"] != a[0]["rms_error"]  # the noise seed matters


def test_local_pool_equals_in_process_and_table_is_a_dataframe():
    pd = pytest.importorskip("pandas")
    variants = _variants(seeds=(0,))
    a = run_batch(variants, workers=1)
    b = run_batch(variants, workers=2, chunks_per_worker=1)
    assert isinstance(a.to_pandas(), pd.DataFrame) and len(a.to_pandas()) == len(variants)
    assert a.to_pandas().equals(b.to_pandas())


def test_dask_backend_gives_the_local_table():
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    variants = _variants(seeds=(0, 1), controllers=(ControllerKind.PID,))
    local = run_batch(variants, workers=1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        seen = []
        remote = run_batch(variants, backend="dask", client=client, progress=lambda d, n: seen.append((d, n)))
        by_address = run_batch(variants[:1], backend="dask", scheduler=cluster.scheduler_address)
    assert remote.to_pandas().equals(local.to_pandas())
    assert _same(by_address.rows[0], local.rows[0])
    assert seen[-1] == (len(variants), len(variants))


def _holds_arrays(obj, depth=0) -> bool:
    if isinstance(obj, (np.ndarray, SimResult)):
        return True
    if depth > 4:
        return False
    if isinstance(obj, dict):
        return any(_holds_arrays(v, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(_holds_arrays(v, depth + 1) for v in obj)
    return False


def _retained_bytes(n: int, keep: bool) -> int:
    variants = [Variant(BASE.replace(seed=i, controller=ControllerKind.PID), description={"seed": i}) for i in range(n)]
    run_batch(variants[:1], workers=1)  # compile / warm caches outside the measurement
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        res = run_batch(variants, workers=1, keep_traces=keep)
        held = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert keep or not _holds_arrays(res.__dict__)
    return held


def test_memory_stays_bounded_without_traces():
    n = 4
    small, large = _retained_bytes(n, False), _retained_bytes(2 * n, False)
    per_run_trace = 1500 * 33 * 8  # one 1.5 s record table
    assert large - small < 0.1 * n * per_run_trace  # rows only: a few kB per run
    kept_small, kept_large = _retained_bytes(n, True), _retained_bytes(2 * n, True)
    assert kept_large - kept_small > 0.5 * n * per_run_trace  # the check can fail: traces do grow


def _broken_metrics(result, scenario):
    raise ValueError("metric exploded")


def test_errors_are_clear():
    v = _variants(seeds=(0,), controllers=(ControllerKind.PID,))
    with pytest.raises(ParameterError, match="no variants"):
        run_batch([])
    with pytest.raises(ParameterError, match=r"variants\[1\] is a str"):
        run_batch([v[0], "position_adaptive"])
    with pytest.raises(ParameterError, match="backend"):
        run_batch(v, backend="spark")
    with pytest.raises(ParameterError, match="workers"):
        run_batch(v, workers=0)
    with pytest.raises(ParameterError, match="client"):
        run_batch(v, backend="local", scheduler="tcp://nowhere:1")
    with pytest.raises(ParameterError, match="description"):
        Variant(BASE, description={"x": [1, 2]})
    with pytest.raises(ParameterError, match="Scenario"):
        Variant("position_adaptive")
    with pytest.raises(BatchError, match=r"variant 0 .*metric exploded"):
        run_batch(v, workers=1, metrics=_broken_metrics)
    bad_rig = Variant(BASE.replace(rig={"supply": {"presure": 5e5}}), description={"case": "typo"})
    with pytest.raises(ParameterError, match=r"variant 0 \{'case': 'typo'\}.*presure"):
        run_batch([bad_rig], workers=1)


def _square(x, offset=0):
    return x * x + offset


def test_parallel_map_keeps_order_on_every_backend():
    items = list(range(7))
    seen = []
    serial, used1 = parallel_map(_square, items, workers=1, offset=1)
    pooled, used2 = parallel_map(_square, items, workers=2, offset=1, progress=lambda d, n: seen.append(d))
    assert serial == pooled == [x * x + 1 for x in items]
    assert (used1, used2) == (1, 2) and seen[-1] == 7


def test_vectorised_blocks_give_the_table_of_single_runs():
    """Blocks (default) and one-by-one runs: the same rows bit for bit, incl. learning."""
    variants = _variants(seeds=(0, 1, 2), controllers=(ControllerKind.APC, ControllerKind.SMC))
    # two APC variants that learn their own deadband first (learning runs go in a block too)
    variants += [Variant(BASE.replace(seed=s, calibration=Calibration.LEARN), description={"seed": s, "learn": True})
                 for s in (5, 6)]
    blocks = run_batch(variants, workers=1, keep_traces=True)
    alone = run_batch(variants, workers=1, vectorise=False)
    assert all(_same(a, b) for a, b in zip(blocks.rows, alone.rows))
    # kept traces are whole, independent copies: every signal equals the single run's
    single = run_scenario(variants[0].scenario)
    kept = blocks.traces[0]
    for name in ("x", "x_d", "p1", "p2", "u1", "u2", "b0_1", "theta_m"):
        assert np.array_equal(kept[name], single[name]), name
    assert [r["variant"] for r in blocks.rows] == list(range(len(variants)))
    with pytest.raises(ParameterError, match="vectorise"):
        run_batch(variants[:1], vectorise="yes")


def test_learn_deadbands_equals_learn_deadband_per_rig():
    import dataclasses

    from pneuservo.plant import default_rig
    from pneuservo.sim.batch import learn_deadbands
    from pneuservo.sim.run import learn_deadband

    base = default_rig()
    rigs = [dataclasses.replace(base, valve_rod=dataclasses.replace(base.valve_rod, overlap_positive=0.40 + 0.05 * i))
            for i in range(3)]
    got = learn_deadbands(rigs, workers=1)
    for rig, cal in zip(rigs, got):
        want, _ = learn_deadband(rig_base=rig)
        assert (cal.valve1, cal.valve2) == (want.valve1, want.valve2)
    assert got[0].valve2.d_p != got[2].valve2.d_p  # the rigs differ, so do their deadbands
    with pytest.raises(ParameterError, match="rigs\\[0\\]"):
        learn_deadbands(["not a rig"])
