"""Fixtures of the view's tests: a short simulated result and a short runtime log, made once per session."""

from __future__ import annotations

import pytest

from pneuservo.sim.scenario import Calibration, builtin_scenario


@pytest.fixture(scope="session")
def logs(tmp_path_factory):
    """A folder with a simulated result (``sim/position_short.parquet``) and a runtime log (``rt/…``) of 0.5 s each."""
    from pneuservo.rt.config import IoConfig
    from pneuservo.rt.session import run_on_rig
    from pneuservo.sim.run import run_scenario

    root = tmp_path_factory.mktemp("logs")
    sc = builtin_scenario("position_adaptive").replace(name="position_short", duration=0.5, metrics_start=0.25,
                                                       calibration=Calibration.NONE)
    (root / "sim").mkdir()
    run_scenario(sc).save(root / "sim" / "position_short.parquet")
    run_on_rig(sc, IoConfig(), None, root / "rt", install_signals=False)
    return root
