"""Shared fixtures for the plant tests."""

import pytest

from pneuservo.plant import Rig, default_rig


@pytest.fixture(scope="session")
def rig_params():
    return default_rig()


@pytest.fixture(scope="session")
def rig(rig_params):
    return Rig(rig_params)
