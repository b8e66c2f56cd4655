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
# shifts their timing. A module of those folders that never waits on the clock (lockstep or unpaced runs,
# file parsing) says so with `pytestmark = pytest.mark.untimed` and runs in the first pass.
_SERIAL_FOLDERS = ("rt", "view")
#: the module of about a third of the first pass's time (the whole chain on three plants), started first
_LONGEST_MODULES = ("test_whole_chain.py",)


def pytest_collection_modifyitems(config, items):
    import pytest

    root = Path(__file__).resolve().parent
    for item in items:
        parts = Path(str(item.fspath)).resolve().relative_to(root).parts
        if parts and parts[0] in _SERIAL_FOLDERS and item.get_closest_marker("untimed") is None:
            item.add_marker(pytest.mark.serial)
    # the slow tests first, the longest module of them before the others (stable, so otherwise in their own
    # order): pytest-xdist hands whole modules out in the order they first appear (pyproject.toml's --dist
    # loadscope), so no slow module is handed out last while the other worker idles
    def rank(item) -> int:
        if item.get_closest_marker("slow") is None:
            return 2
        return 0 if Path(str(item.fspath)).name in _LONGEST_MODULES else 1

    items.sort(key=rank)
