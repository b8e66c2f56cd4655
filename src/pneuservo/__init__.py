"""pneuservo: adaptive control of pneumatic servo actuators.

Layers: :mod:`pneuservo.plant` (rig physics), :mod:`pneuservo.control` (the paper's
adaptive controller and baselines), :mod:`pneuservo.sim` (closed loop, scenarios,
results, metrics, batch), :mod:`pneuservo.experiments` (the paper's experiment
catalogue), :mod:`pneuservo.cli` (the ``pneuservo`` command).
"""

__version__ = "0.1.0"
