"""Finished logs for replay: find them, read them, check they are pneuservo's, turn them into the charts' series.

Two kinds of file are read: a Parquet result (``pneuservo run``'s ``<stem>.parquet``, a
``pneuservo simulate`` result: :func:`pneuservo.sim.result.load_result`) and a runtime log
stream (``<stem>.arrows``, as much of it as is complete: :func:`pneuservo.rt.drain.read_log_stream`).
Anything else is refused with one line naming the file and what is wrong with it
(:class:`LogError`). Files a browser uploads are read from memory (an anonymous
``memfd``): nothing is written to disk.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .signals import layout_for, series_from_log_columns, series_from_result

__all__ = ["LogError", "LogData", "LOG_SUFFIXES", "MAX_POINTS", "load_log", "load_log_bytes", "list_logs",
           "resolve_in"]

#: the file kinds a replay reads
LOG_SUFFIXES = (".parquet", ".arrows")
#: samples sent to the page per log; a longer log is shown at every n-th sample (the page says so)
MAX_POINTS = 400_000
#: most files listed from the logs folder (newest first) and how deep it is searched
MAX_LISTED, MAX_DEPTH, MAX_FOLDERS = 300, 4, 2000


class LogError(ValueError):
    """A file that cannot be replayed: the message names it and says why."""


@dataclass
class LogData:
    """A log ready for the page: its series (SI), the layout, what it is."""

    name: str
    path: str
    kind: str
    series: dict[str, np.ndarray]
    info: dict[str, Any] = field(default_factory=dict)
    stride: int = 1

    @property
    def keys(self) -> list[str]:
        """Series keys in the order the data is sent (``t`` first)."""
        return ["t", *sorted(k for k in self.series if k != "t")]

    def describe(self) -> dict[str, Any]:
        """The JSON the page gets before the data: names, layout, length, stride."""
        n = len(self.series["t"])
        return {"name": self.name, "path": self.path, "kind": self.kind, "keys": self.keys, "n": n,
                "stride": self.stride, "info": self.info, "charts": layout_for(self.series, self.info.get("mode", "position"))}

    def payload(self) -> bytes:
        """The data: float64 little-endian, one block of ``n`` values per key, in :attr:`keys` order."""
        return b"".join(np.ascontiguousarray(self.series[k], dtype="<f8").tobytes() for k in self.keys)


def _mode_of(meta: dict[str, Any]) -> str:
    return meta.get("mode") or meta.get("scenario", {}).get("mode") or "position"


def _from_result(path: str, name: str) -> LogData:
    from ..sim.result import load_result

    try:
        result = load_result(path)
        meta = result.metadata
        rt = meta.get("rt", {})
        info = {"title": meta.get("title", name), "mode": _mode_of(meta), "controller": meta.get("controller", {}),
                "backend": (rt.get("backend") or {}).get("backend", "simulation") if rt else "simulation",
                "period": rt.get("period") or _period(result.t), "message": rt.get("message", ""),
                "samples": len(result.t), "source": "rt log" if rt else "simulated result"}
    except (ValueError, OSError, KeyError) as exc:
        raise LogError(f"{name}: not a pneuservo log ({_reason(exc, path)})") from None
    except (AttributeError, TypeError):  # metadata that is JSON but not the tables pneuservo writes
        raise LogError(f"{name}: not a pneuservo log (its metadata is damaged)") from None
    return LogData(name, path, "parquet", series_from_result(result), _plain(info))


def _from_stream(path: str, name: str) -> LogData:
    from ..rt.drain import read_log_stream

    try:
        names, units, meta, table, complete = read_log_stream(path)
    except (ValueError, OSError, KeyError) as exc:
        raise LogError(f"{name}: not a pneuservo log ({_reason(exc, path)})") from None
    except (AttributeError, TypeError):  # metadata that is JSON but not the tables pneuservo writes
        raise LogError(f"{name}: not a pneuservo log (its metadata is damaged)") from None
    if not isinstance(meta, dict):
        raise LogError(f"{name}: not a pneuservo log (its metadata is damaged)")
    if "k" not in names:
        raise LogError(f"{name}: a log stream without the sample index column 'k' (not a pneuservo runtime log)")
    columns = {n: table[:, j] for j, n in enumerate(names)}
    try:
        mode = _mode_of(meta)
        a1, a2, f_atm = _areas(meta)
        period = float(meta.get("period", 1e-3))
        backend = meta.get("backend", {})
        info = {"title": f"{meta.get('scenario', {}).get('name', name)} on {backend.get('backend', '?')}",
                "mode": mode, "period": period, "truth": bool(backend.get("truth", _has_truth(columns))),
                "a1": a1, "a2": a2, "f_atm": f_atm, "samples": int(table.shape[0]), "complete": complete,
                "backend": backend.get("backend", "?"), "source": "rt log stream",
                "message": "" if complete else "the stream ends early (the writer stopped): every whole batch is shown"}
    except (AttributeError, TypeError, ValueError):  # metadata fields of other types than pneuservo writes
        raise LogError(f"{name}: not a pneuservo log (its metadata is damaged)") from None
    return LogData(name, path, "arrows", series_from_log_columns(columns, info), _plain(info))


def _has_truth(columns: dict[str, np.ndarray]) -> bool:
    col = columns.get("true_x")
    return col is not None and len(col) > 0 and bool(np.isfinite(col).any())


def _areas(meta: dict[str, Any]) -> tuple[float, float, float]:
    """Piston areas (m²) and atmospheric force (N) of the run's rig, from the stream's metadata (NaN if unknown)."""
    try:
        from ..plant import load_rig
        from ..sim.run import build_rig
        from ..sim.scenario import scenario_from_dict

        io_rig = meta.get("io", {}).get("rig") or ""
        base = load_rig(io_rig) if io_rig else None
        rig = build_rig(scenario_from_dict(meta["scenario"]), base)
        c = rig.cylinder
        return c.area_base, c.area_rod, rig.supply.atmospheric_pressure * (c.area_base - c.area_rod)
    except Exception:  # a stream from another machine (its rig file not here): no forces, everything else shown
        return math.nan, math.nan, math.nan


def _period(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 1e-3


def _reason(exc: BaseException, path: str) -> str:
    """The reader's message without the file name it starts with (the caller names the file)."""
    text = str(exc)
    if text.startswith(path):
        text = text[len(path):].lstrip(": ")
    return " ".join(text.split())[:300]


def _plain(info: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in info.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def _thin(data: LogData) -> LogData:
    n = len(data.series["t"])
    if n > MAX_POINTS:
        stride = int(math.ceil(n / MAX_POINTS))
        data.series = {k: v[::stride] for k, v in data.series.items()}
        data.stride = stride
    return data


def _check_samples(data: LogData) -> LogData:
    if len(data.series["t"]) == 0:
        raise LogError(f"{data.name}: the log has no samples")
    return _thin(data)


def load_log(path: str | os.PathLike, name: str | None = None) -> LogData:
    """Read a log file (Parquet result or ``.arrows`` stream) for replay.

    Raises
    ------
    LogError
        Not a file, not of a kind a replay reads, or not a pneuservo log (one line, naming it).
    """
    p = Path(path)
    label = name or p.name
    if not p.is_file():
        raise LogError(f"{label}: no such file")
    head = _magic(p)
    if p.suffix == ".parquet" or head == b"PAR1":
        return _check_samples(_from_result(str(p), label))
    if p.suffix == ".arrows" or head == b"\xff\xff\xff\xff":
        return _check_samples(_from_stream(str(p), label))
    raise LogError(f"{label}: not a pneuservo log (expected a .parquet result or an .arrows log stream)")


def _magic(p: Path) -> bytes:
    try:
        with open(p, "rb") as fh:
            return fh.read(4)
    except OSError:
        return b""


def load_log_bytes(data: bytes, name: str) -> LogData:
    """Read an uploaded log from memory (an anonymous memfd: nothing is written to any folder)."""
    if not data:
        raise LogError(f"{name}: the file is empty")
    fd = os.memfd_create("pneuservo-view-upload", os.MFD_CLOEXEC)
    try:
        os.write(fd, data)
        suffix = Path(name).suffix.lower()
        path = f"/proc/self/fd/{fd}"
        if data[:4] == b"PAR1" or suffix == ".parquet":
            return _check_samples(_from_result(path, name))
        if data[:4] == b"\xff\xff\xff\xff" or suffix == ".arrows":
            return _check_samples(_from_stream(path, name))
        raise LogError(f"{name}: not a pneuservo log (expected a .parquet result or an .arrows log stream)")
    finally:
        os.close(fd)


def resolve_in(root: Path, relative: str) -> Path:
    """``root / relative`` if it stays inside ``root`` (symbolic links resolved), else a :class:`LogError`."""
    base = root.resolve()
    target = (base / relative).resolve()
    if target != base and base not in target.parents:
        raise LogError(f"{relative}: outside the logs folder {base}")
    if target.suffix not in LOG_SUFFIXES:
        raise LogError(f"{relative}: not a log file (a replay reads {', '.join(LOG_SUFFIXES)} files)")
    return target


def list_logs(root: Path) -> list[dict[str, Any]]:
    """The ``.parquet`` and ``.arrows`` files under ``root`` (newest first, at most :data:`MAX_LISTED`)."""
    base = root.resolve()
    found: list[tuple[float, Path]] = []
    for visited, (dirpath, dirnames, filenames) in enumerate(os.walk(base)):
        if visited >= MAX_FOLDERS:  # a logs folder that is a whole home directory must not stall the page
            break
        depth = len(Path(dirpath).relative_to(base).parts)
        dirnames[:] = [d for d in sorted(dirnames) if not d.startswith(".") and d not in ("node_modules", "__pycache__")
                       and depth < MAX_DEPTH]
        for f in filenames:
            if f.endswith(LOG_SUFFIXES):
                p = Path(dirpath) / f
                try:
                    found.append((p.stat().st_mtime, p))
                except OSError:
                    continue
    found.sort(key=lambda item: -item[0])
    return [{"path": str(p.relative_to(base)), "size": p.stat().st_size if p.exists() else 0, "mtime": m}
            for m, p in found[:MAX_LISTED]]
