"""Everything a run memoises, in one object: :data:`CACHES`.

A batch runs one scenario over many seeds, and a tuning study re-runs the same scenarios in
every trial, so the frozen parts of a run are built once and reused: merged rigs and
controller parts, run templates with their time, reference and disturbance tables, the
checked scenarios, sensor noise of repeated seeds, result metadata, the fit of the
reference in the frequency metrics, and a batch's block memory. Every memo is bounded
(bytes or entries) and holds only values that are never handed out to be written (or hands
out copies), so a cached run computes the same numbers as a fresh one, bit for bit
(tests/sim/test_caches.py).

The caches are per process. :meth:`RunCaches.clear` empties this process's; the local
backend's pool workers keep theirs (their templates, tables and block memory) while they
live: :func:`pneuservo.sim.batch.shutdown_workers` ends them, and a Dask worker keeps its
own until it ends.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .memo import BoundedMemo

__all__ = ["RunCaches", "CACHES", "EntryMemo", "ExactMemo"]


class EntryMemo(BoundedMemo):
    """A least-recently-used memo of at most ``max_entries`` small values (a frozen rig, a
    JSON text: what ``functools.lru_cache(maxsize=...)`` would keep), counted as no bytes."""

    def __init__(self, max_entries: int) -> None:
        super().__init__(max_entries)

    def put(self, key: Any, value: Any, nbytes: int = 1) -> None:  # noqa: ARG002 - each entry counts one
        super().put(key, value, 1)

    @property
    def nbytes(self) -> int:
        return 0

    def cached(self, key: Any, compute: Callable[[], Any]) -> Any:
        """The value kept for ``key``, or ``compute()`` kept (an exception keeps nothing)."""
        value = self.get(key)
        if value is None:
            value = compute()
            self.put(key, value)
        return value


def _same_argument(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and a.dtype == b.dtype and bool(np.array_equal(a, b)))
    return type(a) is type(b) and a == b


class ExactMemo:
    """The last ``size`` results of a pure function of arrays, reused only for bit-equal
    arguments (a batch fits the same reference over the same window in every run)."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self._items: list[tuple[tuple, Any]] = []

    def get(self, args: tuple, compute: Any) -> Any:
        for i, (key, value) in enumerate(self._items):
            if all(_same_argument(a, b) for a, b in zip(key, args)):
                if i:
                    self._items.insert(0, self._items.pop(i))
                return value
        value = compute(*args)
        self._items.insert(0, (tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args), value))
        del self._items[self.size:]
        return value

    def __len__(self) -> int:
        return len(self._items)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays held (the kept arguments and results)."""
        def arrays(x: Any) -> int:
            if isinstance(x, np.ndarray):
                return x.nbytes
            return sum(arrays(y) for y in x) if isinstance(x, tuple) else 0

        return sum(arrays(key) + arrays(value) for key, value in self._items)

    def clear(self) -> None:
        self._items.clear()


class RunCaches:
    """The memos of a run (one instance: :data:`CACHES`).

    Attributes
    ----------
    rigs : EntryMemo
        (base rig, the scenario's rig changes as JSON) → merged ``RigParams`` (256 entries; sim/run.py).
    apc_parts : EntryMemo
        (the scenario's ``apc`` table as JSON, control period s, supply pressure Pa, adaptation
        flags) → ``(ApcGains, ApcSettings)`` (256 entries; sim/run.py).
    templates : BoundedMemo
        (scenario key, calibration JSON, base rig) → run template, each counted with the tables
        it keeps alive (64 MB, so that templates and tables together keep at most 128 MB; sim/run.py).
    tables : BoundedMemo
        Time (s), reference and disturbance tables by what they depend on (64 MB; sim/run.py).
    checked : BoundedMemo
        (scenario key, base rig) → the checked scenario's rig (4 MB at 4 kB each; sim/run.py).
    noise : BoundedMemo
        (seed, samples, sensor standard deviations) → sensor noise table, kept from a key's
        second draw on (32 MB; sim/noise.py).
    noise_seen : EntryMemo
        Noise keys drawn once (4096 entries; sim/noise.py).
    record_json : EntryMemo
        ``RigParams`` → its ``to_dict`` as JSON, a result's metadata (256 entries; sim/record.py).
    reference_fits : ExactMemo
        The basis and the reference's phasor fit of the last 4 windows (sim/signal_metrics.py).
    workspace : Workspace or None
        A batch's block memory (≈ 30 MB for 8 × 10 s runs), kept from chunk to chunk; in the
        caller's process a batch keeps at most 64 MB of it afterwards (sim/batch.py).
    """

    def __init__(self) -> None:
        self.rigs = EntryMemo(256)
        self.apc_parts = EntryMemo(256)
        self.templates = BoundedMemo(64e6)
        self.tables = BoundedMemo(64e6)
        self.checked = BoundedMemo(4e6)
        self.noise = BoundedMemo(32e6)
        self.noise_seen = EntryMemo(4096)
        self.record_json = EntryMemo(256)
        self.reference_fits = ExactMemo(4)
        self.workspace: Any = None

    def memos(self) -> dict[str, Any]:
        """The memos by attribute name (not the workspace)."""
        return {name: value for name, value in vars(self).items() if hasattr(value, "clear")
                and name != "workspace"}

    def clear(self) -> None:
        """Empty every cache of **this process** (the next run builds everything again, to the
        same numbers). Pool workers keep theirs: :func:`pneuservo.sim.batch.shutdown_workers`
        ends them."""
        for memo in self.memos().values():
            memo.clear()
        self.workspace = None

    @property
    def nbytes(self) -> int:
        """Bytes of array data held (as counted by the byte-bounded memos, which count a
        template with the tables it keeps alive, so shared tables count more than once), plus
        the reference fits and the block memory; the entry-bounded memos of small frozen
        values count nothing."""
        held = sum(memo.nbytes for memo in self.memos().values())
        return int(held + (self.workspace.nbytes if self.workspace is not None else 0))


#: this process's run caches
CACHES = RunCaches()
