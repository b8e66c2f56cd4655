"""Run many closed-loop plans in parallel and collect one row of metrics per run (the batch behind
:func:`pneuservo.sim.execute.simulate` of a sequence of plans, and so of :func:`pneuservo.run`).

(The worker processes and the Dask backend the chunk tasks below run on are
:mod:`pneuservo.sim.parallel`.)

Each plan becomes a *variant* here: its scenario (which carries its seed, rig overrides,
controller and reference), base rig, deadband calibration (a plan's learning runs first, in
blocks too: :func:`_learn_runs`) and flat ``description`` (``{"seed": 3, "supply_kPa": 580}``),
the first columns of its row. The runs are prepared from the memoised templates (the tables
of one scenario built once and shared, each run's noise drawn straight into its block's
memory); runs that share controller, duration and step sizes go together in vectorised blocks
(:mod:`pneuservo.sim.block`: 8 runs per block, the plant and the anti-alias filters of all 8
in SIMD lanes; each lane computes exactly what the single run computes, so a batch row equals
the metrics of the same run done alone, bit for bit), the others one by one; the result is a
:class:`BatchResult`: ``rows`` (one dict per plan, in plan order), ``to_pandas()``, and with
``keep_traces=True`` the record tables, each run's :class:`~pneuservo.sim.result.SimResult`
built when first read. Each run is measured as its block finishes (from a result whose signals
are computed as the metrics read them) and its memory is reused for the next block unless
``keep_traces=True``, so memory stays bounded by the runs in flight, not by the batch size.

Backends
--------
``"local"`` (default, nothing extra to install)
    ``workers=1`` runs in this process; ``workers > 1`` uses worker processes (one
    block loop per core) that stay alive from batch to batch — a tuning loop runs
    hundreds of batches — with their compiled kernels, memoised tables
    and block memory; :func:`shutdown_workers` stops them (at exit at the latest). The
    chunks shrink towards one block at the end of a batch (guided scheduling), so no
    worker idles while another finishes a large chunk. On Linux, when this process runs
    no other threads, workers are forked (they inherit the compiled kernels); otherwise
    they are spawned (then a script needs the usual ``if __name__ == "__main__":``
    guard) and load the kernels from Numba's on-disk cache.
``"dask"``
    Dispatches chunks of variants to an existing Dask ``distributed`` cluster: pass a
    ``distributed.Client`` as ``client`` or a scheduler address as ``scheduler``
    (``pip install pneuservo[distributed]``). Each worker needs pneuservo installed.

Reproducibility: a run's only randomness is its scenario's ``seed`` (sensor noise), so
the same variants give the same table on any backend, worker count or scheduling
order (rows are returned in variant order).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Callable

from ..params import ParameterError, check_flag
from .caches import CACHES
from .parallel import BACKENDS, MAX_CHUNK, check_parallel_args, parallel_map, planned_workers, run_tasks, stop_pool

__all__ = ["BatchResult", "BatchError", "LazyTraces", "parallel_map", "default_metrics", "shutdown_workers",
           "check_batch_args", "BACKENDS"]



class BatchError(RuntimeError):
    """A variant failed while running (the message names the variant)."""


@dataclass(frozen=True)
class _Variant:
    """One run of a batch.

    Attributes
    ----------
    scenario : Scenario
        The run (seed, rig overrides, controller, reference, duration).
    rig_base : RigParams, optional
        Rig to start from instead of the default rig (the scenario's overrides apply on
        top), as a plan's ``rig_base``.
    calibration : DeadbandCalibration, optional
        Deadband for the paper's controller (ignored by the baselines). Without one, a
        scenario with ``calibration = "learn"`` runs its own learning run first.
    description : dict
        Flat ``name → value`` columns identifying the variant in the table (numbers,
        strings, booleans).
    """

    scenario: Any
    rig_base: Any = None
    calibration: Any = None
    description: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        from .scenario import Scenario

        if not isinstance(self.scenario, Scenario):
            raise ParameterError(f"RunPlan.scenario: expected a Scenario, got {type(self.scenario).__name__}")
        if self.rig_base is not None:
            from ..plant.rig_params import RigParams

            if not isinstance(self.rig_base, RigParams):
                raise ParameterError(f"RunPlan.rig_base: expected RigParams or None, got {type(self.rig_base).__name__}")
        if not isinstance(self.description, dict):
            raise ParameterError(f"RunPlan.description: expected a dict, got {type(self.description).__name__}")
        for key, value in self.description.items():
            if not isinstance(key, str):
                raise ParameterError(f"RunPlan.description: keys must be strings, got {key!r}")
            if not (value is None or isinstance(value, (bool, int, float, str))):
                raise ParameterError(
                    f"RunPlan.description[{key!r}] = {value!r}: must be a number, string, boolean or None")


class _Trace:
    """What a kept run's :class:`~pneuservo.sim.result.SimResult` is built from (its record
    table and the parts of its setup that name and derive the signals), and builds it."""

    __slots__ = ("scenario", "rig", "t", "ref", "record", "description", "rec")

    def __init__(self, setup: Any, rec: Any) -> None:
        self.scenario, self.rig, self.t, self.ref = setup.scenario, setup.rig, setup.t, setup.arrays.ref
        self.record, self.description, self.rec = setup.controller.record, setup.controller.description, rec

    def __getstate__(self) -> tuple:
        return tuple(getattr(self, name) for name in self.__slots__)

    def __setstate__(self, state: tuple) -> None:
        for name, value in zip(self.__slots__, state):
            setattr(self, name, value)

    def result(self) -> Any:
        from .record import result_from_parts

        return result_from_parts(self.scenario, self.rig, self.t, self.ref, self.record, self.description, self.rec)


class LazyTraces(Sequence):
    """The kept runs of a batch, each a :class:`~pneuservo.sim.result.SimResult` built when first read."""

    def __init__(self, traces: list[Any]) -> None:
        self._traces = traces

    def __len__(self) -> int:
        return len(self._traces)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        item = self._traces[i]
        if isinstance(item, _Trace):
            item = self._traces[i] = item.result()
        return item


@dataclass
class BatchResult:
    """What a batch of plans measured (:func:`pneuservo.run` of a sequence).

    Attributes
    ----------
    rows : list of dict
        One row per variant, in variant order: ``variant`` (index), the variant's
        description, then the metrics.
    traces : sequence of SimResult, or None
        The runs themselves, only with ``keep_traces=True``: the record tables are kept and
        each run's :class:`~pneuservo.sim.result.SimResult` is built when first read.
    wall_time : float
        Seconds from start to the last row, s.
    simulated_time : float
        Sum of the variants' scenario durations, s (learning runs not counted).
    backend : str
    workers : int
    finals : list of FinalState, or None
        A batch of learning plans (:func:`pneuservo.sim.execute.simulate`): what each run ended with
        (``.calibration``), in plan order.
    """

    rows: list[dict[str, Any]]
    traces: LazyTraces | None
    wall_time: float
    simulated_time: float
    backend: str
    workers: int
    finals: list[Any] | None = None

    def to_pandas(self):
        """The rows as a pandas DataFrame (pandas is not a dependency of pneuservo: install it to use this)."""
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - pandas is a test dependency
            raise ImportError("BatchResult.to_pandas needs pandas (pip install pandas); the rows are in .rows") from None
        return pd.DataFrame(self.rows)

    @property
    def throughput(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.simulated_time / self.wall_time if self.wall_time > 0 else math.inf

    def __len__(self) -> int:
        return len(self.rows)


def default_metrics(result: Any, scenario: Any) -> dict[str, Any]:
    """The figures :func:`pneuservo.sim.metrics.scenario_metrics` computes."""
    from .metrics import scenario_metrics

    return scenario_metrics(result, scenario)


def _named(index: int, variant: _Variant, exc: Exception) -> Exception:
    """The exception to raise for a failed variant, naming it."""
    what = variant.description or variant.scenario.name
    if isinstance(exc, ParameterError):  # the variant is badly specified: still the user's error
        return ParameterError(f"variant {index} {what!r}: {exc}")
    return BatchError(f"variant {index} {what!r} failed: {type(exc).__name__}: {exc}")


def _row(index: int, variant: _Variant, measured: dict) -> dict:
    row: dict[str, Any] = {"variant": index}
    row.update(variant.description)
    for key, value in measured.items():
        if key in row:
            key = f"metric_{key}"
        row[key] = value
    return row


#: block memory a caller's process keeps after an in-process batch (a worker keeps all of it)
_KEEP_IN_CALLER = 64e6


def _worker_workspace() -> Any:
    """This process's block memory (``CACHES.workspace``, ≈ 30 MB for 8 × 10 s runs), kept from chunk to chunk and
    from batch to batch: a pool worker keeps it while it lives (:func:`shutdown_workers`), a
    Dask worker until its next batch; in the caller's process a batch keeps at most
    :data:`_KEEP_IN_CALLER` of it."""
    if CACHES.workspace is None:
        from .block import Workspace

        CACHES.workspace = Workspace()
    return CACHES.workspace


def _release_workspace(keep: float = 0.0) -> None:
    if CACHES.workspace is not None and CACHES.workspace.nbytes > keep:
        CACHES.workspace.clear()


def _chunk_task(chunk: list[tuple[int, _Variant]], keep_traces: bool, metrics: Callable,
                vectorise: bool) -> list[tuple[dict, Any]]:
    """Worker task: a chunk of variants, prepared (tables shared between runs of one
    scenario, noise drawn into the block's memory), run in vectorised blocks
    (:func:`~pneuservo.sim.block.run_setups`) and measured as each block finishes."""
    from .block import run_setups
    from .learning import resolve_calibration
    from .run import _prepare_batch_run, result_from_record

    ws = _worker_workspace()
    calibrations: list[Any] = []
    for index, v in chunk:
        try:
            calibrations.append(resolve_calibration(v.scenario, v.calibration))
        except Exception as exc:  # noqa: BLE001 - re-raised with the variant named
            raise _named(index, v, exc) from exc
    setups = []
    for (index, v), cal in zip(chunk, calibrations):
        try:
            setups.append(_prepare_batch_run(v.scenario, cal, v.rig_base))
        except Exception as exc:  # noqa: BLE001
            raise _named(index, v, exc) from exc
    out: list[Any] = [None] * len(chunk)

    def measure(pos: int, rec: Any, failed: int) -> None:  # as each run finishes: its memory is reused
        index, v = chunk[pos]
        if failed >= 0:  # the plant state became non-finite: a row that says so, no metrics, no trace
            t = failed * setups[pos].arrays.period
            out[pos] = (_row(index, v, {"finite": False, "diverged_at": t}), None)
            return
        try:
            if keep_traces:
                rec = rec.copy()  # the block's memory is reused by the next block
            measured = metrics(result_from_record(setups[pos], rec), v.scenario)
        except Exception as exc:  # noqa: BLE001
            raise _named(index, v, exc) from exc
        out[pos] = (_row(index, v, measured), _Trace(setups[pos], rec) if keep_traces else None)

    try:
        run_setups(setups, vectorise=vectorise, on_result=measure, workspace=ws)
    except (ParameterError, BatchError):
        raise  # a variant's own error, already named by measure()
    except Exception as exc:  # noqa: BLE001 - a kernel failed: name the chunk
        raise BatchError(f"variants {chunk[0][0]}–{chunk[-1][0]} failed while running: "
                         f"{type(exc).__name__}: {exc}") from exc
    return out


def _learn_chunk_task(chunk: list[Any], vectorise: bool) -> list[Any]:
    """Worker task: deadband-learning runs on a chunk of ``(blocked base rig, learning scenario)``, in vectorised
    blocks."""
    from .block import run_setups
    from .run import _prepare_batch_run, learned_calibration, raise_divergence

    setups = [_prepare_batch_run(scenario, None, base) for base, scenario in chunk]
    failures: dict[int, tuple[Any, int]] = {}

    def check(i: int, rec: Any, failed: int) -> None:
        if failed >= 0:
            failures[i] = (rec.copy(), failed)

    run_setups(setups, vectorise=vectorise, on_result=check, workspace=_worker_workspace())
    for i, (rec, failed) in failures.items():
        raise_divergence(setups[i], rec, failed)
    return [learned_calibration(s) for s in setups]


def _learn_runs(runs: Sequence[tuple[Any, Any]], *, workers: int | None = None, backend: str = "local",
                client: Any = None, scheduler: str | None = None,
                progress: Callable[[int, int], Any] | None = None, vectorise: bool = True) -> list[Any]:
    """Deadband-learning runs, each ``(blocked base rig, learning scenario)`` (a learning plan's ``rig_base`` and
    ``scenario``), in vectorised blocks; the calibrations they end with, in order."""
    runs = list(runs)
    if not runs:
        return []
    check_batch_args(workers, backend, client, scheduler, False, None, progress, vectorise, 1)
    chunks = _block_chunks(runs, lambda run: run[1].duration, planned_workers(workers, backend, len(runs)))
    try:
        parts, _ = run_tasks(_learn_chunk_task, chunks, workers=workers, backend=backend, client=client,
                              scheduler=scheduler, progress=progress, weights=[len(c) for c in chunks],
                              kwargs={"vectorise": vectorise})
    finally:
        _release_workspace(_KEEP_IN_CALLER)
    return [cal for part in parts for cal in part]


def _block_chunks(items: list, key: Callable[[Any], Any], workers: int,
                  cost: Callable[[Any], float] | None = None, chunks_per_worker: int = 4) -> list[list]:
    """Chunks for the workers, largest first and shrinking towards one block (guided
    scheduling: each worker takes the next chunk as it finishes one, and the last chunks
    are small, so no worker idles at the end while another finishes a large one).

    Items with equal ``key`` (those that can share a vectorised block) are kept together,
    in whole blocks of :data:`~pneuservo.plant.block.LANES` where the batch allows, in item
    order per key. A chunk takes about ``remaining cost / (workers · chunks_per_worker / 2)``
    (``cost`` per item, default 1), at most :data:`MAX_CHUNK` items (rounded down to whole
    blocks).
    """
    from ..plant.block import LANES

    cost = cost or (lambda item: 1.0)
    groups: dict[Any, list] = {}
    for item in items:
        groups.setdefault(key(item), []).append(item)
    blocks = [g[i:i + LANES] for g in groups.values() for i in range(0, len(g), LANES)]
    block_cost = [sum(cost(item) for item in b) for b in blocks]
    remaining = sum(block_cost)
    limit = max(1, MAX_CHUNK // LANES)
    chunks: list[list] = []
    b = 0
    while b < len(blocks):
        target = remaining / (max(1, workers) * max(1.0, chunks_per_worker / 2))
        chunk, chunk_cost, n_blocks = [], 0.0, 0
        first_key = key(blocks[b][0])
        while b < len(blocks) and n_blocks < limit and key(blocks[b][0]) == first_key and (
                n_blocks == 0 or chunk_cost + block_cost[b] <= target):
            chunk.extend(blocks[b])
            chunk_cost += block_cost[b]
            remaining -= block_cost[b]
            n_blocks += 1
            b += 1
        chunks.append(chunk)
    return chunks


def _variant_cost(item: tuple[int, _Variant]) -> float:
    """What a variant costs a worker, in simulated seconds (its deadband is given: learning plans run first)."""
    return item[1].scenario.duration


def _variant_block_key(item: tuple[int, _Variant]) -> tuple:
    sc = item[1].scenario
    return sc.controller.value, sc.duration


def check_batch_args(workers: int | None, backend: str, client: Any, scheduler: str | None, keep_traces: Any,
                     metrics: Any, progress: Any, vectorise: Any, chunks_per_worker: int = 4) -> None:
    """Check a batch's execution arguments (before anything runs: a batch's learning runs go first).

    Raises
    ------
    ParameterError
        Naming the argument and what it may be.
    """
    check_flag("keep_traces", keep_traces)
    check_flag("vectorise", vectorise)
    if metrics is not None and not callable(metrics):
        raise ParameterError(f"metrics = {metrics!r}: expected a function metrics(result, scenario) -> dict or None")
    if progress is not None and not callable(progress):
        raise ParameterError(f"progress = {progress!r}: expected a function progress(done, total) or None")
    check_parallel_args(workers, backend, client, scheduler, chunks_per_worker)


def _run_variants(
    variants: Sequence[_Variant],
    *,
    workers: int | None = None,
    backend: str = "local",
    client: Any = None,
    scheduler: str | None = None,
    keep_traces: bool = False,
    metrics: Callable[[Any, Any], dict[str, Any]] | None = None,
    progress: Callable[[int, int], Any] | None = None,
    chunks_per_worker: int = 4,
    vectorise: bool = True,
) -> BatchResult:
    """Run every variant and return one row of metrics per variant.

    Parameters
    ----------
    variants : sequence of _Variant
        The runs (:func:`pneuservo.sim.execute.simulate` makes them from plans and checks the other arguments first:
        :func:`check_batch_args`).
    workers : int, optional
        Local backend: number of processes (default: the number of CPUs, at most the
        number of variants); 1 runs in this process. Dask: ignored (the cluster decides).
    backend : {"local", "dask"}
    client : distributed.Client, optional
        Dask backend: the client to submit to.
    scheduler : str, optional
        Dask backend: scheduler address (``"tcp://host:8786"``) to connect to instead.
    keep_traces : bool
        Keep each run's :class:`~pneuservo.sim.result.SimResult` (memory grows with the
        batch: about 3 MB per 10 s run); by default only the metrics are kept.
    metrics : callable, optional
        ``metrics(result, scenario) -> dict``; default :func:`default_metrics`. Must be a
        module-level function for the process and Dask backends (it is pickled). Without
        ``keep_traces`` the result's arrays are reused for the next run once ``metrics``
        returns: return numbers, do not keep the result.
    progress : callable, optional
        ``progress(done, total)`` after each finished chunk of variants.
    chunks_per_worker : int
        Parallel backends split the variants into about ``workers × chunks_per_worker``
        chunks (fewer, larger chunks cost less overhead; more give smoother progress).
    vectorise : bool
        Run variants that share controller, duration and step sizes in vectorised
        blocks of :data:`~pneuservo.plant.block.LANES` (the default; the same numbers,
        bit for bit, about twice as fast per core). ``False`` runs each variant alone.

    Returns
    -------
    BatchResult
        ``.rows`` (a list of dicts), ``.to_pandas()``, ``.traces``, ``.throughput``.

    Raises
    ------
    ParameterError
        Bad input (no variants, a wrong type, an unknown backend, bad worker count,
        Dask not installed or unreachable).
    BatchError
        A run failed; the message names the variant.
    """
    items = list(variants)
    t0 = time.perf_counter()
    metrics = default_metrics if metrics is None else metrics
    check_batch_args(workers, backend, client, scheduler, keep_traces, metrics, progress, vectorise, chunks_per_worker)
    chunks = _block_chunks(list(enumerate(items)), _variant_block_key, planned_workers(workers, backend, len(items)),
                           _variant_cost, chunks_per_worker)
    try:
        parts, used = run_tasks(_chunk_task, chunks, workers=workers, backend=backend, client=client,
                                 scheduler=scheduler, progress=progress, weights=[len(c) for c in chunks],
                                 kwargs={"keep_traces": keep_traces, "metrics": metrics, "vectorise": vectorise})
    finally:
        _release_workspace(_KEEP_IN_CALLER)
    wall = time.perf_counter() - t0
    simulated = float(sum(v.scenario.duration for v in items))
    by_index = {row["variant"]: (row, trace) for part in parts for row, trace in part}
    out = [by_index[i] for i in range(len(items))]
    rows = [row for row, _ in out]
    traces = LazyTraces([trace for _, trace in out]) if keep_traces else None
    return BatchResult(rows, traces, wall, simulated, backend, used)


def shutdown_workers() -> None:
    """Stop the local backend's worker processes (the next parallel batch starts new ones) and
    release this process's block memory. Called at exit (the pool); call it to free the
    workers' memory sooner, or after changing module state a batch's workers should see.
    This is how the workers' caches go: ``CACHES.clear()`` (:mod:`pneuservo.sim.caches`)
    empties only the calling process's, and a live worker keeps its templates, tables and
    block memory."""
    stop_pool()
    _release_workspace()
