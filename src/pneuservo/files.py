"""Safe output files: never overwrite or lose a file the user already has.

Every file pneuservo writes goes through :func:`write_bytes` / :func:`write_text`
(or :func:`claim_path` for writers that need a path, such as Matplotlib). Writes are
atomic (a temporary file in the same folder, then :func:`os.replace`), and an existing
file is only replaced when the caller passes ``overwrite=True``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["OutputExistsError", "write_bytes", "write_text", "write_json", "save_figure", "check_writable", "atomic_path",
           "jsonable"]


class OutputExistsError(FileExistsError):
    """The output file exists and overwriting was not asked for."""


def check_writable(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Return ``path`` as a Path after checking it may be written.

    Raises
    ------
    OutputExistsError
        If the file exists and ``overwrite`` is false.
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p} already exists; pass overwrite (CLI: --force) to replace it")
    if p.exists() and p.is_dir():
        raise OutputExistsError(f"{p} is a directory, not a file")
    return p


def write_bytes(path: str | os.PathLike, data: bytes, overwrite: bool = False) -> Path:
    """Atomically write ``data`` to ``path``; refuse to replace an existing file unless asked."""
    p = check_writable(path, overwrite)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        # mkstemp makes 0600 files; an output file gets the usual permissions (umask)
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if not overwrite:
            # link() fails if the target appeared meanwhile: no race can clobber a file
            try:
                os.link(tmp, p)
            except FileExistsError:
                raise OutputExistsError(f"{p} already exists; pass overwrite (CLI: --force) to replace it") from None
            except OSError:
                os.replace(tmp, p)  # filesystem without hard links
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        else:
            os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | os.PathLike, text: str, overwrite: bool = False) -> Path:
    """Atomically write UTF-8 text; see :func:`write_bytes`."""
    return write_bytes(path, text.encode("utf-8"), overwrite)


class atomic_path:
    """Context manager giving a temporary path to write to, moved into place on success.

    For writers that want a file name (``fig.savefig``, ``pyarrow.parquet.write_table``)::

        with atomic_path(out / "fig.png", overwrite) as tmp:
            fig.savefig(tmp)
    """

    def __init__(self, path: str | os.PathLike, overwrite: bool = False):
        self.path = check_writable(path, overwrite)
        self.overwrite = overwrite
        self.path.parent.mkdir(parents=True, exist_ok=True)
        suffix = self.path.suffix
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=f".tmp{suffix}", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                write_bytes(self.path, self.tmp.read_bytes(), self.overwrite)
        finally:
            if self.tmp.exists():
                self.tmp.unlink()


def jsonable(obj):
    """``obj`` with NumPy scalars made plain and non-finite floats made ``None`` (strict JSON)."""
    import math

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # numpy scalar
        return jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike, obj, overwrite: bool = False, indent: int = 2) -> Path:
    """Atomically write ``obj`` as strict JSON (see :func:`jsonable`); no silent overwrite."""
    import json

    return write_text(path, json.dumps(jsonable(obj), indent=indent), overwrite)


def save_figure(fig, path: str | os.PathLike, overwrite: bool = False, dpi: int = 110) -> Path:
    """Atomically save a Matplotlib figure as PNG and close it; no silent overwrite."""
    import matplotlib.pyplot as plt

    with atomic_path(path, overwrite) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return Path(path)
