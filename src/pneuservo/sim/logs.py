"""One log reader: a Parquet result, a runtime log stream or a CSV file, as a :class:`~pneuservo.sim.result.SimResult`.

Three kinds of file hold a run's signals:

* a Parquet result written by :meth:`pneuservo.sim.result.SimResult.save` (``pneuservo simulate``,
  ``openloop``, ``run``): columns ``t`` and the signals, SI units and the run's metadata as JSON in
  the schema metadata;
* a runtime log stream (``<stem>.arrows``, an Arrow IPC stream written by the log writer,
  :mod:`pneuservo.rt.drain`): the loop's columns, units and run metadata under :data:`META_KEY`;
  read as far as it is complete (a writer that crashed leaves every whole batch readable);
* a CSV file: pneuservo's own ``name [unit]`` header (``SimResult.to_csv``), or any other
  header through a column map (:class:`ColumnMap`, a TOML file) naming the column and unit of
  each measured signal (:data:`LOG_SIGNALS`).

:func:`open_log` reads any of them (the kind from the suffix or the first bytes, either one);
``pneuservo identify`` and ``pneuservo view`` add their own checks on top. Every problem is a
:class:`LogError`: one line naming the file. With ``max_bytes`` the size a Parquet file or a
stream will take once decoded is read from its own metadata first (:func:`decoded_size`), so
a small compressed file cannot fill the memory (:class:`LogTooLarge`, nothing decoded).

Only :data:`META_KEY` and the standard library are needed at import: the log writer's process
imports this module.
"""

from __future__ import annotations

import json
import os
import re
import stat
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..params import ParameterError, check_distinct_targets, check_flag

__all__ = ["META_KEY", "LogError", "LogTooLarge", "LogNotFound", "ColumnMap", "open_log", "load_column_map",
           "log_kind", "is_log", "decoded_size", "read_stream_table", "LOG_SIGNALS", "REQUIRED_SIGNALS",
           "OPTIONAL_SIGNALS", "SIGNAL_UNITS", "check_regular_file"]

#: schema-metadata key of a runtime log stream (units and run metadata as JSON)
META_KEY = b"pneuservo_rt"
#: first four bytes of a Parquet file and of an Arrow IPC stream (its continuation marker)
_PARQUET_MAGIC, _STREAM_MAGIC = b"PAR1", b"\xff\xff\xff\xff"

#: measured signals a log must have (a CSV's column map names these), in the SI units of :data:`SIGNAL_UNITS`
REQUIRED_SIGNALS = ("t", "u1", "u2", "x_meas", "p1_meas", "p2_meas")
#: signals read when logged: the external force on the rod and the supply pressure
OPTIONAL_SIGNALS = ("f_ext", "p_supply")
#: every signal a column map may name
LOG_SIGNALS = REQUIRED_SIGNALS + OPTIONAL_SIGNALS
#: the SI unit of every signal
SIGNAL_UNITS = {"t": "s", "u1": "V", "u2": "V", "x_meas": "m", "p1_meas": "Pa", "p2_meas": "Pa", "f_ext": "N",
                "p_supply": "Pa"}


class LogError(ParameterError):
    """A file that cannot be read as a log: the message (one line) names it and says why."""


class LogNotFound(LogError, FileNotFoundError):
    """The log file does not exist."""


class LogTooLarge(LogError):
    """A file that would decode to more than the reader allows (its metadata says so; nothing of it was decoded)."""


# --------------------------------------------------------------------------- column maps


@dataclass(frozen=True)
class ColumnMap:
    """How to read a CSV log: the column of each signal, its unit, whether the rod was clamped.

    Attributes
    ----------
    columns : dict
        pneuservo signal name (:data:`REQUIRED_SIGNALS`, :data:`OPTIONAL_SIGNALS`) → the
        CSV's header text. Signals not named are looked up by their own name (with or
        without a ``[unit]`` suffix in the header).
    units : dict
        Signal → unit of the CSV's values (``mm``, ``kPa``, ``bar``, ``ms``, …); default the
        ``[unit]`` of the header, else the SI unit.
    blocked : bool or None
        The rod was clamped; None: not said (a CSV log is then taken as a free rod).
    """

    columns: dict[str, str] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    blocked: bool | None = None

    def __post_init__(self) -> None:
        for table in ("columns", "units"):
            for key, value in getattr(self, table).items():
                if key not in LOG_SIGNALS:
                    raise ParameterError(f"column map [{table}]: unknown signal {key!r}; allowed: {', '.join(LOG_SIGNALS)}")
                if not isinstance(value, str) or not value:
                    raise ParameterError(f"column map [{table}].{key} = {value!r}: expected a non-empty string")
        for key, unit in self.units.items():
            _factor(key, unit, "column map")
        check_distinct_targets(self.columns, "column map [columns]:", "column ")
        if self.blocked is not None:
            check_flag("column map [log].blocked", self.blocked)


def load_column_map(path: str | os.PathLike) -> ColumnMap:
    """Read a column map TOML file: ``[columns]``, ``[units]`` and ``[log] blocked = true|false``."""
    from ..params import check_tables, load_toml

    data = load_toml(path, "column map")
    check_tables(data, path, ("columns", "units", "log"))
    log = data.get("log", {})
    extra = sorted(set(log) - {"blocked"})
    if extra:
        raise ParameterError(f"{path}: [log] unknown key {extra[0]!r}; allowed: blocked")
    try:
        return ColumnMap(dict(data.get("columns", {})), dict(data.get("units", {})), log.get("blocked"))
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def _factor(signal: str, unit: str, where: str) -> float:
    """Factor from ``unit`` to the SI unit of ``signal`` (:func:`pneuservo.units.unit_factor`)."""
    from ..units import unit_factor

    return unit_factor(SIGNAL_UNITS[signal], unit, signal, where, needs="identify")


# --------------------------------------------------------------------------- sniffing


def _head(source: Any) -> bytes:
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source[:4])
    try:
        with open(source, "rb") as fh:
            return fh.read(4)
    except OSError:
        return b""


def log_kind(source: str | os.PathLike | bytes, name: str | None = None) -> str | None:
    """``"parquet"``, ``"arrows"`` or ``"csv"``: the kind of log from the suffix (of ``name`` for bytes) or the first
    bytes, either one; None when neither says."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        suffix = Path(name).suffix.lower() if name else ""
    else:
        suffix = Path(source).suffix.lower()
    head = _head(source)
    if suffix == ".parquet" or head == _PARQUET_MAGIC:
        return "parquet"
    if suffix == ".arrows" or head == _STREAM_MAGIC:
        return "arrows"
    if suffix == ".csv":
        return "csv"
    return None


def is_log(path: str | os.PathLike) -> bool:
    """The file is a pneuservo log: a Parquet file with a result's metadata or an Arrow stream with :data:`META_KEY`
    (only the schema is read)."""
    p = Path(path)
    try:
        import pyarrow as pa
        import pyarrow.ipc as ipc
        import pyarrow.parquet as pq

        from .result import _META_KEY

        if p.suffix == ".parquet":
            return _META_KEY in (pq.read_schema(p).metadata or {})
        with open(p, "rb") as fh:
            return META_KEY in (ipc.open_stream(fh).schema.metadata or {})
    except (OSError, pa.ArrowInvalid, ValueError):
        return False


# --------------------------------------------------------------------------- size before decoding


def _flat_field(buf: bytes, table: int, slot: int) -> int | None:
    """Position of field ``slot`` of the FlatBuffers table at ``table`` in ``buf``, None when absent."""
    vtable = table - struct.unpack_from("<i", buf, table)[0]
    if 4 + 2 * slot >= struct.unpack_from("<H", buf, vtable)[0]:
        return None
    offset = struct.unpack_from("<H", buf, vtable + 4 + 2 * slot)[0]
    return table + offset if offset else None


def _batch_rows(meta: bytes) -> int:
    """Rows of an Arrow IPC record batch, from its message's FlatBuffers metadata (Message.header: RecordBatch.length).

    The Arrow IPC format (Message.fbs, Schema.fbs): a Message table whose field 2 is the header, a
    RecordBatch table whose field 0 is its row count; read without decoding (or decompressing) the body.
    """
    root = struct.unpack_from("<I", meta, 0)[0]
    header = _flat_field(meta, root, 2)
    if header is None:
        raise ValueError("record batch message without a header")
    table = header + struct.unpack_from("<I", meta, header)[0]
    length = _flat_field(meta, table, 0)
    return struct.unpack_from("<q", meta, length)[0] if length is not None else 0


def decoded_size(source, name: str) -> tuple[int, int]:
    """``(rows, bytes)`` a log will take once decoded, read from its metadata only.

    ``source``: a path or a ``pyarrow`` readable (``pa.BufferReader``). A Parquet file: its row
    count and the columns' uncompressed sizes; an Arrow stream (``.arrows``): the record batches'
    lengths times the fixed widths of its columns (a stream with a column of variable width is
    not a pneuservo log).

    Raises
    ------
    LogError
        The metadata cannot be read (not a Parquet file or Arrow stream).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if isinstance(source, (str, os.PathLike)):
        with open(source, "rb") as fh:
            head = fh.read(4)
    else:
        head = source.read(4)
        source.seek(0)
    try:
        if head == _PARQUET_MAGIC:
            pf = pq.ParquetFile(source)
            meta = pf.metadata
            # the encoded pages' size (dictionary and run-length encoding make a column of zeros tiny) and the
            # values' own size: rows times the width of each fixed-width column
            encoded = sum(meta.row_group(i).column(j).total_uncompressed_size
                          for i in range(meta.num_row_groups) for j in range(meta.num_columns))
            fixed = 0.0
            for f in pf.schema_arrow:
                try:
                    fixed += f.type.bit_width / 8 + 0.125
                except ValueError:  # a column of variable width: its encoded size stands for it
                    pass
            return int(meta.num_rows), int(max(encoded, meta.num_rows * fixed))
        reader = pa.ipc.MessageReader.open_stream(source if not isinstance(source, (str, os.PathLike))
                                                  else pa.OSFile(str(source)))
        first = reader.read_next_message()
        if first.type != "schema":
            raise ValueError("the stream does not start with its schema")
        schema = pa.ipc.read_schema(first)
        widths = []
        for f in schema:
            try:
                widths.append(f.type.bit_width / 8 + 0.125)  # the value and its validity bit
            except ValueError:
                raise LogError(f"{name}: not a pneuservo log (column {f.name!r} is not numeric)") from None
        rows = 0
        while True:
            try:
                msg = reader.read_next_message()
            except StopIteration:
                break
            except (OSError, pa.ArrowInvalid):  # a stream cut short (its writer stopped): what came before counts
                break
            if msg.type != "record batch":
                raise LogError(f"{name}: not a pneuservo log (an Arrow stream with {msg.type} messages)")
            rows += _batch_rows(msg.metadata.to_pybytes())
        return rows, int(rows * sum(widths))
    except LogError:
        raise
    except (OSError, ValueError, IndexError, struct.error, pa.ArrowException) as exc:
        raise LogError(f"{name}: not a pneuservo log (its metadata cannot be read: {' '.join(str(exc).split())[:200]})"
                       ) from None


def _mb(n: float) -> str:
    return f"{n / 2**20:,.0f} MB" if n >= 2**20 else f"{n / 2**10:,.0f} kB"


def _check_size(source, name: str, max_bytes: int | None) -> None:
    """Refuse (:class:`LogTooLarge`) a log that would decode to more than ``max_bytes``; nothing is decoded here."""
    if max_bytes is None:
        return
    rows, size = decoded_size(source, name)
    if size > max_bytes:
        raise LogTooLarge(f"{name}: {rows:,} rows, {_mb(size)} once decoded: more than the {_mb(max_bytes)} this view "
                          "reads per log (pneuservo view --max-log-mb); nothing of it was read")


# --------------------------------------------------------------------------- the readers


def read_stream_table(path: str | os.PathLike, name: str | None = None):
    """Read a runtime log stream, as much of it as is complete, as its raw table.

    Returns
    -------
    (names, units, metadata, table, complete)
        Column names, their units, the run metadata, a float64 array ``[rows, columns]``, and
        whether the stream ended properly (False after a crash of the writer: the table then
        holds every whole batch before the damage).

    Raises
    ------
    LogError
        The file is not a runtime log stream (not even its schema is readable), or its metadata is damaged.
    """
    import numpy as np
    import pyarrow as pa
    import pyarrow.ipc as ipc

    label = name or str(path)
    with open(path, "rb") as fh:
        try:
            reader = ipc.open_stream(fh)
        except (pa.ArrowInvalid, OSError) as exc:
            raise LogError(f"{label}: not a readable runtime log stream ({exc})") from None
        schema = reader.schema
        raw = (schema.metadata or {}).get(META_KEY)
        if raw is None:
            raise LogError(f"{label}: Arrow stream without pneuservo runtime metadata")
        try:
            meta = json.loads(raw)
            units, run_meta = meta["units"], meta["metadata"]
        except (ValueError, KeyError, TypeError):
            raise LogError(f"{label}: not a pneuservo log (its metadata is damaged)") from None
        batches, complete = [], True
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                break
            except (pa.ArrowInvalid, OSError):
                complete = False
                break
    names = list(schema.names)
    if batches:
        table = np.column_stack([np.concatenate([b.column(j).to_numpy() for b in batches]) for j in range(len(names))])
    else:
        table = np.empty((0, len(names)))
    return names, units, run_meta, table, complete


def _read_stream(path: str, label: str):
    """A stream as a result: every column, ``t = k · period`` (the sample index times the run's control period)."""
    import numpy as np

    from .result import SimResult

    names, units, meta, table, complete = read_stream_table(path, label)
    try:
        if not isinstance(meta, dict) or not isinstance(units, dict):
            raise TypeError
        period = float(meta.get("period", 1e-3))
        signals = {n: table[:, j] for j, n in enumerate(names)}
        k = signals["k"] if "k" in signals else np.arange(table.shape[0], dtype=np.float64)
        return SimResult(k * period, signals, {n: str(units.get(n, "")) for n in names},
                         {"rt": meta, "complete": complete})
    except (AttributeError, TypeError, ValueError):
        raise LogError(f"{label}: not a pneuservo log (its metadata is damaged)") from None


def _read_parquet(path: str, label: str):
    """A result written by :meth:`SimResult.save`."""
    import pyarrow.parquet as pq

    from .result import _META_KEY, _SCHEMA_VERSION, SimResult

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise LogError(f"{label}: not a readable Parquet result file ({exc})") from None
    raw = (table.schema.metadata or {}).get(_META_KEY)
    if raw is None:
        raise LogError(f"{label}: Parquet file has no pneuservo metadata (not written by SimResult.save)")
    try:
        meta = json.loads(raw)
        if meta.get("schema_version") != _SCHEMA_VERSION:
            raise LogError(f"{label}: result schema version {meta.get('schema_version')!r}, expected {_SCHEMA_VERSION}")
        cols = {name: table.column(name).to_numpy() for name in table.column_names}
        t = cols.pop("t")
        units = meta["units"]
        units.pop("t", None)
        return SimResult(t, cols, units, meta.get("metadata", {}))
    except LogError:
        raise
    except (ValueError, KeyError, AttributeError, TypeError):  # JSON, but not the tables SimResult.save writes
        raise LogError(f"{label}: not a pneuservo log (its metadata is damaged)") from None


def _header_name(text: str) -> tuple[str, str | None]:
    """``"x_meas [m]"`` → ``("x_meas", "m")``; a header without ``[unit]`` → ``(text, None)``."""
    m = re.fullmatch(r"\s*(.*?)\s*\[([^\]]*)\]\s*", text)
    return (m.group(1), m.group(2).strip()) if m else (text.strip(), None)


def _read_csv(path: str, label: str, cmap: ColumnMap):
    """The measured signals (:data:`LOG_SIGNALS`) of a CSV, in SI; ``t`` from its time column."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pacsv

    from .result import SimResult

    p = label
    try:
        table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(strings_can_be_null=True))
        headers = table.column_names  # pyarrow decodes the header only here, not in read_csv
    except UnicodeDecodeError as exc:
        raise LogError(f"{p}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} in the header); a CSV log "
                       "must be UTF-8 (save it as UTF-8)") from None
    except (pa.ArrowInvalid, OSError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if "invalid UTF8" in first:
            raise LogError(f"{p}: not UTF-8 text ({first}); a CSV log must be UTF-8 (save it as UTF-8)") from None
        raise LogError(f"{p}: not a readable CSV file ({first})") from None
    by_name: dict[str, list[tuple[str, str | None]]] = {}
    for h in headers:
        base, unit = _header_name(h)
        by_name.setdefault(base, []).append((h, unit))
    read_by: dict[str, str] = {}  # header → the signal read from it
    raw: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for sig in LOG_SIGNALS:
        if sig in cmap.columns:
            header = cmap.columns[sig]
            if header not in headers:
                raise LogError(f"{p}: the column map names column {header!r} for {sig}, but the CSV has no such "
                               f"column; its columns are {', '.join(headers[:12])}")
            unit = _header_name(header)[1]
        elif sig in by_name:
            candidates = dict(by_name[sig])  # header → unit; exact repeats collapse, caught below
            if len(candidates) > 1:
                # e.g. "x_meas [m]" and "x_meas [mm]": which one is meant is not ours to guess
                raise LogError(f"{p}: {len(candidates)} columns could be {sig} "
                               f"({', '.join(repr(h) for h in candidates)}); keep one or choose it in a column "
                               "map, --columns FILE")
            header, unit = next(iter(candidates.items()))
        elif sig in REQUIRED_SIGNALS:
            raise LogError(f"{p}: no column for {sig!r} (a log needs {', '.join(REQUIRED_SIGNALS)}; name the "
                           f"CSV's columns in a column map, --columns FILE); its columns are {', '.join(headers[:12])}")
        else:
            continue
        copies = headers.count(header)
        if copies > 1:
            raise LogError(f"{p}: column {header!r} ({sig}) appears {copies} times in the header; every column "
                           "read must have a unique header")
        if header in read_by:
            raise LogError(f"{p}: {read_by[header]} and {sig} would both be read from column {header!r}; each "
                           "signal needs its own column (check the column map)")
        read_by[header] = sig
        col = table.column(header)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type) or pa.types.is_null(col.type)):
            raise LogError(f"{p}: column {header!r} ({sig}) holds text, not numbers")
        raw[sig] = col.to_numpy(zero_copy_only=False).astype(np.float64)
        unit = cmap.units.get(sig, unit)
        if unit is not None and unit != SIGNAL_UNITS[sig]:
            units[sig] = unit
    unread = [sig for sig in cmap.units if sig not in raw]
    if unread:  # a unit for a signal that is not read would be silently ignored
        raise LogError(f"{p}: the column map's [units] gives {unread[0]} in {cmap.units[unread[0]]!r}, but the CSV "
                       f"has no column for {unread[0]}; name its column in [columns] or drop the unit")
    for sig, unit in units.items():
        try:
            raw[sig] = raw[sig] * _factor(sig, unit, p)
        except LogError:
            raise
        except ParameterError as exc:
            raise LogError(str(exc)) from None
    t = raw.pop("t")
    return SimResult(t, raw, {sig: SIGNAL_UNITS[sig] for sig in raw}, {})


def check_regular_file(p: Path, label: str, missing: str = "no such file", hint: str = "") -> None:
    """Refuse a missing file (:class:`LogNotFound`: ``label: missing``), a folder, a FIFO or a device (reading one
    blocks or never ends) with a :class:`LogError` naming ``label``; ``hint`` ends the message of a file that is
    not a regular one."""
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        raise LogNotFound(f"{label}: {missing}") from None
    except OSError as exc:
        raise LogError(f"{label}: cannot read the log ({exc.strerror})") from None
    if stat.S_ISDIR(mode):
        raise LogError(f"{label}: is a folder, not a log file")
    if not stat.S_ISREG(mode):
        raise LogError(f"{label}: is not a regular file (a FIFO, device or socket){hint}")


_KINDS = "a .parquet result, an .arrows log stream or a .csv file"


def open_log(source: str | os.PathLike | bytes, *, name: str | None = None, columns: ColumnMap | None = None,
             max_bytes: int | None = None):
    """Read a log: a Parquet result, a runtime log stream or a CSV file (:mod:`pneuservo.sim.logs`).

    Parameters
    ----------
    source : str, PathLike or bytes
        The file, or its content (read from an anonymous memory file: nothing is written to disk).
    name : str, optional
        Label in messages (default: the path); for bytes also where the suffix is read from.
    columns : ColumnMap, optional
        How to read a CSV (ignored for the other kinds, whose columns and units are pneuservo's).
    max_bytes : int, optional
        The most a Parquet file or stream may take once decoded, bytes (checked from its metadata before
        anything is decoded); None: no limit.

    Returns
    -------
    SimResult
        The signals with their units. A Parquet result's metadata is the run's; a stream's is
        ``{"rt": <run metadata>, "complete": bool}`` with ``t = k · period``; a CSV's is empty.

    Raises
    ------
    LogError
        One line naming the file: missing (:class:`LogNotFound`), not a log of these kinds,
        damaged; :class:`LogTooLarge` when it would decode to more than ``max_bytes``.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        label = name or "upload"
        data = bytes(source)
        if not data:
            raise LogError(f"{label}: the file is empty")
        kind = log_kind(data, name)
        if data[:4] in (_PARQUET_MAGIC, _STREAM_MAGIC):
            import pyarrow as pa

            _check_size(pa.BufferReader(data), label, max_bytes)
        if kind is None:
            raise LogError(f"{label}: not a pneuservo log (expected {_KINDS})")
        fd = os.memfd_create("pneuservo-log", os.MFD_CLOEXEC)
        try:
            os.write(fd, data)
            return _read(kind, f"/proc/self/fd/{fd}", label, columns)
        finally:
            os.close(fd)
    p = Path(source)
    label = name or str(p)
    check_regular_file(p, label)
    kind = log_kind(p)
    if kind is None:
        raise LogError(f"{label}: not a pneuservo log (expected {_KINDS})")
    if _head(p) in (_PARQUET_MAGIC, _STREAM_MAGIC):
        _check_size(p, label, max_bytes)
    return _read(kind, str(p), label, columns)


def _read(kind: str, path: str, label: str, columns: ColumnMap | None):
    if kind == "parquet":
        return _read_parquet(path, label)
    if kind == "arrows":
        return _read_stream(path, label)
    return _read_csv(path, label, columns or ColumnMap())
