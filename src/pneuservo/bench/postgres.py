"""A throwaway PostgreSQL server in a temporary folder, for the tests and benchmarks of shared studies.

Debian's ``postgresql`` package provides the server binaries (``/usr/lib/postgresql/N/bin``;
``.ci/run`` installs it). :func:`temporary_server` runs ``initdb`` with trust authentication,
starts the server on a free port of 127.0.0.1 and yields its URL; the server is stopped and the
folder removed afterwards. As root the server runs as the package's ``postgres`` user
(PostgreSQL refuses to run as root).
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator

__all__ = ["ServerUnavailable", "temporary_server"]


class ServerUnavailable(RuntimeError):
    """No server could be started here (the message says why)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def temporary_server() -> Iterator[str]:
    """``postgresql://pneuservo@127.0.0.1:PORT/postgres`` of a server that lives for the ``with`` block.

    Raises
    ------
    ServerUnavailable
        No server binaries, no driver, no ``postgres`` user as root, or the server did not start.
    """
    import importlib.util
    import pwd

    if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is None:
        raise ServerUnavailable("no PostgreSQL driver (pip install 'pneuservo[postgresql]')")
    initdbs = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if not initdbs:
        raise ServerUnavailable("no PostgreSQL server binaries (/usr/lib/postgresql/*/bin; Debian package postgresql, "
                                "which .ci/run installs)")
    bindir = os.path.dirname(initdbs[-1])
    prefix: list[str] = []
    root = tempfile.mkdtemp(prefix="pneuservo-pg-")
    try:
        if os.geteuid() == 0:
            try:
                pg = pwd.getpwnam("postgres")
            except KeyError:
                raise ServerUnavailable("running as root and no 'postgres' user to run the server as") from None
            os.chown(root, pg.pw_uid, pg.pw_gid)
            os.chmod(root, 0o700)
            prefix = ["runuser", "-u", "postgres", "--"]
        data, port = os.path.join(root, "data"), _free_port()

        def run(*args: str) -> subprocess.CompletedProcess:
            return subprocess.run([*prefix, *args], capture_output=True, text=True, timeout=120)

        res = run(os.path.join(bindir, "initdb"), "-D", data, "-A", "trust", "-U", "pneuservo", "--no-sync")
        if res.returncode != 0:
            raise ServerUnavailable(f"initdb failed: {(res.stderr.strip() or str(res.returncode)).splitlines()[-1]}")
        opts = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=50"
        res = run(os.path.join(bindir, "pg_ctl"), "-D", data, "-o", opts, "-l", os.path.join(root, "server.log"),
                  "-w", "-t", "60", "start")
        if res.returncode != 0:
            raise ServerUnavailable(f"the server did not start: {(res.stderr.strip() or res.stdout.strip())[:200]}")
        try:
            yield f"postgresql://pneuservo@127.0.0.1:{port}/postgres"
        finally:
            run(os.path.join(bindir, "pg_ctl"), "-D", data, "-m", "immediate", "-w", "stop")
    finally:
        shutil.rmtree(root, ignore_errors=True)
