"""Safe output files: never overwrite or lose a file the user already has.

Every file pneuservo writes goes through :func:`write_bytes` / :func:`write_text` /
:func:`write_json` / :func:`save_figure`, or :class:`atomic_path` for writers that need a
path (pyarrow, Matplotlib). Writes are atomic (a temporary file in the same folder, then a
hard link or :func:`os.replace`), and an existing file is only replaced when the caller
passes ``overwrite=True``.

Temporary files are named ``.<target>.<pid>.<random>.pneuservo-tmp``: a process killed
mid-write (``kill -9``) leaves one behind, and the next write of the same target removes
every such file whose process no longer runs (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["OutputExistsError", "write_bytes", "write_text", "write_json", "save_figure", "check_writable",
           "check_output_dir", "check_folder_writable", "atomic_path", "jsonable", "remove_stale_temporaries",
           "TEMP_SUFFIX"]

#: suffix of pneuservo's temporary files
TEMP_SUFFIX = ".pneuservo-tmp"


class OutputExistsError(FileExistsError):
    """The output file exists and overwriting was not asked for, or a path is not what it must be."""


def check_writable(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Return ``path`` as a Path after checking it may be written.

    Raises
    ------
    OutputExistsError
        If the file exists and ``overwrite`` is false, if it is a folder, or if its parent
        exists and is not a folder.
    """
    p = Path(path)
    if not isinstance(overwrite, bool):  # a truthy "no" must not replace a user's file
        raise OutputExistsError(f"{p}: overwrite = {overwrite!r}: expected True or False")
    if p.is_dir():
        raise OutputExistsError(f"{p} is a folder, not a file")
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p} already exists; pass overwrite (CLI: --force) to replace it")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputExistsError(f"{parent} is a file, not a folder: cannot write {p} inside it")
            break
    return p


def check_output_dir(path: str | os.PathLike) -> Path:
    """``path`` as a Path after checking it is a folder or does not exist yet (``--out``).

    Raises
    ------
    OutputExistsError
        If ``path`` (or a parent of it) exists and is not a folder.
    """
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise OutputExistsError(f"--out {p}: {q} is a file, not a folder")
            break
    return p


def check_folder_writable(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a Path after checking that files can be created in it (before a run on a rig,
    whose results would otherwise be lost at its end): an existing folder gets a probe file,
    created and removed at once; a folder still to be made needs its nearest existing parent
    writable (nothing is created outside the folder the user chose).

    Raises
    ------
    OutputExistsError
        ``path`` or a parent of it is a file, or the folder cannot be written (one line,
        naming ``option`` and the folder).
    """
    p = check_output_dir(path)
    target = next((q for q in (p, *p.parents) if q.exists()), Path("."))
    if target == p:
        try:
            fd, probe = tempfile.mkstemp(dir=p, prefix=".pneuservo-probe-", suffix=TEMP_SUFFIX)
            os.close(fd)
            os.unlink(probe)
            return p
        except OSError as exc:
            why = exc.strerror or type(exc).__name__
    elif os.access(target, os.W_OK | os.X_OK):
        return p
    else:
        why = f"{target} is not writable"
    raise OutputExistsError(f"{option} {p}: cannot write files there ({why})")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of ``path`` left by pneuservo processes that no longer run.

    Only files named ``.<name>.<pid>.<random>.pneuservo-tmp`` beside ``path`` whose ``pid``
    is not a running process are removed (never a file of a live writer, never anything
    else). Returns the removed paths.
    """
    p = Path(path)
    removed = []
    try:
        candidates = list(p.parent.glob(f".{p.name}.*{TEMP_SUFFIX}"))
    except OSError:
        return removed
    for tmp in candidates:
        middle = tmp.name[len(p.name) + 2: -len(TEMP_SUFFIX)]
        pid_text = middle.split(".", 1)[0]
        if not pid_text.isdigit() or _pid_alive(int(pid_text)):
            continue
        try:
            tmp.unlink()
            removed.append(tmp)
        except OSError:
            pass
    return removed


def _temporary(p: Path) -> tuple[int, str]:
    remove_stale_temporaries(p)
    p.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(prefix=f".{p.name}.{os.getpid()}.", suffix=TEMP_SUFFIX, dir=p.parent)


def _publish(tmp: str, p: Path, overwrite: bool) -> None:
    """Move the finished temporary file into place (atomically; never replacing unless asked)."""
    if overwrite:
        os.replace(tmp, p)
        return
    # link() fails if the target appeared meanwhile: no race can clobber a file
    try:
        os.link(tmp, p)
    except FileExistsError:
        raise OutputExistsError(f"{p} already exists; pass overwrite (CLI: --force) to replace it") from None
    except OSError:
        if p.exists():
            raise OutputExistsError(f"{p} already exists; pass overwrite (CLI: --force) to replace it") from None
        os.replace(tmp, p)  # filesystem without hard links
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes(path: str | os.PathLike, data: bytes, overwrite: bool = False) -> Path:
    """Atomically write ``data`` to ``path``; refuse to replace an existing file unless asked."""
    p = check_writable(path, overwrite)
    fd, tmp = _temporary(p)
    try:
        # mkstemp makes 0600 files; an output file gets the usual permissions (umask)
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        _publish(tmp, p, overwrite)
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
        fd, tmp = _temporary(self.path)
        os.fchmod(fd, 0o666 & ~_umask())
        os.close(fd)
        self.tmp = Path(tmp)

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                with open(self.tmp, "rb") as fh:
                    os.fsync(fh.fileno())
                _publish(str(self.tmp), self.path, self.overwrite)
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
    """Atomically save a Matplotlib figure as PNG; no silent overwrite.

    ``fig`` is a bare :class:`matplotlib.figure.Figure` (pneuservo never uses pyplot, so no
    figure is registered anywhere and nothing needs closing).
    """
    with atomic_path(path, overwrite) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return Path(path)
