"""Frozen, validated parameter dataclasses and their TOML form.

Every physical or tuning parameter in pneuservo lives in a frozen dataclass whose
fields are declared with :func:`spec`: a default, a unit and an allowed range. The
dataclass calls :func:`validate` from ``__post_init__`` so that a bad value is
rejected at construction with an error naming the class, the field, the value and the
allowed range. Nested parameter dataclasses (a rig holds a cylinder, two valves, ...)
are converted to and from plain dictionaries for TOML with :func:`to_dict` and
:func:`from_dict`; unknown keys and wrong types are errors, never silently ignored.
Choices are ``str`` Enums (the TOML value is the member's value). :func:`load_toml` is the
one reader of the TOML files a user gives (rig, scenario, calibration, I/O configuration).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import tomllib
import types
import typing
from enum import Enum
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

__all__ = [
    "ParameterError",
    "spec",
    "validate",
    "to_dict",
    "from_dict",
    "describe",
    "tagged_from_dict",
    "load_toml",
    "check_tables", "check_distinct_targets",
    "deep_merge",
    "rename_error",
    "check_count",
    "check_number",
    "check_flag",
    "MAX_FILE_BYTES",
    "MAX_NESTING",
]

#: largest TOML file pneuservo reads, bytes (a parameter file is a few kB; this stops
#: ``/dev/zero`` or a misnamed data file from being read without limit)
MAX_FILE_BYTES = 1_000_000
#: deepest nesting of tables and arrays accepted in a TOML file
MAX_NESTING = 32

T = TypeVar("T")


class ParameterError(ValueError):
    """A parameter, scenario or file value is missing, of the wrong type or out of range."""


def spec(
    default: Any,
    unit: str,
    lo: float = -math.inf,
    hi: float = math.inf,
    doc: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Any:
    """Declare a numeric dataclass field with unit and allowed range.

    Parameters
    ----------
    default : float or int or bool
        Default value (SI units).
    unit : str
        Unit shown in docs, errors and ``rig show`` (``"-"`` for dimensionless).
    lo, hi : float
        Allowed range, closed unless ``lo_open`` / ``hi_open``.
    doc : str
        One-line description.
    """
    return dataclasses.field(
        default=default,
        metadata={"unit": unit, "lo": lo, "hi": hi, "doc": doc, "lo_open": lo_open, "hi_open": hi_open},
    )


def _range_text(meta: dict) -> str:
    lo, hi = meta["lo"], meta["hi"]
    left = "(" if meta["lo_open"] or lo == -math.inf else "["
    right = ")" if meta["hi_open"] or hi == math.inf else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


@functools.lru_cache(maxsize=None)
def _validation_plan(cls: type) -> tuple[tuple[str, Any, dict], ...]:
    """``(field name, Enum class or None, spec metadata)`` of the fields :func:`validate` checks (once per class)."""
    hints = _resolved_hints(cls)
    plan = []
    for f in dataclasses.fields(cls):
        hint = hints.get(f.name)
        if isinstance(hint, type) and issubclass(hint, Enum):
            plan.append((f.name, hint, {}))
        elif "unit" in f.metadata:
            # the declared type of a number field: bool (a flag), int (a count) or float
            kind = hint if hint in (bool, int) else float
            plan.append((f.name, None, {**f.metadata, "kind": kind}))
    return tuple(plan)


def validate(obj: Any) -> None:
    """Check every :func:`spec` field of a dataclass instance; raise :class:`ParameterError`.

    Numbers must be finite (no NaN, no infinity) and inside the declared range. Choices
    (fields typed as an :class:`~enum.Enum`) given as their string value are converted to
    the member, so ``Scenario(controller="pid")`` and ``replace(..., mode="force_net")`` work
    and an unknown value names the allowed ones.
    """
    cls = type(obj).__name__
    for name, enum, meta in _validation_plan(type(obj)):
        value = getattr(obj, name)
        if enum is not None:
            if not isinstance(value, enum):
                allowed = ", ".join(repr(m.value) for m in enum)
                try:
                    object.__setattr__(obj, name, enum(value))
                except (ValueError, TypeError):
                    raise ParameterError(f"{cls}.{name} = {_short(value)}: allowed values are {allowed}") from None
            continue
        unit = "" if meta["unit"] in ("-", "") else f" {meta['unit']}"
        kind = meta["kind"]
        if kind is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise ParameterError(f"{cls}.{name} = {_short(value)}: expected true or false")
            continue
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ParameterError(f"{cls}.{name} = {_short(value)}: expected a number{' in' + unit if unit else ''}")
        if kind is int:
            if not (isinstance(value, (int, np.integer)) or (math.isfinite(value) and float(value).is_integer())):
                raise ParameterError(f"{cls}.{name} = {value!r}: expected a whole number in {_range_text(meta)}")
            value = int(value)
            object.__setattr__(obj, name, value)  # 10.0 substeps is 10: the kernels count with it
        if not math.isfinite(value):
            raise ParameterError(f"{cls}.{name} = {value!r}{unit}: must be a finite number in {_range_text(meta)}")
        lo, hi = meta["lo"], meta["hi"]
        below = value <= lo if meta["lo_open"] else value < lo
        above = value >= hi if meta["hi_open"] else value > hi
        if below or above:
            raise ParameterError(f"{cls}.{name} = {value!r}{unit}: allowed range is {_range_text(meta)}")


def rename_error(exc: ParameterError, cls_name: str, path: str) -> ParameterError:
    """``exc`` raised by a dataclass's own check ("Cls.field = …") restated at its place in a file ("path.field = …")."""
    text = str(exc)
    own = f"{cls_name}."
    text = path + "." + text[len(own):] if text.startswith(own) else f"{path}: {text}"
    return type(exc)(text)


@functools.lru_cache(maxsize=None)
def _resolved_hints(cls: type) -> dict[str, Any]:
    # resolving string annotations is the slowest part of from_dict (3 ms per run setup)
    return typing.get_type_hints(cls)


def to_dict(obj: Any) -> dict[str, Any]:
    """Nested plain dictionary of a parameter dataclass (for TOML, JSON, metadata)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = [to_dict(v) if dataclasses.is_dataclass(v) else v for v in value]
        elif hasattr(value, "tolist") and hasattr(value, "ndim"):
            out[f.name] = value.tolist()  # numpy array (user reference samples)
        elif hasattr(value, "value") and hasattr(value, "name") and not isinstance(value, (int, float)):
            out[f.name] = value.value  # enum
        elif isinstance(value, (dict, list)):
            out[f.name] = copy.deepcopy(value)  # the caller's to change: not the frozen object's own table
        else:
            out[f.name] = value
    return out


def _coerce(cls_name: str, key: str, hint: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ParameterError(f"{path}: expected a table of {hint.__name__} fields, got {_short(value)}")
        return from_dict(hint, value, path=path)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(hint)):
            return None
        last: Exception | None = None
        for a in args:
            try:
                return _coerce(cls_name, key, a, value, path)
            except ParameterError as exc:
                last = exc
        raise ParameterError(str(last))
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"{path} = {_short(value)}: expected a list")
        inner = args[0] if args else Any
        return tuple(_coerce(cls_name, key, inner, v, f"{path}[{i}]") for i, v in enumerate(value))
    if hint is bool:
        return check_flag(path, value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{path} = {_short(value)}: expected a number")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{path} = {_short(value)}: expected a whole number")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ParameterError(f"{path} = {_short(value)}: expected a string")
        return value
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise ParameterError(f"{path} = {_short(value)}: expected a table")
        return value
    if isinstance(hint, type) and issubclass(hint, Enum):
        allowed = ", ".join(repr(m.value) for m in hint)
        if isinstance(value, hint):
            return value
        if not isinstance(value, str):
            raise ParameterError(f"{path} = {_short(value)}: expected a string; allowed values are {allowed}")
        try:
            return hint(value)
        except ValueError:
            raise ParameterError(f"{path} = {_short(value)}: allowed values are {allowed}") from None
    return value


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (error messages stay one line); a TOML date or time in ISO 8601
    (``2024-01-01``, not ``datetime.date(2024, 1, 1)``)."""
    import datetime

    text = value.isoformat() if isinstance(value, (datetime.date, datetime.time)) else repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _stated(name: str, value: Any, unit: str = "") -> tuple[str, str]:
    """``(head, tail)`` of a one-line message ``f"{head}: allowed range is [lo, hi]{tail}"``, worded as the
    user wrote the value: an option (the last word of ``name`` starts with ``-``) as on a command line,
    ``--n 0: … [1, 10] periods``; a field as in a file or call, ``dt = 0 s: … (0, 1]`` (as :func:`validate`)."""
    unit = "" if unit in ("", "-") else f" {unit}"
    if name.rsplit(" ", 1)[-1].startswith("-"):
        return f"{name} {_short(value)}", unit
    return f"{name} = {_short(value)}{unit}", ""


def check_count(name: str, value: Any, lo: int, hi: int | float, unit: str = "") -> int:
    """``value`` as a count (a whole number, ``True``/``False`` refused) in ``[lo, hi]``; else a
    :class:`ParameterError` of one line naming ``name`` (an option or field), the value and the range
    (with ``unit``, e.g. ``"periods"``). ``hi`` may be ``math.inf`` (no upper bound)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        head, tail = _stated(name, value, unit)
        upper = "inf)" if hi == math.inf else f"{hi}]"
        raise ParameterError(f"{head}: allowed range is [{lo}, {upper}{tail}")
    return int(value)


def check_number(name: str, value: Any, lo: float, hi: float, unit: str = "", *,
                 lo_open: bool = False, hi_open: bool = False) -> float:
    """``value`` as a float: a real number (``True``/``False`` refused), finite, in the range ``lo`` … ``hi``
    (closed unless ``lo_open`` / ``hi_open``, as in :func:`spec`); else a :class:`ParameterError` of one
    line naming ``name`` (an option or field), the value and the range (with ``unit``, e.g. ``"s"``)."""
    allowed = _range_text({"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open})
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        unit = "" if unit in ("", "-") else f" {unit}"
        raise ParameterError(f"{_stated(name, value)[0]}: expected a number in {allowed}{unit}")
    head, tail = _stated(name, value, unit)
    if not math.isfinite(value):
        raise ParameterError(f"{head}: must be a finite number in {allowed}{tail}")
    below = value <= lo if lo_open else value < lo
    above = value >= hi if hi_open else value > hi
    if below or above:
        raise ParameterError(f"{head}: allowed range is {allowed}{tail}")
    return float(value)


def check_flag(name: str, value: Any) -> bool:
    """``value`` as a bool: ``True`` or ``False`` only (not 0/1, not ``"yes"``: a truthy ``"no"`` must not
    switch anything on); else a :class:`ParameterError` of one line naming ``name`` and the value."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{_stated(name, value)[0]}: expected true or false")
    return bool(value)


def from_dict(cls: type[T], data: dict[str, Any], path: str = "", base: T | None = None) -> T:
    """Build a parameter dataclass from a (possibly partial) nested dictionary.

    Missing keys take their values from ``base`` when given, else the dataclass defaults; a
    nested table missing keys takes them from the field's own default (``RigParams.valve_rod``
    is the rod-side valve, not a default ``ValveParams``). Unknown keys raise
    :class:`ParameterError` naming the key and listing the allowed ones.
    """
    prefix = path or cls.__name__
    if not isinstance(data, dict):
        raise ParameterError(f"{prefix}: expected a table, got {_short(data)}")
    hints = _resolved_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ParameterError(
            f"{prefix}: unknown key {_short(unknown[0])}; allowed keys are {', '.join(names)}"
        )
    for f in dataclasses.fields(cls):
        if (f.init and f.name not in data and f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING):
            raise ParameterError(f"{prefix}: missing key {f.name!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in data.items():
        hint = hints[k]
        if dataclasses.is_dataclass(hint) and isinstance(v, dict):
            kwargs[k] = from_dict(hint, v, path=f"{prefix}.{k}", base=_field_default(fields[k], base))
        else:
            kwargs[k] = _coerce(cls.__name__, k, hint, v, f"{prefix}.{k}")
    try:
        return cls(**kwargs) if base is None else dataclasses.replace(base, **kwargs)
    except ParameterError as exc:
        if not path:
            raise
        # "ValveParams.critical_ratio = …" from the class's own check → "rig.valve_base.critical_ratio = …"
        raise rename_error(exc, cls.__name__, path) from None


def _field_default(f: dataclasses.Field, owner: Any) -> Any:
    """The value a nested dataclass field has when its table is left out: the owner's, else its default."""
    if owner is not None:
        return getattr(owner, f.name)
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None if f.default is dataclasses.MISSING else f.default


def tagged_from_dict(kinds: dict[str, type], data: Any, path: str) -> Any:
    """Build one of several parameter dataclasses from a TOML table with a ``kind`` key.

    ``kinds`` maps each allowed ``kind`` value to its dataclass; the other keys of the
    table are that dataclass's fields (see :func:`from_dict`).
    """
    if not isinstance(data, dict) or "kind" not in data:
        raise ParameterError(f"{path}: needs a table with a 'kind'; allowed kinds are {', '.join(kinds)}")
    body = dict(data)
    kind = body.pop("kind")
    if not isinstance(kind, str) or kind not in kinds:
        raise ParameterError(f"{path}.kind = {_short(kind)}: allowed kinds are {', '.join(kinds)}")
    return from_dict(kinds[kind], body, path=f"{path}[{kind}]")


def describe(obj: Any, prefix: str = "") -> list[tuple[str, Any, str, str, str]]:
    """Rows ``(name, value, unit, allowed range, description)`` of a nested parameter object."""
    rows: list[tuple[str, Any, str, str, str]] = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            rows.extend(describe(value, prefix=f"{name}."))
            continue
        meta = f.metadata
        if "unit" in meta:
            rows.append((name, value, meta["unit"], _range_text(meta), meta["doc"]))
        else:
            rows.append((name, getattr(value, "value", value), "", "", meta.get("doc", "")))
    return rows


def _depth(value: Any, limit: int) -> int:
    """Nesting depth of tables and arrays in ``value``, counting no further than ``limit + 1``."""
    stack = [(value, 0)]
    deepest = 0
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            items = v.values()
        elif isinstance(v, list):
            items = v
        else:
            continue
        deepest = max(deepest, d + 1)
        if deepest > limit:
            return deepest
        stack.extend((x, d + 1) for x in items)
    return deepest


def check_distinct_targets(mapping: dict[str, str], where: str, noun: str) -> None:
    """Each key of ``mapping`` (signal → column or variable name) names its own target; else a
    :class:`ParameterError` of one line: ``{where} A and B both name {noun}'x'; each signal needs its own …``
    (``noun``: ``"column "`` or ``""``, the word after "its own" is ``noun`` or ``"variable"``)."""
    named: dict[str, str] = {}
    for key, target in mapping.items():
        if target in named:
            own = noun.strip() or "variable"
            raise ParameterError(f"{where} {named[target]} and {key} both name {noun}{target!r}; each signal needs "
                                 f"its own {own}")
        named[target] = key


def check_tables(data: dict[str, Any], path: str | os.PathLike, allowed: tuple[str, ...]) -> None:
    """Every top-level key of a TOML file's ``data`` is one of the ``allowed`` tables, and a table;
    else one :class:`ParameterError` naming the file and the key."""
    for key, value in data.items():
        if key not in allowed:
            raise ParameterError(f"{path}: unknown table [{key}]; allowed: {', '.join(allowed)}")
        if not isinstance(value, dict):
            raise ParameterError(f"{path}: {key} must be a table ([{key}])")


def read_user_text(path: str | os.PathLike, what: str, label: str, kind: str = "UTF-8 text") -> str:
    """The text of a file a user names (a TOML, a JSON report): a regular file of at most :data:`MAX_FILE_BYTES`
    bytes of UTF-8 (a leading byte-order mark, as some Windows editors write, is dropped). A FIFO or a device is
    refused before it is opened (reading one blocks or never ends).

    Raises
    ------
    ParameterError
        One line, ``label: ...``: missing (``no such {what}``), a folder, not a regular file, too large, not UTF-8
        (``kind`` names what it must be).
    """
    import stat

    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ParameterError(f"{label}: no such {what}") from None
    except OSError as exc:
        raise ParameterError(f"{label}: cannot read the {what} ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ParameterError(f"{label}: is a folder, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise ParameterError(f"{label}: not a regular file (a device or pipe cannot be a {what})")
    if st.st_size > MAX_FILE_BYTES:
        raise ParameterError(f"{label}: {st.st_size} bytes; a {what} is at most {MAX_FILE_BYTES} bytes")
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ParameterError(f"{label}: cannot read the {what} ({exc.strerror})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ParameterError(f"{label}: larger than {MAX_FILE_BYTES} bytes; a {what} is at most that")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        at = exc.start + (3 if raw.startswith(b"\xef\xbb\xbf") else 0)  # the offset in the file, its mark counted
        raise ParameterError(f"{label}: not UTF-8 text (at byte offset {at}); a {what} must be {kind}") from None


def load_toml(path: str | os.PathLike, what: str = "file") -> dict[str, Any]:
    """Read a TOML file a user names; every failure is a :class:`ParameterError` naming the file.

    The path must be a regular file of at most :data:`MAX_FILE_BYTES` bytes of UTF-8
    text, valid TOML, with tables and arrays nested at most :data:`MAX_NESTING` deep.

    Parameters
    ----------
    path : str or PathLike
        The file.
    what : str
        What the file is, for the messages ("rig file", "scenario file", ...).
    """
    p = Path(path)
    text = read_user_text(p, what, f"{p}", "a UTF-8 TOML file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    except RecursionError:
        raise ParameterError(f"{p}: tables or arrays nested too deeply (at most {MAX_NESTING} levels)") from None
    if _depth(data, MAX_NESTING) > MAX_NESTING:
        raise ParameterError(f"{p}: tables or arrays nested deeper than {MAX_NESTING} levels")
    return data


def deep_merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` merged in, recursively (neither is modified): nested TOML tables."""
    out = copy.deepcopy(base)
    for k, v in overrides.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out
