"""Fixtures of the tuning tests: a real PostgreSQL server in a temporary folder, short scenarios.

The server is Debian's ``postgresql`` package (``.ci/run`` installs it), started by
:func:`pneuservo.bench.postgres.temporary_server`; where none can be started the tests that
need one skip, saying why.
"""

import dataclasses

import pytest


@pytest.fixture(scope="session")
def postgres_url():
    """URL of a PostgreSQL server started for this test session (:mod:`pneuservo.bench.postgres`)."""
    from pneuservo.bench.postgres import ServerUnavailable, temporary_server

    try:
        server = temporary_server()
        url = server.__enter__()
    except ServerUnavailable as exc:
        pytest.skip(f"no PostgreSQL server here: {exc}")
    try:
        yield url
    finally:
        server.__exit__(None, None, None)


@pytest.fixture(scope="session")
def short_scenario():
    """The 1 Hz sine of ``position_adaptive``, 3 s long (metrics over the last 1.5 s): cheap trials."""
    from pneuservo.sim.scenario import builtin_scenario

    return dataclasses.replace(builtin_scenario("position_adaptive"), name="short_sine", duration=3.0,
                               metrics_start=1.5)
