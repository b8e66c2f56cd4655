"""Safe output files: never overwrite or lose a file the user already has.

Every file pneuservo writes goes through :func:`write_bytes` / :func:`write_text` /
:func:`write_json` / :func:`save_figure`, or :class:`atomic_path` for writers that need a
path (pyarrow, Matplotlib). Writes are atomic (a temporary file in the same folder, then a
hard link or :func:`os.replace`), and an existing file is only replaced when the caller
passes ``overwrite=True``.

Temporary files are named ``.<target>.<pid>.<random>.pneuservo-tmp``: a process killed
mid-write (``kill -9``) leaves one behind, and the next write of the same target removes
every such file whose process no longer runs (:func:`remove_stale_temporaries`).

A command's set of output files is whole or absent (:class:`output_set`): its files are
written into ``.pneuservo-partial-<command>-<pid>`` inside the output folder and moved into
place together at the end. A run killed while writing leaves only that folder (its name
says what it is); the next command writing to the folder removes it, or, if the run was
killed while moving the finished files, moves the rest (:func:`recover_partial_sets`).

Generated parts of a hand-written Markdown file (the README's result and speed tables) sit between
``<!-- TAG:NAME:begin -->`` and ``<!-- TAG:NAME:end -->`` markers: :func:`marked_block` reads one,
:func:`replace_marked_blocks` replaces them in a text and :func:`write_marked_blocks` in a file (atomically,
nothing outside the blocks changed).
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

from .params import ParameterError, check_flag

__all__ = ["OutputExistsError", "write_bytes", "write_text", "write_json", "save_figure", "check_writable",
           "check_output_dir", "check_folder_writable", "atomic_path", "jsonable", "remove_stale_temporaries",
           "TEMP_SUFFIX", "PARTIAL_PREFIX", "output_set", "recover_partial_sets", "marked_block",
           "replace_marked_blocks", "check_marked_blocks", "write_marked_blocks", "remove_empty_folders",
           "REPLACE_HINT"]

#: suffix of pneuservo's temporary files
TEMP_SUFFIX = ".pneuservo-tmp"
#: prefix of the folder a command writes its output set into before moving it into place
PARTIAL_PREFIX = ".pneuservo-partial-"
# written into a partial set's folder once every file is complete, before the first is moved
_PUBLISHING = ".publishing.json"
# the partial folders this process is writing (never a stale one, whatever its pid says)
_ACTIVE_SETS: set[str] = set()


class OutputExistsError(FileExistsError):
    """The output file exists and overwriting was not asked for, or a path is not what it must be."""


#: how the message of an existing output says to replace it: the library's argument; the CLI says ``--force``
#: instead (cli/_common.py, ``user_errors``)
REPLACE_HINT = "pass overwrite=True to replace it"


def _check_overwrite(where: str | os.PathLike, overwrite: object) -> None:
    """``overwrite`` is True or False (a truthy ``"no"`` must not replace a user's file); else OutputExistsError."""
    try:
        check_flag("overwrite", overwrite)
    except ParameterError as exc:
        raise OutputExistsError(f"{where}: {exc}") from None


def check_writable(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Return ``path`` as a Path after checking it may be written.

    Raises
    ------
    OutputExistsError
        If the file exists and ``overwrite`` is false, if it is a folder, or if its parent
        exists and is not a folder.
    """
    p = Path(path)
    _check_overwrite(p, overwrite)
    if p.is_dir():
        raise OutputExistsError(f"{p} is a folder, not a file")
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p} already exists; {REPLACE_HINT}")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputExistsError(f"{parent} is a file, not a folder: cannot write {p} inside it")
            break
    return p


def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a Path after checking it is a folder or does not exist yet (``option``, for the message).

    Raises
    ------
    OutputExistsError
        If ``path`` (or a parent of it) exists and is not a folder.
    """
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise OutputExistsError(f"{option} {p}: {q} is a file, not a folder")
            break
    return p


def remove_empty_folders(folders: list[Path]) -> None:
    """Remove ``folders`` (deepest first), those a command made for files it then did not write: a folder with
    anything in it stays (the user's, or another output's)."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            pass


def check_folder_writable(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a Path after checking that files can be created in it (before a run on a rig,
    whose results would otherwise be lost at its end): the folder gets a probe file, created and
    removed at once; a folder still to be made is made for it (with its missing parents, the
    folders of the path the user chose) and removed again.

    Raises
    ------
    OutputExistsError
        ``path`` or a parent of it is a file, or the folder cannot be written (one line,
        naming ``option`` and the folder).
    """
    p = check_output_dir(path, option)
    # the folders still to be made, nearest the existing parent first: made for the probe and removed after it
    # (permission bits do not say it: /proc is "writable" for root)
    missing = [q for q in reversed((p, *p.parents)) if not q.exists()]
    made: list[Path] = []
    try:
        for q in missing:
            try:
                q.mkdir()
            except FileExistsError:
                if q.is_dir():  # made meanwhile (another run, or a path through ``..``): not ours to remove
                    continue
                if q.is_symlink():
                    raise OSError(errno.EEXIST, "a symbolic link to nothing", str(q)) from None
                raise
            made.append(q)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".pneuservo-probe-", suffix=TEMP_SUFFIX)
        os.close(fd)
        os.unlink(probe)
        return p
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        if exc.filename is not None and Path(exc.filename) in missing and Path(exc.filename) != p:
            why = f"{exc.filename}: {why}"  # the folder on the way that could not be made (not the probe's name)
    finally:
        remove_empty_folders(made[::-1])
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
    try:
        return tempfile.mkstemp(prefix=f".{p.name}.{os.getpid()}.", suffix=TEMP_SUFFIX, dir=p.parent)
    except OSError as exc:  # the error names the file the user asked for, not the temporary one beside it
        raise type(exc)(exc.errno, f"cannot write {p.name} in {p.parent} ({exc.strerror})", str(p)) from None


def _publish(tmp: str, p: Path, overwrite: bool) -> None:
    """Move the finished temporary file into place (atomically; never replacing unless asked)."""
    if overwrite:
        os.replace(tmp, p)
        return
    # link() fails if the target appeared meanwhile: no race can clobber a file
    try:
        os.link(tmp, p)
    except FileExistsError:
        raise OutputExistsError(f"{p} already exists; {REPLACE_HINT}") from None
    except OSError:
        if p.exists():
            raise OutputExistsError(f"{p} already exists; {REPLACE_HINT}") from None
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


def _stale_set_pid(folder: Path) -> int | None:
    """The pid of a partial set's folder ``.pneuservo-partial-<command>-<pid>``, or None if not one."""
    name = folder.name
    if not name.startswith(PARTIAL_PREFIX) or not folder.is_dir():
        return None
    pid = name.rsplit("-", 1)[-1]
    return int(pid) if pid.isdigit() else None


def _move_set(stage: Path, out: Path, overwrite: bool) -> list[Path]:
    """Move every file of ``stage`` (a partial set's folder) to the same place under ``out``."""
    moved = []
    for src in sorted(q for q in stage.rglob("*") if q.is_file() and q.name != _PUBLISHING):
        dst = out / src.relative_to(stage)
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.exists() and os.path.samefile(src, dst):  # linked into place, killed before the unlink
            src.unlink()
        else:
            _publish(str(src), dst, overwrite)
        moved.append(dst)
    return moved


def _remove_tree(folder: Path) -> None:
    import shutil

    shutil.rmtree(folder, ignore_errors=True)


def recover_partial_sets(out: str | os.PathLike) -> list[Path]:
    """Deal with what killed pneuservo processes left in the folder ``out``: the partial set
    folders of processes that no longer run (removed, or, when the process was killed while
    moving its finished files, the rest moved into place) and their temporary files. Returns the
    folders dealt with."""
    import json

    p = Path(out)
    done: list[Path] = []
    try:
        entries = list(p.iterdir())
    except OSError:
        return done
    for entry in entries:
        pid = _stale_set_pid(entry)
        if pid is not None and str(entry.resolve()) not in _ACTIVE_SETS and (pid == os.getpid()
                                                                             or not _pid_alive(pid)):
            marker = entry / _PUBLISHING
            if marker.is_file():  # every file was complete: finish the move
                try:
                    overwrite = bool(json.loads(marker.read_text()).get("overwrite", False))
                    _move_set(entry, p, overwrite)
                except (OSError, ValueError, OutputExistsError):
                    continue  # a file there now: leave the folder for the user to see
            _remove_tree(entry)
            done.append(entry)
        elif entry.name.startswith(".") and entry.name.endswith(TEMP_SUFFIX):
            # .<target>.<pid>.<random>.pneuservo-tmp of a writer killed mid-write
            parts = entry.name[1:-len(TEMP_SUFFIX)].rsplit(".", 2)
            if len(parts) == 3 and parts[1].isdigit() and not _pid_alive(int(parts[1])):
                try:
                    entry.unlink()
                except OSError:
                    pass
    return done


class output_set:
    """The files of one command, whole or absent: written into a partial folder, moved into place at the end.

    ::

        with output_set(out, "simulate", overwrite) as outputs:
            save_figure(fig, outputs.folder / "run.png", overwrite)
        # out/run.png now exists; outputs.final(path) maps a written path to its place in out

    On entering, what killed runs left in ``out`` is dealt with (:func:`recover_partial_sets`)
    and ``out`` is made; the files go into ``out/.pneuservo-partial-<command>-<pid>/``. On a
    normal exit they are moved into ``out`` (an existing file is replaced only with
    ``overwrite``); on an exception (or a signal) the partial folder is removed, and ``out``
    too if this set made it and it is empty. A kill while moving is finished by the next set
    written to ``out``.
    """

    def __init__(self, out: str | os.PathLike, command: str, overwrite: bool = False):
        _check_overwrite(out, overwrite)
        self.out = check_output_dir(out)
        self.command = command
        self.overwrite = overwrite
        self.folder = self.out / f"{PARTIAL_PREFIX}{command}-{os.getpid()}"
        self.moved: list[Path] = []
        self._made_out = False

    def final(self, path: str | os.PathLike) -> Path:
        """Where ``path``, written into :attr:`folder`, is once the set is in place."""
        return self.out / Path(path).relative_to(self.folder)

    def __enter__(self) -> "output_set":
        self._made_out = not self.out.exists()
        self.out.mkdir(parents=True, exist_ok=True)
        recover_partial_sets(self.out)
        _remove_tree(self.folder)
        self.folder.mkdir()
        _ACTIVE_SETS.add(str(self.folder.resolve()))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        import json

        try:
            if exc_type is None:
                marker = self.folder / _PUBLISHING
                with open(marker, "w") as fh:
                    json.dump({"command": self.command, "overwrite": self.overwrite}, fh)
                    fh.flush()
                    os.fsync(fh.fileno())
                self.moved = _move_set(self.folder, self.out, self.overwrite)
        finally:
            _ACTIVE_SETS.discard(str(self.folder.resolve()))
            _remove_tree(self.folder)
            if exc_type is not None and self._made_out:
                try:
                    self.out.rmdir()  # only if empty
                except OSError:
                    pass


def _block_markers(tag: str, name: str) -> tuple[str, str]:
    return f"<!-- {tag}:{name}:begin -->", f"<!-- {tag}:{name}:end -->"


def marked_block(text: str, tag: str, name: str, where: str = "README") -> str:
    """The text between ``<!-- TAG:NAME:begin -->`` and ``<!-- TAG:NAME:end -->`` in ``text`` (without the
    newlines next to the markers); :class:`~pneuservo.params.ParameterError` naming ``where`` unless the text has
    exactly one such block, begin before end."""
    from .params import ParameterError

    begin, end = _block_markers(tag, name)
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ParameterError(f"{where}: needs exactly one {begin} … {end} block")
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n")


def replace_marked_blocks(text: str, tag: str, blocks: dict[str, str], where: str = "README") -> str:
    """``text`` with the body of each block ``<!-- TAG:NAME:begin/end -->`` replaced by ``blocks[NAME]``; the
    markers and everything outside them unchanged."""
    for name, body in blocks.items():
        begin, end = _block_markers(tag, name)
        marked_block(text, tag, name, where)  # exactly one, well formed
        before, rest = text.split(begin, 1)
        after = rest.split(end, 1)[1]
        text = f"{before}{begin}\n{body}\n{end}{after}"
    return text


def check_marked_blocks(path: str | os.PathLike, tag: str, names, option: str = "--readme") -> str:
    """The UTF-8 text of ``path`` once it is a file with exactly one ``TAG:NAME`` block for each of ``names``
    (before a long run that will write them); else :class:`~pneuservo.params.ParameterError`: one line naming
    ``option`` and the file."""
    from .params import ParameterError

    p = Path(path)
    if p.is_dir():
        raise ParameterError(f"{option} {p}: a folder, not a Markdown file")
    if not p.is_file():
        raise ParameterError(f"{option} {p}: no such file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{option} {p}: cannot read it as UTF-8 text ({exc.__class__.__name__})") from None
    for name in names:
        marked_block(text, tag, name, f"{option} {p}")
    return text


def write_marked_blocks(path: str | os.PathLike, tag: str, blocks: dict[str, str], option: str = "--readme") -> Path:
    """Replace the ``TAG:NAME`` blocks of the file ``path`` with ``blocks`` (NAME → Markdown): the file is
    rewritten atomically (:func:`write_text`), with nothing outside the blocks changed; a block it lacks is a
    :class:`~pneuservo.params.ParameterError` and the file is left as it was."""
    text = check_marked_blocks(path, tag, blocks, option)
    return write_text(path, replace_marked_blocks(text, tag, blocks, f"{option} {path}"), overwrite=True)
