"""Test-suite configuration.

Hypothesis: on CI (``CI`` set, as `.ci/run` runs) the examples are derandomised, so a
submission's result does not depend on which random examples a run happens to draw;
locally every run explores new examples.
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

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
