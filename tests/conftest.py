"""Test-suite configuration.

Hypothesis: on CI (``CI`` set, as `.ci/run` runs) the examples are derandomised, so a
submission's result does not depend on which random examples a run happens to draw;
locally every run explores new examples.
"""

import os
import sys
from pathlib import Path

from hypothesis import settings

# helpers shared by the test folders (cli_runner.py) are importable from every test file
sys.path.insert(0, str(Path(__file__).resolve().parent))

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
