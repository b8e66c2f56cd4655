"""Where a study's trials are kept: opening a storage (journal file, RDB URL, memory), checking one
read-only before Optuna may write to it, the journal's own lock, and a Dask scheduler's address.

A journal file is checked line by line before it is opened (:func:`check_journal`): a file that
is not an Optuna journal (another file given by mistake, a device, a FIFO) is refused with
nothing written to it, and a last line cut short by a kill is named. The journal's lock holds its
owner (``host:pid``, :func:`process_owner`): a lock left by a dead process is broken at once.
:mod:`pneuservo.tuning.study` runs studies on these storages.
"""

from __future__ import annotations

import os
import socket
import time
from typing import Any

from ..params import ParameterError

__all__ = ["open_storage", "check_storage", "check_journal", "check_scheduler", "remove_unused_journal",
           "process_owner", "owner_alive", "MAX_JOURNAL_LINE"]

#: the longest line a journal file may hold, bytes (a trial's record is a few kB; a file without
#: line breaks, a device or an image is refused before it fills the memory)
MAX_JOURNAL_LINE = 64 * 2**20


def process_owner() -> str:
    """This process as a trial's or lock's owner: ``host:pid``."""
    return f"{socket.gethostname()}:{os.getpid()}"


def owner_alive(owner: str) -> bool:
    """Whether ``owner`` (``host:pid``) still runs; an owner on another machine counts as alive (it decides)."""
    host, _, pid = owner.rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return True  # another machine's trial: its owner decides
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def open_storage(spec: str | None) -> Any:
    """An Optuna storage for ``spec``: None (memory), an RDB URL, or a journal file path.

    Raises
    ------
    ParameterError
        The URL's server cannot be reached, the database driver is missing, or the file
        cannot be written (the message names it).
    """
    import optuna

    if spec is None:
        return optuna.storages.InMemoryStorage()
    if "://" in spec:
        scheme, rest = spec.split("://", 1)
        url = spec
        if scheme in ("postgresql", "postgres"):  # the driver that is installed (SQLAlchemy's default differs by version)
            url = f"postgresql+{_postgres_driver()}://{rest}"
        kwargs = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 5} if scheme.startswith("postgres") else {}}
        try:
            for attempt in range(4):
                try:
                    return optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
                except Exception as exc:  # noqa: BLE001 - two processes creating the tables at once: one wins, retry
                    if attempt == 3 or not any(w in str(exc) for w in ("UniqueViolation", "already exists",
                                                                        "duplicate key")):
                        raise
                    time.sleep(0.2 * (attempt + 1))
        except ModuleNotFoundError as exc:
            raise ParameterError(f"--storage {_redacted(spec)}: the database driver {exc.name!r} is not installed "
                                 "(for PostgreSQL: pip install 'pneuservo[postgresql]')") from None
        except Exception as exc:  # noqa: BLE001 - SQLAlchemy raises many types; the user needs one line
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ParameterError(f"--storage {_redacted(spec)}: cannot use the database ({first})") from None
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    path = os.path.abspath(spec)
    folder = os.path.dirname(path)
    if os.path.isdir(path):
        raise ParameterError(f"--storage {spec}: is a folder; give a journal file name (e.g. {spec}/study.log)")
    if not os.path.isdir(folder):
        raise ParameterError(f"--storage {spec}: the folder {folder} does not exist")
    check_journal(spec)
    try:
        return JournalStorage(JournalFileBackend(path, lock_obj=_OwnedLock(path)))
    except OSError as exc:
        raise ParameterError(f"--storage {spec}: cannot write the journal ({exc.strerror})") from None


class _OwnedLock:
    """The journal's lock file (``FILE.lock``, the name Optuna's own locks use, so both exclude each other),
    holding ``host:pid`` of its holder: a lock left by a process that no longer runs on this host (a
    ``kill -9`` while it appended) is broken at once instead of after Optuna's 30 s grace period. A lock
    whose holder is unknown (Optuna's symbolic link, another host's) is broken after that grace period,
    as Optuna does."""

    GRACE = 30.0

    def __init__(self, path: str) -> None:
        self._lock_file = path + ".lock"

    def acquire(self) -> bool:
        import uuid

        from ..files import TEMP_SUFFIX, remove_stale_temporaries

        folder, name = os.path.split(self._lock_file)
        remove_stale_temporaries(self._lock_file)
        sleep, seen_mtime, since = 0.001, None, time.monotonic()
        while True:
            tmp = os.path.join(folder, f".{name}.{os.getpid()}.{uuid.uuid4().hex[:8]}{TEMP_SUFFIX}")
            with open(tmp, "w") as fh:
                fh.write(process_owner())
            try:
                os.link(tmp, self._lock_file)  # atomic: the lock appears with its owner written
                return True
            except FileExistsError:
                pass
            finally:
                os.unlink(tmp)
            holder = self._holder()
            if holder is not None and not owner_alive(holder):
                self._break(holder)
                continue
            try:
                mtime = os.lstat(self._lock_file).st_mtime
            except OSError:
                continue
            if mtime != seen_mtime:
                seen_mtime, since = mtime, time.monotonic()
            elif time.monotonic() - since > self.GRACE:
                self._break(holder)
                continue
            self._wait(sleep)
            sleep = min(2 * sleep, 0.5)

    @staticmethod
    def _wait(seconds: float) -> None:
        """Wait for the holder (a method of its own: the tests check a dead holder's lock is broken without one)."""
        time.sleep(seconds)

    def _holder(self) -> str | None:
        """``host:pid`` written in the lock, or None (a symbolic link, empty or unreadable)."""
        if os.path.islink(self._lock_file):
            return None
        try:
            with open(self._lock_file) as fh:
                text = fh.read(300).strip()
        except OSError:
            return None
        return text if ":" in text else None

    def _break(self, holder: str | None) -> None:
        """Move the lock of ``holder`` away; put it back if another process took the lock meanwhile."""
        import uuid

        aside = f"{self._lock_file}.{uuid.uuid4().hex[:8]}.broken"
        try:
            os.rename(self._lock_file, aside)
        except OSError:
            return
        now = None
        if not os.path.islink(aside):
            try:
                with open(aside) as fh:
                    now = fh.read(300).strip() or None
            except OSError:
                pass
        if now != holder:  # not the lock we judged: give it back
            try:
                os.link(aside, self._lock_file, follow_symlinks=False)
            except OSError:
                pass
        os.unlink(aside)

    def release(self) -> None:
        import uuid

        aside = f"{self._lock_file}.{uuid.uuid4().hex[:8]}.release"
        os.rename(self._lock_file, aside)
        os.unlink(aside)


def check_storage(spec: str) -> None:
    """Fail now, writing nothing, if ``spec`` cannot hold a study: the database is reachable (it is
    opened), or the journal's folder exists, the path is not a folder and an existing file is an
    Optuna journal (:func:`check_journal`, read only)."""
    if "://" in spec:
        open_storage(spec)
        return
    path = os.path.abspath(spec)
    if os.path.isdir(path):
        raise ParameterError(f"--storage {spec}: is a folder; give a journal file name (e.g. {spec}/study.log)")
    if not os.path.isdir(os.path.dirname(path)):
        raise ParameterError(f"--storage {spec}: the folder {os.path.dirname(path)} does not exist")
    check_journal(spec)


def check_journal(spec: str) -> None:
    """Fail, reading only, unless the file ``spec`` is absent, empty or an Optuna journal: a regular
    file (not a FIFO or device), every line a complete JSON record with an ``op_code`` and a
    ``worker_id``, the first one creating a study. Optuna appends to the file it opens; a file that is
    anything else (a TOML file, an image, a journal whose last line was cut short) is never touched.
    """
    import json
    import stat

    try:
        st = os.stat(spec)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise ParameterError(f"--storage {spec}: cannot read it ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ParameterError(f"--storage {spec}: is a folder; give a journal file name (e.g. {spec}/study.log)")
    if not stat.S_ISREG(st.st_mode):
        raise ParameterError(f"--storage {spec}: is not a regular file (a device, FIFO or socket); give a journal "
                             "file name")
    if not os.access(spec, os.R_OK | os.W_OK):
        raise ParameterError(f"--storage {spec}: the journal cannot be read and written (permissions)")
    not_journal = ("is not an Optuna journal ({why}); give the study.log of a pneuservo tune run, or a new file "
                   "name (nothing was written to it)")
    try:
        with open(spec, "rb") as fh:
            number = 0
            while True:
                line = fh.readline(MAX_JOURNAL_LINE + 1)
                if not line:
                    return
                number += 1
                if len(line) > MAX_JOURNAL_LINE:
                    raise ParameterError(f"--storage {spec}: " + not_journal.format(
                        why=f"line {number} is longer than {MAX_JOURNAL_LINE // 2**20} MiB"))
                if not line.endswith(b"\n"):
                    raise ParameterError(f"--storage {spec}: line {number}, the last, is cut short (a run killed while "
                                         "writing it?); remove that line to resume the study, or give a new file "
                                         "name (nothing was written to it)")
                try:
                    record = json.loads(line)
                except (UnicodeDecodeError, ValueError):
                    raise ParameterError(f"--storage {spec}: " + not_journal.format(
                        why=f"line {number} is not a JSON record")) from None
                op = record.get("op_code") if isinstance(record, dict) else None
                if isinstance(op, bool) or not isinstance(op, int) or "worker_id" not in record:
                    raise ParameterError(f"--storage {spec}: " + not_journal.format(
                        why=f"line {number} has no op_code and worker_id"))
                if number == 1 and op != 0:
                    raise ParameterError(f"--storage {spec}: " + not_journal.format(
                        why="its first record does not create a study"))
    except OSError as exc:
        raise ParameterError(f"--storage {spec}: cannot read it ({exc.strerror})") from None


def remove_unused_journal(spec: str) -> bool:
    """Remove the journal file ``spec`` (and a lock left beside it) if it holds no trial: a study refused
    before its first trial leaves no file behind. True if it was removed."""
    import json

    try:
        with open(spec, "rb") as fh:
            for line in fh:
                try:
                    if json.loads(line).get("op_code") == 4:  # JournalOperation.CREATE_TRIAL
                        return False
                except (ValueError, AttributeError):
                    return False
    except OSError:
        return False
    for path in (spec, spec + ".lock"):
        try:
            os.unlink(path)
        except OSError:
            pass
    return True


#: the schemes of a Dask scheduler address (``distributed.comm``)
_SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def check_scheduler(address: str, timeout: float = 5.0) -> None:
    """Fail, writing nothing, unless ``address`` is a Dask scheduler address (``tcp://HOST:PORT``, or
    ``tls``, ``ws``, ``wss``, ``ucx``; a bare ``HOST:PORT`` is ``tcp``), Dask distributed is installed
    and a Dask peer answers there within ``timeout`` s (its handshake: a port that accepts the
    connection and says nothing is refused too)."""
    import asyncio
    import importlib.util
    from urllib.parse import urlsplit

    expected = "expected SCHEME://HOST:PORT, e.g. tcp://127.0.0.1:8786, SCHEME one of " + ", ".join(_SCHEDULER_SCHEMES)
    text = address.strip() if isinstance(address, str) else ""
    if "://" not in text:
        text = "tcp://" + text
    try:
        parts = urlsplit(text)
        host, port = parts.hostname, parts.port
    except ValueError:
        parts, host, port = None, None, None
    if (parts is None or parts.scheme not in _SCHEDULER_SCHEMES or not host or port is None or not 1 <= port <= 65535
            or parts.path not in ("", "/") or parts.query or parts.fragment):
        raise ParameterError(f"--scheduler {address!r}: not a scheduler address; {expected}, PORT in [1, 65535]")
    if importlib.util.find_spec("distributed") is None:
        raise ParameterError("--backend dask needs Dask distributed: pip install 'pneuservo[distributed]'")
    from distributed.comm import connect

    async def probe() -> None:
        comm = await asyncio.wait_for(connect(text, timeout=timeout), timeout + 1.0)
        await comm.close()

    try:
        asyncio.run(probe())
    except (OSError, asyncio.TimeoutError, ValueError) as exc:
        why = "no answer" if isinstance(exc, asyncio.TimeoutError) or not str(exc) else str(exc).splitlines()[0]
        raise ParameterError(f"--scheduler {address}: cannot reach a Dask scheduler there within {timeout:g} s "
                             f"({why}); start one (`dask scheduler`) or give its address") from None


def _postgres_driver() -> str:
    """``psycopg`` (3) if installed, else ``psycopg2``, else an error saying what to install."""
    import importlib.util

    for name in ("psycopg", "psycopg2"):
        if importlib.util.find_spec(name) is not None:
            return name
    raise ParameterError("--storage postgresql://…: no PostgreSQL driver is installed "
                         "(pip install 'pneuservo[postgresql]')")


def _redacted(url: str) -> str:
    """The URL without its password (messages are printed and logged)."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        creds, host = rest.rsplit("@", 1)
        user = creds.split(":", 1)[0]
        return f"{scheme}://{user}:***@{host}" if ":" in creds else url
    return url
