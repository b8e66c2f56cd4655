"""One run of the paper's whole programme over the default number of noise seeds, shared by the
tests of this folder (the claims and the README's generated blocks)."""

import pytest

from pneuservo.experiments.reproduce import DEFAULT_SEEDS, reproduce


@pytest.fixture(scope="session")
def programme():
    return reproduce(out=None, baselines=True, keep_results=True, seeds=DEFAULT_SEEDS)
