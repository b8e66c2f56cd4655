"""The simulator. The run plan's names are exported lazily (``import pneuservo.sim`` loads nothing heavy)."""

from importlib import import_module
from typing import Any

__all__ = ["PlanKind", "ControllerSpec", "RunPlan", "prepare", "prepare_learning", "prepare_programme",
           "prepare_open_loop", "instantiate", "OpenLoopSetup"]
_INSTANCE = ("instantiate", "OpenLoopSetup")


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(import_module(f"{__name__}.instance" if name in _INSTANCE else f"{__name__}.plan"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
