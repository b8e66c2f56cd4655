"""The paper's adaptive pneumatic controller and the baselines (:mod:`pneuservo.control.baselines`).

Main entry point: :class:`AdaptiveController` (built from
:class:`~pneuservo.plant.cylinder.CylinderParams`, :class:`ApcGains`, :class:`ApcSettings`).
The compiled kernel :func:`apc_step` follows the controller contract of
``docs/architecture.md``; its layouts are in :mod:`~pneuservo.control.apc_layout`. See
``docs/controller.md`` for notation, units and design choices.

Files: ``deadband.py`` (Eq. 9–16, 29), ``adaptive_model.py`` (Eq. 3–8, 21, 27),
``force_split.py`` (desired chamber forces), ``force_loop.py`` (Eq. 22–24),
``controller.py`` (what every controller shares), ``apc_layout.py``, ``apc_config.py``,
``apc_kernel.py`` and ``apc.py`` (the paper's controller), ``calibration.py`` (the
deadband file), ``gains_file.py`` (the gains file of ``pneuservo tune``: :func:`load_gains`,
:func:`save_gains`), ``baselines/`` (PID, PID + fixed deadband inverse, sliding mode).
"""

from ..constants import SAFE_COMMAND
from .apc import AdaptiveController
from .apc_config import (
    ApcGains,
    ApcSettings,
    DeadbandRegressor,
    ForceRateMethod,
    LeakageModel,
    RegressorPoint,
    ThetaRegressor,
    init_state,
    pack_params,
)
from .apc_kernel import apc_lyapunov, apc_step
from .apc_layout import (
    DFD_DIFFERENCE,
    DFD_MODEL,
    MODE_CHAMBER_FORCE,
    MODE_NET_FORCE,
    MODE_POSITION,
    N_PARAM,
    N_STATE,
    ApcParam,
    ApcState,
    LyapunovTruth,
)
from .calibration import (
    CalibrationError,
    DeadbandCalibration,
    ValveDeadband,
    load_calibration,
    rig_id,
    save_calibration,
)
from .gains_file import GainsFile, load_gains, save_gains

__all__ = [
    "AdaptiveController",
    "ApcGains",
    "ApcSettings",
    "DeadbandRegressor",
    "RegressorPoint",
    "ThetaRegressor",
    "LeakageModel",
    "ForceRateMethod",
    "apc_step",
    "apc_lyapunov",
    "pack_params",
    "init_state",
    "ApcState",
    "ApcParam",
    "LyapunovTruth",
    "N_STATE",
    "N_PARAM",
    "MODE_POSITION",
    "MODE_NET_FORCE",
    "MODE_CHAMBER_FORCE",
    "DFD_MODEL",
    "DFD_DIFFERENCE",
    "SAFE_COMMAND",
    "CalibrationError",
    "DeadbandCalibration",
    "ValveDeadband",
    "load_calibration",
    "save_calibration",
    "rig_id",
    "GainsFile",
    "load_gains",
    "save_gains",
]
