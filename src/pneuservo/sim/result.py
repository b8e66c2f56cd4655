"""Simulation results: every signal of a run with names and units, save/load, plots.

A :class:`SimResult` holds the sample times and a table of named signals (references,
measured and true states, commands, adapted parameters, force errors), each with a
unit, plus metadata (the scenario and the parameters it ran with). It saves to Parquet
(readable by pandas and polars) with the metadata as JSON in the file's schema
metadata, and exports CSV.
"""

from __future__ import annotations

import json
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from ..files import atomic_path, write_text

__all__ = ["SimResult", "LazySignals"]

_META_KEY = b"pneuservo"
_SCHEMA_VERSION = 1


class LazySignals(MutableMapping):
    """Named signals computed when first read: what a result built from a record table holds.

    A batch measures each run from a few of its ~40 signals (and most derived signals are
    one array operation on recorded columns); building all of them for every run cost more
    than the metrics. ``makers`` maps each name, in recording order, to a function of no
    arguments returning that signal (float64, ``n`` samples); a value is computed once and
    kept. Assigning a name stores the value as is. Pickled (and :meth:`dict`) as a plain
    dict of every signal.
    """

    def __init__(self, n: int, makers: dict[str, Callable[[], np.ndarray]]) -> None:
        self.n = int(n)
        self._order = list(makers)
        self._makers = dict(makers)
        self._values: dict[str, np.ndarray] = {}

    def add(self, name: str, make: Callable[[], np.ndarray]) -> None:
        """Append a signal computed by ``make()`` when first read (it may read other signals)."""
        if name in self:
            raise KeyError(f"signal {name!r} exists")
        self._order.append(name)
        self._makers[name] = make

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._values[name]
        except KeyError:
            pass
        value = self._values[name] = self._makers[name]()  # KeyError: no such signal
        del self._makers[name]  # only once made: a maker that raised can be read again
        return value

    def __setitem__(self, name: str, value: np.ndarray) -> None:
        if name not in self._values and name not in self._makers:
            self._order.append(name)
        self._makers.pop(name, None)
        self._values[name] = value

    def __delitem__(self, name: str) -> None:
        if name not in self._values and name not in self._makers:
            raise KeyError(name)
        self._values.pop(name, None)
        self._makers.pop(name, None)
        self._order.remove(name)

    def __contains__(self, name: object) -> bool:
        return name in self._values or name in self._makers

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._order))

    def __len__(self) -> int:
        return len(self._order)

    def dict(self) -> dict[str, np.ndarray]:
        """Every signal, computed, as a plain dict in recording order."""
        return {name: self[name] for name in self._order}

    def __reduce__(self):
        return dict, (self.dict(),)

    def __repr__(self) -> str:
        return f"LazySignals({', '.join(self._order)})"


class SimResult:
    """Time series of one closed-loop (or open-loop) run.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times, s.
    signals : mapping of str to ndarray
        Signal name → values, shape (N,) (a dict, or the :class:`LazySignals` of a run).
    units : dict[str, str]
        Signal name → unit.
    metadata : dict
        JSON-serialisable description of the run (scenario, rig, controller settings,
        seed, version).
    """

    def __init__(self, t: np.ndarray, signals: MutableMapping, units: dict[str, str],
                 metadata: dict[str, Any] | None = None) -> None:
        self.t = t
        self.signals = signals
        self.units = units
        self._metadata: dict[str, Any] | None = {} if metadata is None else metadata
        self._metadata_factory: Callable[[], dict[str, Any]] | None = None
        n = len(self.t)
        if isinstance(signals, LazySignals):  # every maker returns n samples (result_from_record)
            if signals.n != n:
                raise ValueError(f"signals have {signals.n} samples, time has {n}")
            names: Iterable[str] = signals
        else:
            for name, values in signals.items():
                if len(values) != n:
                    raise ValueError(f"signal {name!r} has {len(values)} samples, time has {n}")
            names = signals
        for name in names:
            if name not in self.units:
                raise ValueError(f"signal {name!r} has no unit")

    @classmethod
    def lazy(cls, t: np.ndarray, signals: LazySignals, units: dict[str, str],
             metadata: Callable[[], dict[str, Any]]) -> "SimResult":
        """A result whose signals and metadata are built when first read (``metadata()`` once).

        ``t`` must be finite and strictly increasing (a run's ``k · period``): :attr:`valid_times`
        says so, and the metrics do not check it again.
        """
        out = cls(t, signals, units)
        out._metadata = None
        out._metadata_factory = metadata
        out.valid_times = t
        return out

    #: the time array this result was built with when it is known to be finite and strictly
    #: increasing (metrics skip the check while ``t`` is this array)
    valid_times: np.ndarray | None = None

    #: what the run ended with (:class:`pneuservo.sim.execute.FinalState`: the deadband the paper's controller holds,
    #: its adapted state), for a result of :func:`pneuservo.sim.execute.simulate`; None otherwise
    final: Any = None

    @property
    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable description of the run (scenario, rig, controller settings, seed, version)."""
        if self._metadata is None:
            self._metadata = self._metadata_factory()  # type: ignore[misc]
            self._metadata_factory = None
        return self._metadata

    @metadata.setter
    def metadata(self, value: dict[str, Any]) -> None:
        self._metadata = value
        self._metadata_factory = None

    def __getstate__(self) -> dict[str, Any]:
        signals = self.signals.dict() if isinstance(self.signals, LazySignals) else self.signals
        return {"t": self.t, "signals": signals, "units": self.units, "metadata": self.metadata}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.t, self.signals, self.units = state["t"], state["signals"], state["units"]
        self._metadata, self._metadata_factory = state["metadata"], None
        self.valid_times = None

    def __repr__(self) -> str:
        return f"SimResult({len(self.t)} samples; {', '.join(self.signals)})"

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; available: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    @property
    def names(self) -> list[str]:
        """Signal names in recording order."""
        return list(self.signals)

    def window(self, start: float, stop: float | None = None) -> "SimResult":
        """The part of the run with ``start <= t < stop`` (s)."""
        stop = np.inf if stop is None else stop
        sel = (self.t >= start) & (self.t < stop)
        return SimResult(self.t[sel], {k: v[sel] for k, v in self.signals.items()}, dict(self.units), dict(self.metadata))

    def to_dataframe(self):
        """A pandas DataFrame with a ``t`` column and one column per signal (pandas needed)."""
        import pandas as pd

        df = pd.DataFrame({"t": self.t, **self.signals})
        df.attrs["units"] = {"t": "s", **self.units}
        df.attrs["metadata"] = self.metadata
        return df

    # ---- files ---------------------------------------------------------------
    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write a Parquet file; units and metadata are kept in its schema metadata."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = {"t": self.t, **self.signals}
        table = pa.table({k: np.asarray(v, dtype=np.float64) for k, v in cols.items()})
        meta = {
            "schema_version": _SCHEMA_VERSION,
            "units": {"t": "s", **self.units},
            "metadata": self.metadata,
        }
        table = table.replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
        path = Path(path)
        with atomic_path(path, overwrite) as tmp:
            pq.write_table(table, tmp)
        return path

    def to_csv(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write a CSV with a header row ``name [unit]``."""
        names = ["t", *self.signals]
        units = {"t": "s", **self.units}
        header = ",".join(f"{n} [{units[n]}]" for n in names)
        data = np.column_stack([self.t, *self.signals.values()]) if self.signals else self.t[:, None]
        lines = [header]
        lines.extend(",".join(f"{v:.9g}" for v in row) for row in data)
        return write_text(path, "\n".join(lines) + "\n", overwrite)

    # ---- plots ---------------------------------------------------------------
    def plot(self, groups: Iterable[Iterable[str]] | None = None, title: str | None = None):
        """Stacked plots of signal groups sharing a time axis.

        Parameters
        ----------
        groups : iterable of iterable of str, optional
            One panel per group; default: a layout chosen from the available signals
            (position or forces, valve commands, chamber forces, adapted parameters).

        Returns
        -------
        (fig, axes)
        """
        from matplotlib.figure import Figure

        if groups is None:
            groups = default_groups(self)
        groups = [list(g) for g in groups if any(n in self.signals for n in g)]
        # a bare Figure: no pyplot, no backend switch, nothing registered globally
        fig = Figure(figsize=(8, 2.2 * len(groups) + 0.6), layout="constrained")
        axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
        for ax, group in zip(axes, groups):
            units = sorted({self.units[n] for n in group if n in self.signals})
            for name in group:
                if name in self.signals:
                    y = self.signals[name]
                    scale, unit = _display_scale(self.units[name])
                    ax.plot(self.t, y * scale, label=name, lw=1.0)
            ax.set_ylabel(", ".join(_display_scale(u)[1] for u in units))
            ax.legend(loc="upper right", fontsize=7, ncol=min(4, len(group)))
            ax.grid(True, alpha=0.3)
        axes[-1].set_xlabel("time [s]")
        if title or self.metadata.get("title"):
            fig.suptitle(title or self.metadata.get("title"), fontsize=10)
        return fig, axes


def _display_scale(unit: str) -> tuple[float, str]:
    """Plot positions in mm and pressures in kPa; everything else in SI."""
    if unit == "m":
        return 1e3, "mm"
    if unit == "Pa":
        return 1e-3, "kPa"
    return 1.0, unit


def default_groups(result: SimResult) -> list[list[str]]:
    """The paper's figure layout: tracking, valve commands, chamber forces, adaptation."""
    groups: list[list[str]] = []
    if "x_d" in result and np.any(np.isfinite(result["x_d"])) and result.metadata.get("mode", "position") == "position":
        groups.append(["x_d", "x"])
    groups.append(["u1", "u2"])
    groups.append(["f1_d", "f1", "f2_d", "f2"])
    adapt = [n for n in ("d_n1", "d_p1", "b0_1", "d_n2", "d_p2", "b0_2") if n in result]
    if adapt:
        groups.append(adapt)
    return groups

