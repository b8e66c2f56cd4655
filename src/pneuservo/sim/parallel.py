"""Run tasks on worker processes that stay alive, or on a Dask cluster: the machinery behind the batch.

:func:`parallel_map` is ``[fn(item) for item in items]`` on a backend (``"local"``: this
process or a pool of worker processes; ``"dask"``: an existing Dask ``distributed``
cluster), in item order, with progress by weight. The local pool's processes live from
call to call (a tuning study runs a batch of plans, :func:`pneuservo.sim.execute.simulate`, hundreds of
times), each keeping its compiled kernels and whatever a task memoised; a new pool is
started when the worker count or start method changes, when the old one broke, or when a
function sent along was defined in ``__main__`` after the workers were forked.
:func:`stop_pool` stops it (registered at exit). On Linux, when this process runs no other
threads, workers are forked (they inherit the compiled kernels); otherwise spawned.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Sequence

from ..params import ParameterError, check_count

__all__ = ["parallel_map", "run_tasks", "check_parallel_args", "planned_workers", "stop_pool", "BACKENDS",
           "MAX_CHUNK"]

#: accepted values of ``backend``
BACKENDS = ("local", "dask")


def planned_workers(workers: Any, backend: str, n_items: int) -> int:
    """Workers to plan chunks for (before :func:`parallel_map` validates ``workers``; a
    Dask cluster's size is not known yet)."""
    valid = type(workers) is int and workers >= 1  # an unchecked count: the batch checks it (check_parallel_args)
    return _worker_count(workers if valid else None, n_items) if backend == "local" else 2



#: largest chunk the parallel backends send to one worker (keeps progress reports frequent)
MAX_CHUNK = 25


def _chunks(items: list, n_chunks: int) -> tuple[list[int], list[list]]:
    """Contiguous chunks of about ``len(items) / n_chunks`` items (at most :data:`MAX_CHUNK`)
    and their start indices."""
    size = min(MAX_CHUNK, max(1, math.ceil(len(items) / max(n_chunks, 1))))
    starts = list(range(0, len(items), size))
    return starts, [items[i:i + size] for i in starts]


def _worker_count(workers: int | None, n_items: int) -> int:
    return max(1, min(workers if workers is not None else (os.cpu_count() or 1), n_items))


def _mp_context():
    """``fork`` on Linux when this process runs no other threads (workers inherit the
    compiled kernels; works from scripts without a ``__main__`` guard), else ``spawn``."""
    import multiprocessing as mp
    import sys
    import threading

    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return mp.get_context("fork")
    return mp.get_context("spawn")



def _dask_client(client: Any, scheduler: str | None):
    try:
        import distributed
    except ImportError:
        raise ParameterError("backend 'dask' needs Dask distributed: pip install 'pneuservo[distributed]'") from None
    if client is not None:
        if not isinstance(client, distributed.Client):
            raise ParameterError(f"client must be a distributed.Client, got {type(client).__name__}")
        return client, False
    if not scheduler:
        raise ParameterError("backend 'dask': pass client=<distributed.Client> or scheduler=<address>")
    try:
        return distributed.Client(scheduler, timeout="10s"), True
    except (OSError, TimeoutError) as exc:
        raise ParameterError(f"backend 'dask': cannot reach the scheduler at {scheduler!r} ({exc})") from None



def parallel_map(fn: Callable, items: Sequence[Any], *, workers: int | None = None, backend: str = "local",
                 client: Any = None, scheduler: str | None = None, progress: Callable[[int, int], Any] | None = None,
                 chunks_per_worker: int = 4, weights: Sequence[int] | None = None,
                 **kwargs: Any) -> tuple[list, int]:
    """``[fn(item, **kwargs) for item in items]`` on the chosen backend, in item order.

    The machinery behind a batch of plans (:func:`pneuservo.sim.execute.simulate`: same backends and arguments, the same
    persistent local worker processes), for other per-item work such as one calibration
    run per sampled rig. ``fn`` must be a module-level function for the process and Dask
    backends. ``weights`` (one per item) are what ``progress(done, total)`` counts (default
    1 per item). Returns ``(results, number of workers used)``.
    """
    check_parallel_args(workers, backend, client, scheduler, chunks_per_worker)
    items = list(items)
    count = [1] * len(items) if weights is None else [int(w) for w in weights]
    if len(count) != len(items):
        raise ParameterError(f"parallel_map: {len(count)} weights for {len(items)} items")
    if not items:
        return [], 0
    n_workers = planned_workers(workers, backend, len(items))
    starts, chunks = _chunks(items, n_workers * chunks_per_worker)
    parts, used = run_tasks(_apply_chunk, [(fn, c) for c in chunks], workers=workers, backend=backend, client=client,
                            scheduler=scheduler, progress=progress,
                            weights=[sum(count[st:st + len(c)]) for st, c in zip(starts, chunks)], kwargs=kwargs,
                            sent=(fn,))
    return [r for part in parts for r in part], used


def _apply_chunk(task: tuple[Callable, list], **kwargs: Any) -> list:
    """Worker task of :func:`parallel_map`: ``fn`` over one chunk of its items."""
    fn, chunk = task
    return [fn(item, **kwargs) for item in chunk]


def check_parallel_args(workers: Any, backend: Any, client: Any, scheduler: Any, chunks_per_worker: Any) -> None:
    if backend not in BACKENDS:
        raise ParameterError(f"backend = {backend!r}; allowed: {', '.join(BACKENDS)}")
    if workers is not None:
        check_count("workers", workers, 1, math.inf)
    check_count("chunks_per_worker", chunks_per_worker, 1, math.inf)
    if backend == "local" and (client is not None or scheduler is not None):
        raise ParameterError("client / scheduler are for backend='dask'")


def run_tasks(fn: Callable, tasks: list, *, workers: int | None, backend: str, client: Any, scheduler: str | None,
               progress: Callable[[int, int], Any] | None, weights: Sequence[int], kwargs: dict,
               sent: tuple = ()) -> tuple[list, int]:
    """``[fn(task, **kwargs) for task in tasks]``, one task per worker call, in task order;
    ``progress(done, total)`` counts ``weights`` as tasks finish. ``sent``: functions the tasks
    carry (beyond ``fn`` and ``kwargs``), checked as those are against forked workers that
    predate them. Returns (results, workers used)."""
    total = sum(weights)
    results: list[Any] = [None] * len(tasks)
    done = 0

    def collect(i: int, part: Any) -> None:
        nonlocal done
        results[i] = part
        done += weights[i]
        if progress is not None:
            progress(done, total)

    if not tasks:
        return results, 0
    if backend == "dask":
        dask_client, owned = _dask_client(client, scheduler)
        try:
            from distributed import as_completed

            used = max(1, len(dask_client.scheduler_info().get("workers", {})))
            futures = dask_client.map(_call, [fn] * len(tasks), tasks, [kwargs] * len(tasks), pure=False)
            where = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                collect(where[fut.key], fut.result())
        finally:
            if owned:
                dask_client.close()
        return results, used
    used = _worker_count(workers, len(tasks))
    if used == 1:
        for i, task in enumerate(tasks):
            collect(i, fn(task, **kwargs))
        return results, 1
    from concurrent.futures import FIRST_COMPLETED, wait

    # the pool has as many processes as asked for, whatever this call's task count (a
    # call with fewer tasks uses fewer of them, and does not restart the pool)
    pool = _local_pool(_worker_count(workers, 1 << 30), (fn, *kwargs.values(), *sent))
    pending = {pool.submit(_call, fn, task, kwargs): i for i, task in enumerate(tasks)}
    try:
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                collect(pending.pop(fut), fut.result())
    except BaseException:
        for fut in pending:
            fut.cancel()
        if _broken(pool):
            stop_pool()
        raise
    return results, used


def _call(fn: Callable, task: Any, kwargs: dict) -> Any:
    """Worker entry point (a process of the local pool or a Dask worker)."""
    return fn(task, **kwargs)


#: the local backend's worker processes, kept for the next batch: the pool, its size, its start method
#: and the names of ``__main__`` when its workers were forked
_POOL: dict[str, Any] = {}


def _local_pool(workers: int, sent: tuple) -> Any:
    """The persistent pool of ``workers`` processes, started on first use and reused by later
    batches (each worker keeps its compiled kernels, its memoised run tables and its block
    memory). A new one is started when the worker count or start method changes, when the
    old one broke, or when a function sent along (``sent``) is defined in ``__main__`` after
    the workers were forked (they could not find it)."""
    from concurrent.futures import ProcessPoolExecutor

    pool = _POOL.get("pool")
    if pool is not None and (_POOL["workers"] != workers or _broken(pool)
                             or (_POOL["method"] == "fork" and not _forked_with(_POOL["main"], sent))):
        stop_pool()
        pool = None
    if pool is None:
        import __main__

        ctx = _mp_context()  # after the old pool's threads have ended
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        # the __main__ functions the workers inherit (not every object of __main__: that would
        # keep the caller's deleted arrays alive while the pool lives)
        main = {name: obj for name, obj in vars(__main__).items() if callable(obj)}
        _POOL.update(pool=pool, workers=workers, method=ctx.get_start_method(), main=main)
        _register_exit()
    return pool


def _forked_with(main_at_fork: dict, sent: tuple) -> bool:
    """Whether every ``__main__`` function among ``sent`` existed, as is, when the workers were forked."""
    for obj in sent:
        if callable(obj) and getattr(obj, "__module__", None) == "__main__":
            if main_at_fork.get(getattr(obj, "__qualname__", "")) is not obj:
                return False
    return True


def _broken(pool: Any) -> bool:
    return bool(getattr(pool, "_broken", False))


_EXIT_REGISTERED: list[bool] = []


def _register_exit() -> None:
    if not _EXIT_REGISTERED:
        import atexit

        atexit.register(stop_pool)
        _EXIT_REGISTERED.append(True)


def stop_pool() -> None:
    """Stop the local backend's worker processes (the next parallel call starts new ones)."""
    pool = _POOL.pop("pool", None)
    _POOL.clear()
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)
