"""Batch runner: rows equal single runs, seeds reproduce, Dask = local, bounded memory, errors."""

import math
import tracemalloc

import numpy as np
import pytest

from pneuservo.params import ParameterError
from pneuservo.runs import run
from pneuservo.sim.batch import BatchError, parallel_map
from pneuservo.sim.metrics import scenario_metrics
from pneuservo.sim.plan import prepare, prepare_learning
from pneuservo.sim.result import SimResult
from pneuservo.sim.scenario import Calibration, ControllerKind, builtin_scenario

BASE = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=1.5, metrics_start=0.5)


def _plans(seeds=(0, 1), controllers=(ControllerKind.APC, ControllerKind.PID)):
    out = []
    for s in seeds:
        for c in controllers:
            sc = BASE.replace(seed=s, controller=c, rig={"supply": {"pressure": 560e3 + 20e3 * s}})
            out.append(prepare(sc, description={"seed": s, "controller": c.value, "supply": 560e3 + 20e3 * s}))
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
    plans = _plans()
    res = run(plans, workers=2)  # process pool
    assert [r["variant"] for r in res.rows] == list(range(len(plans)))
    for p, row in zip(plans, res.rows):
        single = scenario_metrics(run(p), p.scenario)
        assert {k: row[k] for k in p.description} == p.description
        assert _same({k: row[k] for k in single}, single), p.description
    assert res.simulated_time == pytest.approx(1.5 * len(plans))
    assert res.traces is None


def test_seeds_reproduce_and_differ():
    plans = _plans(seeds=(3,), controllers=(ControllerKind.APC,))
    a = run(plans, workers=1).rows
    b = run(plans, workers=1).rows
    assert all(_same(x, y) for x, y in zip(a, b))
    other = run([p.with_seed(4) for p in plans], workers=1).rows
    assert other[0]["rms_error"] != a[0]["rms_error"]  # the noise seed matters


def test_local_pool_equals_in_process_and_table_is_a_dataframe():
    pd = pytest.importorskip("pandas")
    plans = _plans(seeds=(0,))
    a = run(plans, workers=1)
    b = run(plans, workers=2)
    assert isinstance(a.to_pandas(), pd.DataFrame) and len(a.to_pandas()) == len(plans)
    assert a.to_pandas().equals(b.to_pandas())


def test_dask_backend_gives_the_local_table():
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    plans = _plans(seeds=(0, 1), controllers=(ControllerKind.PID,))
    local = run(plans, workers=1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        seen = []
        remote = run(plans, backend="dask", client=client, progress=lambda d, n: seen.append((d, n)))
        by_address = run(plans[:1], backend="dask", scheduler=cluster.scheduler_address)
    assert remote.to_pandas().equals(local.to_pandas())
    assert _same(by_address.rows[0], local.rows[0])
    assert seen[-1] == (len(plans), len(plans))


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
    plans = [prepare(BASE.replace(seed=i, controller=ControllerKind.PID), description={"seed": i}) for i in range(n)]
    run(plans[:1], workers=1)  # compile / warm caches outside the measurement
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        res = run(plans, workers=1, keep_traces=keep)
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
    v = _plans(seeds=(0,), controllers=(ControllerKind.PID,))
    with pytest.raises(ParameterError, match="no plans"):
        run([])
    with pytest.raises(ParameterError, match=r"plans\[1\] = 'position_adaptive': expected a RunPlan"):
        run([v[0], "position_adaptive"])
    with pytest.raises(ParameterError, match="backend"):
        run(v, backend="spark")
    with pytest.raises(ParameterError, match="workers"):
        run(v, workers=0)
    with pytest.raises(ParameterError, match="client"):
        run(v, backend="local", scheduler="tcp://nowhere:1")
    with pytest.raises(ParameterError, match="description"):
        run([prepare(BASE, description={"x": [1, 2]})], workers=1)
    with pytest.raises(BatchError, match=r"variant 0 .*metric exploded"):
        run(v, workers=1, metrics=_broken_metrics)
    with pytest.raises(ParameterError, match="presure"):  # a misspelt rig field: refused before any run
        prepare(BASE.replace(rig={"supply": {"presure": 5e5}}), description={"case": "typo"})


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
    plans = _plans(seeds=(0, 1, 2), controllers=(ControllerKind.APC, ControllerKind.SMC))
    # two APC runs that learn their own deadband first (learning runs go in a block too)
    plans += [prepare(BASE.replace(seed=s, calibration=Calibration.LEARN), description={"seed": s, "learn": True})
              for s in (5, 6)]
    blocks = run(plans, workers=1, keep_traces=True)
    alone = run(plans, workers=1, vectorise=False)
    assert all(_same(a, b) for a, b in zip(blocks.rows, alone.rows))
    # kept traces are whole, independent copies: every signal equals the single run's
    single = run(plans[0])
    kept = blocks.traces[0]
    for name in ("x", "x_d", "p1", "p2", "u1", "u2", "b0_1", "theta_m"):
        assert np.array_equal(kept[name], single[name]), name
    assert [r["variant"] for r in blocks.rows] == list(range(len(plans)))
    with pytest.raises(ParameterError, match="vectorise"):
        run(plans[:1], vectorise="yes")


def test_a_batch_of_learning_plans_equals_each_learning_run_alone():
    import dataclasses

    from pneuservo.plant import default_rig

    base = default_rig()
    rigs = [dataclasses.replace(base, valve_rod=dataclasses.replace(base.valve_rod, overlap_positive=0.40 + 0.05 * i))
            for i in range(3)]
    got = [f.calibration for f in run([prepare_learning(r) for r in rigs], workers=1).finals]
    for rig, cal in zip(rigs, got):
        want = run(prepare_learning(rig)).final.calibration
        assert (cal.valve1, cal.valve2) == (want.valve1, want.valve2)
    assert got[0].valve2.d_p != got[2].valve2.d_p  # the rigs differ, so do their deadbands
    with pytest.raises(ParameterError, match=r"plans\[1\] = 'not a rig'"):
        run([prepare_learning(rigs[0]), "not a rig"])
