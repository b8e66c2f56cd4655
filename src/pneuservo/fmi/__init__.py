"""FMI 2.0 co-simulation: pneuservo's controller and simulated rig as FMUs (docs/fmi.md).

* :func:`~.export.export_controller` — the paper's controller (or a baseline) as an FMU
  (``pneuservo fmu export controller``), its model :class:`~.controller_slave.ControllerSlave`;
* :func:`~.export.export_rig` — the simulated rig as an FMU (``pneuservo fmu export rig``), its
  model :class:`~.rig_slave.RigSlave`;
* :func:`~.cosim.cosimulate` — a small co-simulation master closing the loop between a controller
  FMU and a plant FMU through fmpy.

A user's FMU as the plant of ``run --io``, ``calibrate --io`` and ``tune --io`` is the runtime's
``fmu`` backend (:mod:`pneuservo.rt.backends.fmu`). The FMUs are built with pythonfmu: the
importing machine needs a Python with pneuservo installed (``pip install 'pneuservo[fmi]'``).
"""

from __future__ import annotations

__all__ = ["export_controller", "export_rig", "cosimulate"]


def __getattr__(name: str):
    # imported when used: pythonfmu and fmpy are optional (the `fmi` extra)
    if name in ("export_controller", "export_rig"):
        from . import export

        return getattr(export, name)
    if name == "cosimulate":
        from .cosim import cosimulate

        return cosimulate
    raise AttributeError(name)
