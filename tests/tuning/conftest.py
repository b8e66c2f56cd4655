"""Fixtures of the tuning tests: a real PostgreSQL server in a temporary folder, short scenarios.

The server is Debian's ``postgresql`` package (``.ci/run`` installs it): ``initdb`` a cluster
in a temporary folder, start it on a free port of 127.0.0.1 with trust authentication, drop it
at the end. As root the cluster runs as the package's ``postgres`` user (PostgreSQL refuses to
run as root). Where no server binaries exist the tests that need one skip, saying why.
"""

import dataclasses
import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def postgres_url():
    """``postgresql://pneuservo@127.0.0.1:PORT/postgres`` of a server started for this test session."""
    pytest.importorskip("psycopg", reason="psycopg (pip install 'pneuservo[postgresql]') is not installed")
    initdbs = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if not initdbs:
        pytest.skip("no PostgreSQL server binaries (/usr/lib/postgresql/*/bin; Debian package postgresql, "
                    "which .ci/run installs)")
    bindir = os.path.dirname(initdbs[-1])
    prefix: list[str] = []
    root = tempfile.mkdtemp(prefix="pneuservo-pg-")
    if os.geteuid() == 0:
        try:
            pg = pwd.getpwnam("postgres")
        except KeyError:
            shutil.rmtree(root, ignore_errors=True)
            pytest.skip("running as root and no 'postgres' user to run the server as")
        os.chown(root, pg.pw_uid, pg.pw_gid)
        os.chmod(root, 0o700)
        prefix = ["runuser", "-u", "postgres", "--"]
    data = os.path.join(root, "data")
    port = _free_port()
    log = os.path.join(root, "server.log")

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([*prefix, *args], capture_output=True, text=True, timeout=120)

    res = run(os.path.join(bindir, "initdb"), "-D", data, "-A", "trust", "-U", "pneuservo", "--no-sync")
    if res.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f"initdb failed: {res.stderr.strip().splitlines()[-1] if res.stderr.strip() else res.returncode}")
    opts = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=50"
    res = run(os.path.join(bindir, "pg_ctl"), "-D", data, "-o", opts, "-l", log, "-w", "-t", "60", "start")
    if res.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f"the PostgreSQL server did not start: {res.stderr.strip() or res.stdout.strip()}")
    try:
        yield f"postgresql://pneuservo@127.0.0.1:{port}/postgres"
    finally:
        run(os.path.join(bindir, "pg_ctl"), "-D", data, "-m", "immediate", "-w", "stop")
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def short_scenario():
    """The 1 Hz sine of ``position_adaptive``, 3 s long (metrics over the last 1.5 s): cheap trials."""
    from pneuservo.sim.scenario import builtin_scenario

    return dataclasses.replace(builtin_scenario("position_adaptive"), name="short_sine", duration=3.0,
                               metrics_start=1.5)
