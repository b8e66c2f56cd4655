"""The paper's adaptive pneumatic controller (and, elsewhere in this package, the baselines).

Main entry point: :class:`AdaptiveController` (built from
:class:`~pneuservo.plant.cylinder.CylinderParams`, :class:`ApcGains`, :class:`ApcSettings`).
The compiled kernel :func:`apc_step` follows the controller contract of
``docs/architecture.md``. See ``docs/controller.md`` for notation, units and design choices.
"""

from .apc import (
    DFD_DIFFERENCE,
    DFD_MODEL,
    MODE_CHAMBER_FORCE,
    MODE_NET_FORCE,
    MODE_POSITION,
    N_PARAM,
    N_STATE,
    ApcParam,
    SAFE_COMMAND,
    ApcState,
    AdaptiveController,
    ApcGains,
    ApcSettings,
    apc_lyapunov,
    apc_step,
    init_state,
    pack_params,
)
from .calibration import (
    CalibrationError,
    DeadbandCalibration,
    ValveDeadband,
    load_calibration,
    rig_id,
    save_calibration,
)

__all__ = [
    "AdaptiveController",
    "ApcGains",
    "ApcSettings",
    "apc_step",
    "apc_lyapunov",
    "pack_params",
    "init_state",
    "ST",
    "PA",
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
]
