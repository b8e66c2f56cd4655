"""Fixtures of the view's tests: their own feed key file, a short simulated result and a short runtime log."""

from __future__ import annotations

import os

import pytest

from pneuservo.sim.scenario import Calibration, builtin_scenario


@pytest.fixture(scope="session", autouse=True)
def feed_key_file(tmp_path_factory):
    """The tests' own feed key (a fresh file, made by the first run or view): never the user's, inherited by every
    process the tests start."""
    from pneuservo.rt.feed import KEY_FILE_ENV

    path = tmp_path_factory.mktemp("feedkey") / "feed.key"
    before = os.environ.get(KEY_FILE_ENV)
    os.environ[KEY_FILE_ENV] = str(path)
    yield path
    if before is None:
        os.environ.pop(KEY_FILE_ENV, None)
    else:
        os.environ[KEY_FILE_ENV] = before


@pytest.fixture(scope="session")
def logs(tmp_path_factory, feed_key_file):
    """A folder with a simulated result (``sim/position_short.parquet``) and a runtime log (``rt/…``) of 0.5 s each."""
    from pneuservo.rt.config import IoConfig
    from pneuservo.rt.session import RunOutput, play
    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare

    root = tmp_path_factory.mktemp("logs")
    sc = builtin_scenario("position_adaptive").replace(name="position_short", duration=0.5, metrics_start=0.25,
                                                       calibration=Calibration.NONE)
    (root / "sim").mkdir()
    run(prepare(sc)).save(root / "sim" / "position_short.parquet")
    play(prepare(sc, io=IoConfig()), RunOutput(dir=root / "rt", install_signals=False))
    return root
