"""Test-suite configuration.

Hypothesis: on CI (``CI`` set, as `.ci/run` runs) the examples are derandomised, so a
submission's result does not depend on which random examples a run happens to draw;
locally every run explores new examples. Neither profile has a per-example deadline.
"""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

from hypothesis import settings

# helpers shared by the test folders (cli_runner.py) are importable from every test file
sys.path.insert(0, str(Path(__file__).resolve().parent))

# the live feed's key (rt/feed.py): the suite signs with a key of its own, never the user's file in their
# home (a view the user keeps open on the default port then ignores the suite's runs)
_FEED_KEY_DIR = tempfile.mkdtemp(prefix="pneuservo-test-feed-key-")
atexit.register(shutil.rmtree, _FEED_KEY_DIR, True)
os.environ.setdefault("PNEUSERVO_FEED_KEY_FILE", os.path.join(_FEED_KEY_DIR, "feed.key"))

# no per-example deadline anywhere: a property's first example may compile its Numba kernel (hundreds of ms,
# more when two pytest-xdist workers compile at once), which is no slowness of the code under test
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("local", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "local")

# Tests that measure or depend on wall-clock timing (the real-time runtime, HIL over UDP, signals, the live
# view in a browser) run in a second, serial pass: the README's test command runs everything else on two
# pytest-xdist workers first (`-m "not serial"`), then these alone (`-m serial`), so no other test's load
# shifts their timing.
_SERIAL_FOLDERS = ("rt", "view")


def pytest_collection_modifyitems(config, items):
    import pytest

    root = Path(__file__).resolve().parent
    for item in items:
        parts = Path(str(item.fspath)).resolve().relative_to(root).parts
        if parts and parts[0] in _SERIAL_FOLDERS:
            item.add_marker(pytest.mark.serial)
