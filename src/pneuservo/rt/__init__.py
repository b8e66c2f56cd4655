"""The real-time runtime: the paper's controller on a rig at 1 kHz, hardware I/O backends, HIL over UDP.

Layers: ``rt`` sits above :mod:`pneuservo.control`, :mod:`pneuservo.plant` and
:mod:`pneuservo.sim` and below the command line (its commands are in :mod:`pneuservo.cli`); nothing
below imports it. Importing this package imports nothing heavy (the log writer's process imports
it too).

* :mod:`~pneuservo.rt.config` — the ``[io]`` table (:func:`load_io_config`);
* :mod:`~pneuservo.rt.io` — the backend interface and registry; :mod:`~pneuservo.rt.backends` (the
  user's own plant in Python: :class:`UserPlant`, :mod:`~pneuservo.rt.backends.plant`);
* :mod:`~pneuservo.rt.timing`, :mod:`~pneuservo.rt.realtime` — deadlines, pacers, real-time settings;
* :mod:`~pneuservo.rt.safety` — the safe-state rules and the stop signals;
* :mod:`~pneuservo.rt.loop` — the loop (:class:`Runtime`);
* :mod:`~pneuservo.rt.recorder`, :mod:`~pneuservo.rt.drain`, :mod:`~pneuservo.rt.results`,
  :mod:`~pneuservo.rt.status` — logging without stalls, the log as a ``SimResult``, what the user sees;
* :mod:`~pneuservo.rt.protocol`, :mod:`~pneuservo.rt.hil`, :mod:`~pneuservo.rt.faults` — HIL;
* :mod:`~pneuservo.rt.session` — one run of a plan on a rig (:func:`play`, :class:`RunOutput`): a
  scenario, the deadband learning, or a valve-command programme played open loop (:mod:`~pneuservo.rt.programme`);
* :mod:`~pneuservo.rt.calibration_files` — where a learned calibration is written (or rejected);
* :func:`controller_from_files` (from :mod:`pneuservo.sim.own_loop`) — a run's controller for one's own loop.

docs/realtime.md is the user's guide.
"""

from importlib import import_module
from typing import Any

__all__ = ["load_io_config", "IoConfig", "play", "RunOutput", "Runtime", "HilServer", "UserPlant",
           "controller_from_files"]

_LAZY = {"load_io_config": "config", "IoConfig": "config", "play": "session", "RunOutput": "session",
         "Runtime": "loop", "HilServer": "hil",
         "UserPlant": "backends.plant", "controller_from_files": "..sim.own_loop"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        where = _LAZY[name]
        module = import_module(where, __name__) if where.startswith(".") else import_module(f"{__name__}.{where}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
