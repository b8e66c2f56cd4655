"""Batch machinery: persistent worker processes, guided chunks, results built on demand."""

import math
import os
import pickle

import numpy as np
import pytest

from pneuservo.plant.block import LANES
from pneuservo.runs import run
from pneuservo.sim import batch, parallel
from pneuservo.sim.batch import parallel_map, shutdown_workers
from pneuservo.sim.instance import instantiate
from pneuservo.sim.plan import prepare
from pneuservo.sim.result import LazySignals, SimResult
from pneuservo.sim.scenario import Calibration, ControllerKind, builtin_scenario

BASE = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=0.6, metrics_start=0.2)


def _pid(_item):
    return os.getpid()


def test_workers_stay_alive_across_batches_until_shut_down():
    shutdown_workers()
    first, used = parallel_map(_pid, range(6), workers=2)
    again, _ = parallel_map(_pid, range(6), workers=2)
    assert used == 2 and os.getpid() not in first
    # no process beyond the pool's two served either batch (on a loaded machine one of them may have taken
    # every chunk of the first batch before the other started, so the first batch alone need not show both)
    served = set(first) | set(again)
    assert len(served) <= 2
    shutdown_workers()
    fresh, _ = parallel_map(_pid, range(6), workers=2)
    assert not set(fresh) & served  # new processes after a shutdown
    shutdown_workers()


def test_a_main_function_newer_than_the_workers_gets_new_workers():
    def made_later():  # stands in for a function a script defines after its first batch
        return None

    made_later.__module__, made_later.__qualname__ = "__main__", "made_later"
    assert not parallel._forked_with({}, (made_later,))
    assert parallel._forked_with({"made_later": made_later}, (made_later,))
    assert parallel._forked_with({}, (_pid, 3, "x"))  # importable functions and plain values need nothing


def _items(n_apc, n_pid):
    return [(i, "apc") for i in range(n_apc)] + [(n_apc + i, "pid") for i in range(n_pid)]


@pytest.mark.parametrize("n_apc, n_pid, workers", [(100, 0, 2), (37, 11, 2), (5, 0, 2), (64, 64, 3), (200, 1, 1)])
def test_guided_chunks_are_whole_blocks_shrinking_to_one(n_apc, n_pid, workers):
    items = _items(n_apc, n_pid)
    chunks = batch._block_chunks(items, key=lambda it: it[1], workers=workers)
    assert sorted(it for c in chunks for it in c) == sorted(items)  # every item once
    for c in chunks:
        assert len({it[1] for it in c}) == 1  # one key per chunk: they share blocks
        assert len(c) <= batch.MAX_CHUNK
    for key in ("apc", "pid"):
        mine = [c for c in chunks if c[0][1] == key]
        flat = [it for c in mine for it in c]
        assert flat == [it for it in items if it[1] == key]  # in item order
        assert all(len(c) % LANES == 0 for c in mine[:-1])  # whole blocks but the key's last
        sizes = [len(c) for c in mine]
        assert sizes == sorted(sizes, reverse=True) or len(sizes) < 2  # largest first
        if len(flat) > 4 * LANES * workers:
            assert sizes[-1] <= LANES  # the tail is one block: no worker waits on a big chunk


def test_kept_traces_are_built_on_demand_and_equal_the_single_run():
    plans = [prepare(BASE.replace(seed=s, controller=c), description={"seed": s})
             for s in (1, 2) for c in (ControllerKind.APC, ControllerKind.SMC)]
    res = run(plans, workers=1, keep_traces=True)
    assert len(res.traces) == 4 and all(isinstance(x, batch._Trace) for x in res.traces._traces)
    kept = res.traces[2]
    assert res.traces[2] is kept  # built once
    single = run(plans[2])
    assert kept.names == single.names and kept.units == single.units
    for name in single.names:
        assert np.array_equal(kept[name], single[name], equal_nan=True), name
    assert kept.metadata["scenario"] == single.metadata["scenario"]
    back = pickle.loads(pickle.dumps(res.traces[0]))  # a kept trace pickles as a plain result
    assert type(back.signals) is dict and np.array_equal(back["x"], res.traces[0]["x"])
    assert len(res.traces[1:3]) == 2


def test_lazy_signals_compute_once_and_behave_as_a_mapping():
    calls = []

    def make(name, value):
        def f():
            calls.append(name)
            return np.full(3, value)
        return f

    sig = LazySignals(3, {"a": make("a", 1.0)})
    sig.add("b", lambda: sig["a"] * 2)
    res = SimResult.lazy(np.arange(3.0), sig, {"a": "m", "b": "m"}, lambda: {"built": len(calls)})
    assert "b" in res and calls == []  # membership computes nothing
    assert np.array_equal(res["b"], [2.0, 2.0, 2.0]) and calls == ["a"]
    res["a"]
    assert calls == ["a"]  # computed once
    assert res.metadata == {"built": 1}
    res.metadata["x"] = 1  # a plain dict once built
    assert res.metadata["x"] == 1
    sig["c"] = np.zeros(3)
    del sig["a"]
    assert list(sig) == ["b", "c"] and len(sig) == 2
    with pytest.raises(KeyError):
        sig["nope"]
    with pytest.raises(KeyError):
        sig.add("b", lambda: np.zeros(3))
    assert pickle.loads(pickle.dumps(sig)).keys() == {"b", "c"}
    with pytest.raises(ValueError, match="samples"):
        SimResult.lazy(np.arange(4.0), LazySignals(3, {}), {}, dict)


def test_batch_rows_do_not_depend_on_the_chunking():
    plans = [prepare(BASE.replace(seed=s), description={"seed": s}) for s in range(LANES + 3)]
    a = run(plans, workers=1).rows  # one chunk, in this process
    b = run(plans, workers=2).rows  # guided chunks on two workers
    c = run(plans, workers=3).rows  # smaller chunks on three
    for x, y, z in zip(a, b, c):
        for k in x:
            same = x[k] == y[k] == z[k] or (isinstance(x[k], float) and math.isnan(x[k]) and math.isnan(y[k])
                                             and math.isnan(z[k]))
            assert same, k
    shutdown_workers()


_SCRIPT = """
from pneuservo.sim.parallel import parallel_map, _mp_context
def tag(x):
    return ("old", x)
first, _ = parallel_map(tag, [1, 2, 3, 4], workers=2)
def tag(x):  # redefined in the script after the workers were forked
    return ("new", x)
second, _ = parallel_map(tag, [1, 2, 3, 4], workers=2)
def later(x):  # defined after the fork
    return ("later", x)
third, _ = parallel_map(later, [1, 2, 3, 4], workers=2)
print(_mp_context().get_start_method(), [r[0] for r in first + second + third])
"""


def test_a_script_function_redefined_or_defined_after_the_workers_forked_runs_as_it_is_now():
    """parallel_map's function travels inside its tasks: forked workers that predate its
    current definition are replaced, not left to run the old one (or fail to find it)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    method, tags = out.stdout.split(" ", 1)
    assert tags.strip() == str(["old"] * 4 + ["new"] * 4 + ["later"] * 4), (method, tags)


def test_a_call_with_fewer_tasks_than_workers_keeps_the_pool():
    shutdown_workers()
    try:
        big, _ = parallel_map(_pid, range(8), workers=2)
        small, used = parallel_map(_pid, range(1), workers=2, chunks_per_worker=1)
        assert used == 1 or set(small) <= set(big)  # one task: in process, or on a worker of the same pool
        again, _ = parallel_map(_pid, range(8), workers=2)
        assert set(again) <= set(big)  # not restarted by the small call
    finally:
        shutdown_workers()


def test_a_kept_trace_owns_its_times_and_parameters_of_a_prepared_run_are_its_own():
    res = run([prepare(BASE.replace(seed=5))], workers=1, keep_traces=True)
    t_before = instantiate(prepare(BASE.replace(seed=6))).t.copy()
    res.traces[0].t += 5.0  # the user's copy: the memoised times of the scenario are not touched
    assert np.array_equal(instantiate(prepare(BASE.replace(seed=6))).t, t_before)
    a, b = instantiate(prepare(BASE.replace(seed=7))), instantiate(prepare(BASE.replace(seed=8)))
    a.controller.params[0] += 1.0
    assert a.controller.obj.params is a.controller.params and b.controller.params[0] != a.controller.params[0]


def test_the_template_memo_counts_the_tables_it_keeps_alive(monkeypatch):
    from pneuservo.sim.caches import CACHES

    monkeypatch.setattr(CACHES.templates, "max_bytes", 200e3)
    CACHES.templates.clear()
    try:
        for kpa in range(540, 700, 4):  # 40 rigs that differ only in supply: each its own disturbance table
            instantiate(prepare(BASE.replace(rig={"supply": {"pressure": kpa * 1e3}})))
        held = {id(a): a.nbytes for tpl, _ in CACHES.templates._items.values()
                for a in (tpl.t, tpl.arrays.ref, tpl.arrays.dist)}
        assert len(CACHES.templates) >= 1
        assert sum(held.values()) <= CACHES.templates.max_bytes  # what the kept templates keep alive
    finally:
        CACHES.templates.clear()
