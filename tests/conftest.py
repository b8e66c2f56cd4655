"""Test-suite configuration.

Hypothesis: on CI (``CI`` set, as `.ci/run` runs) the examples are derandomised, so a
submission's result does not depend on which random examples a run happens to draw;
locally every run explores new examples.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
