"""Frozen, validated parameter dataclasses and their TOML form.

Every physical or tuning parameter in pneuservo lives in a frozen dataclass whose
fields are declared with :func:`spec`: a default, a unit and an allowed range. The
dataclass calls :func:`validate` from ``__post_init__`` so that a bad value is
rejected at construction with an error naming the class, the field, the value and the
allowed range. Nested parameter dataclasses (a rig holds a cylinder, two valves, ...)
are converted to and from plain dictionaries for TOML with :func:`to_dict` and
:func:`from_dict`; unknown keys and wrong types are errors, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from typing import Any, TypeVar

__all__ = [
    "ParameterError",
    "spec",
    "validate",
    "to_dict",
    "from_dict",
    "describe",
    "tagged_from_dict",
]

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


def validate(obj: Any) -> None:
    """Check every :func:`spec` field of a dataclass instance; raise :class:`ParameterError`.

    Numbers must be finite (no NaN, no infinity) and inside the declared range.
    """
    cls = type(obj).__name__
    for f in dataclasses.fields(obj):
        meta = f.metadata
        if "unit" not in meta:
            continue
        value = getattr(obj, f.name)
        if isinstance(value, bool):
            continue
        if not isinstance(value, (int, float)):
            raise ParameterError(f"{cls}.{f.name} = {value!r}: expected a number in {meta['unit']}")
        if not math.isfinite(value):
            raise ParameterError(f"{cls}.{f.name} = {value!r} {meta['unit']}: must be a finite number in "
                                 f"{_range_text(meta)}")
        lo, hi = meta["lo"], meta["hi"]
        below = value <= lo if meta["lo_open"] else value < lo
        above = value >= hi if meta["hi_open"] else value > hi
        if below or above:
            raise ParameterError(f"{cls}.{f.name} = {value!r} {meta['unit']}: allowed range is {_range_text(meta)}")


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
        else:
            out[f.name] = value
    return out


def _coerce(cls_name: str, key: str, hint: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ParameterError(f"{path}: expected a table of {hint.__name__} fields, got {value!r}")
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
            raise ParameterError(f"{path} = {value!r}: expected a list")
        inner = args[0] if args else Any
        return tuple(_coerce(cls_name, key, inner, v, f"{path}[{i}]") for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"{path} = {value!r}: expected true or false")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{path} = {value!r}: expected a number")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{path} = {value!r}: expected a whole number")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ParameterError(f"{path} = {value!r}: expected a string")
        return value
    if isinstance(hint, type) and hasattr(hint, "__members__"):  # Enum
        try:
            return hint(value)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in hint)  # type: ignore[attr-defined]
            raise ParameterError(f"{path} = {value!r}: allowed values are {allowed}") from None
    return value


def from_dict(cls: type[T], data: dict[str, Any], path: str = "") -> T:
    """Build a parameter dataclass from a (possibly partial) nested dictionary.

    Missing keys take the dataclass defaults; unknown keys raise
    :class:`ParameterError` naming the key and listing the allowed ones.
    """
    prefix = path or cls.__name__
    if not isinstance(data, dict):
        raise ParameterError(f"{prefix}: expected a table, got {data!r}")
    hints = _resolved_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ParameterError(
            f"{prefix}: unknown key {unknown[0]!r}; allowed keys are {', '.join(names)}"
        )
    kwargs = {k: _coerce(cls.__name__, k, hints[k], v, f"{prefix}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        if path:
            raise ParameterError(f"{path}: {exc}") from None
        raise


def tagged_from_dict(kinds: dict[str, type], data: Any, path: str) -> Any:
    """Build one of several parameter dataclasses from a TOML table with a ``kind`` key.

    ``kinds`` maps each allowed ``kind`` value to its dataclass; the other keys of the
    table are that dataclass's fields (see :func:`from_dict`).
    """
    if not isinstance(data, dict) or "kind" not in data:
        raise ParameterError(f"{path}: needs a 'kind'; allowed kinds are {', '.join(kinds)}")
    body = dict(data)
    kind = body.pop("kind")
    if kind not in kinds:
        raise ParameterError(f"{path}.kind = {kind!r}: allowed kinds are {', '.join(kinds)}")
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
