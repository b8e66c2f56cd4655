"""Finished logs for replay: find them, read them, check they are pneuservo's, turn them into the charts' series.

Two kinds of file are read (:func:`pneuservo.sim.logs.open_log`, the one log reader): a Parquet
result (``pneuservo run``'s ``<stem>.parquet``, a ``pneuservo simulate`` result) and a runtime log
stream (``<stem>.arrows``, as much of it as is complete). Anything else is refused with one line
naming the file and what is wrong with it (:class:`LogError`). Files a browser uploads are read
from memory (an anonymous ``memfd``): nothing is written to disk.

Before a file is decoded its size once decoded is read from its own metadata
(:func:`~pneuservo.sim.logs.decoded_size`): a file that would decode to more than the view allows
(:class:`LogTooLarge`) is refused unread, so that a small compressed file cannot fill the rig
PC's memory beside a running loop.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.logs import LogError, LogTooLarge, decoded_size, log_kind, open_log
from .signals import layout_for, series_from_log_columns, series_from_result

__all__ = ["LogError", "LogTooLarge", "LogData", "LOG_SUFFIXES", "MAX_POINTS", "MAX_PATH_CHARS", "load_log",
           "load_log_bytes", "list_logs", "resolve_in", "check_relative_path", "decoded_size"]

#: the file kinds a replay reads
LOG_SUFFIXES = (".parquet", ".arrows")
#: samples sent to the page per log; a longer log is shown at every n-th sample (the page says so)
MAX_POINTS = 400_000
#: most files listed from the logs folder (newest first) and how deep it is searched
MAX_LISTED, MAX_DEPTH, MAX_FOLDERS = 300, 4, 2000


#: longest path a page may name, characters (a file name's part: 255 bytes, the system's own limit)
MAX_PATH_CHARS = 1024


#: what an upload's :attr:`LogData.path` says: it has no file (the server never serves a ``/proc`` path)
UPLOAD_PATH = "/proc/self/memfd:upload"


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
    def nbytes(self) -> int:
        """Bytes the series hold in memory."""
        return int(sum(np.asarray(v).nbytes for v in self.series.values()))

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


def _open(source, name: str, max_bytes: int | None):
    """:func:`~pneuservo.sim.logs.open_log`, its refusal as one line starting ``<name>: not a pneuservo log``."""
    try:
        return open_log(source, name=name, max_bytes=max_bytes)
    except LogTooLarge:
        raise
    except LogError as exc:
        if str(exc).startswith(f"{name}: not a pneuservo log"):
            raise LogError(" ".join(str(exc).split())) from None
        raise LogError(f"{name}: not a pneuservo log ({_reason(exc, name)})") from None


def _from_result(result, path: str, name: str) -> LogData:
    """A Parquet result's series and what the page says about it."""
    try:
        meta = result.metadata
        rt = meta.get("rt", {})
        info = {"title": meta.get("title", name), "mode": _mode_of(meta), "controller": meta.get("controller", {}),
                "backend": (rt.get("backend") or {}).get("backend", "simulation") if rt else "simulation",
                "period": rt.get("period") or _period(result.t), "message": rt.get("message", ""),
                "samples": len(result.t), "source": "rt log" if rt else "simulated result",
                "limits": _limits(rt.get("io") if rt else None)}
    except (ValueError, KeyError) as exc:
        raise LogError(f"{name}: not a pneuservo log ({_reason(exc, name)})") from None
    except (AttributeError, TypeError):  # metadata that is JSON but not the tables pneuservo writes
        raise LogError(f"{name}: not a pneuservo log (its metadata is damaged)") from None
    return LogData(name, path, "parquet", series_from_result(result), _plain(info))


def _from_stream(result, path: str, name: str) -> LogData:
    """A runtime log stream's series (its raw columns) and what the page says about it."""
    meta, complete = result.metadata["rt"], result.metadata["complete"]
    if "k" not in result:
        raise LogError(f"{name}: a log stream without the sample index column 'k' (not a pneuservo runtime log)")
    columns = {n: result[n] for n in result.names}
    try:
        mode = _mode_of(meta)
        a1, a2, f_atm = _areas(meta)
        period = float(meta.get("period", 1e-3))
        backend = meta.get("backend", {})
        info = {"title": f"{meta.get('scenario', {}).get('name', name)} on {backend.get('backend', '?')}",
                "mode": mode, "period": period, "truth": bool(backend.get("truth", _has_truth(columns))),
                "a1": a1, "a2": a2, "f_atm": f_atm, "samples": len(result.t), "complete": complete,
                "backend": backend.get("backend", "?"), "source": "rt log stream", "limits": _limits(meta.get("io")),
                "message": "" if complete else "the stream ends early (the writer stopped): every whole batch is shown"}
    except (AttributeError, TypeError, ValueError):  # metadata fields of other types than pneuservo writes
        raise LogError(f"{name}: not a pneuservo log (its metadata is damaged)") from None
    return LogData(name, path, "arrows", series_from_log_columns(columns, info), _plain(info))


def _limits(io: Any) -> dict[str, list[float]] | None:
    """The run's safety limits (``[io.safety]``: position m, absolute pressure Pa) from its metadata, or None."""
    try:
        safety = io["safety"]
        limits = {"x": [float(safety["x_min"]), float(safety["x_max"])],
                  "p": [float(safety["p_min"]), float(safety["p_max"])]}
    except (TypeError, KeyError, ValueError):
        return None
    return limits if all(math.isfinite(v) for pair in limits.values() for v in pair) else None


def _has_truth(columns: dict[str, np.ndarray]) -> bool:
    col = columns.get("true_x")
    return col is not None and len(col) > 0 and bool(np.isfinite(col).any())


def _areas(meta: dict[str, Any]) -> tuple[float, float, float]:
    """Piston areas (m²) and atmospheric force (N) of the run's rig, from the stream's metadata (NaN if unknown)."""
    try:
        from ..plant import load_rig
        from ..plant.cylinder import atmospheric_force
        from ..sim.run import build_rig
        from ..sim.scenario import scenario_from_dict

        io_rig = meta.get("io", {}).get("rig") or ""
        base = load_rig(io_rig) if io_rig else None
        rig = build_rig(scenario_from_dict(meta["scenario"]), base)
        c = rig.cylinder
        return c.area_base, c.area_rod, atmospheric_force(c.area_base, c.area_rod, rig.supply.atmospheric_pressure)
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


def load_log(path: str | os.PathLike, name: str | None = None, max_bytes: int | None = None) -> LogData:
    """Read a log file (Parquet result or ``.arrows`` stream) for replay.

    ``max_bytes``: the most it may take once decoded (checked from its metadata first), None: no limit.

    Raises
    ------
    LogError
        Not a file, not of a kind a replay reads, or not a pneuservo log (one line, naming it);
        :class:`LogTooLarge` when it would decode to more than ``max_bytes``.
    """
    p = Path(path)
    label = name or p.name
    if not p.is_file():
        raise LogError(f"{label}: no such file")
    return _replayed(p, str(p), label, max_bytes)


def _replayed(source, path: str, name: str, max_bytes: int | None) -> LogData:
    kind = log_kind(source, name if isinstance(source, bytes) else None)
    if kind not in ("parquet", "arrows"):
        raise LogError(f"{name}: not a pneuservo log (expected a .parquet result or an .arrows log stream)")
    result = _open(source, name, max_bytes)
    return _check_samples((_from_result if kind == "parquet" else _from_stream)(result, path, name))


def load_log_bytes(data: bytes, name: str, max_bytes: int | None = None) -> LogData:
    """Read an uploaded log from memory (an anonymous memfd: nothing is written to any folder).

    ``max_bytes``: as :func:`load_log` (checked from the file's metadata before anything is decoded).
    """
    if not data:
        raise LogError(f"{name}: the file is empty")
    return _replayed(bytes(data), UPLOAD_PATH, name, max_bytes)


def check_relative_path(value: Any) -> str:
    """``value`` if it can name a file in the logs folder: a string of at most :data:`MAX_PATH_CHARS` characters,
    without NUL, each part at most 255 bytes; else a :class:`LogError` (the page gets a 400)."""
    if not isinstance(value, str):
        raise LogError(f"path: expected a string naming a file in the logs folder, got {type(value).__name__}")
    if "\0" in value:
        raise LogError("path: contains a NUL character")
    if not value or len(value) > MAX_PATH_CHARS:
        raise LogError(f"path: {len(value)} characters; allowed 1 to {MAX_PATH_CHARS}")
    if any(len(part.encode("utf-8", "surrogatepass")) > 255 for part in value.split("/")):
        raise LogError("path: a part longer than 255 bytes (longer than a file name can be)")
    return value


def resolve_in(root: Path, relative: str) -> Path:
    """``root / relative`` if it stays inside ``root`` (symbolic links resolved), else a :class:`LogError`."""
    relative = check_relative_path(relative)
    base = root.resolve()
    try:
        target = (base / relative).resolve()
    except (OSError, ValueError, RuntimeError) as exc:  # a loop of links, a name the system refuses
        raise LogError(f"{relative[:200]}: cannot be resolved ({type(exc).__name__})") from None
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
