"""pneuservo: adaptive control of pneumatic servo actuators.

Layers: :mod:`pneuservo.plant` (rig physics), :mod:`pneuservo.control` (the paper's
adaptive controller and baselines), :mod:`pneuservo.sim` (closed loop, scenarios,
results, metrics, batch), :mod:`pneuservo.experiments` (the paper's experiment
catalogue), :mod:`pneuservo.cli` (the ``pneuservo`` command).
"""

from . import _numba_cache

__version__ = "0.1.0"

#: where compiled kernels are cached (keyed by the source, see :mod:`pneuservo._numba_cache`)
NUMBA_CACHE_DIR = _numba_cache.configure()
