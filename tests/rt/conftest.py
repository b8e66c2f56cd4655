"""Fixtures of the runtime tests (helpers: :mod:`helpers`)."""

from __future__ import annotations

import pytest

from .helpers import start_server, stop_server


@pytest.fixture(scope="module")
def lockstep_server(tmp_path_factory):
    """A lockstep plant server with test hooks (clients send their fault rules), logging its sessions."""
    log_dir = tmp_path_factory.mktemp("hil_sessions")
    proc, port = start_server("--mode", "lockstep", "--test-hooks", log_dir=log_dir)
    yield port, log_dir
    stop_server(proc)


