"""pneuservo: adaptive control of pneumatic servo actuators.

Layers (docs/architecture.md; import-linter contracts in pyproject.toml keep them):
leaf modules (:mod:`~pneuservo.params`, :mod:`~pneuservo.constants`, :mod:`~pneuservo.layouts`,
:mod:`~pneuservo.dsp`) → :mod:`pneuservo.plant` (rig physics) and :mod:`pneuservo.control`
(the paper's controller and baselines) → :mod:`pneuservo.sim` (closed loop, scenarios,
results, metrics, batch) → :mod:`pneuservo.tuning` and :mod:`pneuservo.experiments` →
:mod:`pneuservo.cli` (the ``pneuservo`` command). The run API: :func:`pneuservo.run` of a plan made by
:func:`pneuservo.prepare` (docs/architecture.md).

Importing the package changes no process-wide setting (and imports no NumPy or Numba:
the command line starts fast). The first kernel module imported removes compiled kernels
of pneuservo's own that an edit of its sources made stale (:mod:`pneuservo._numba_cache`).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pneuservo")
except PackageNotFoundError:  # pragma: no cover - running from a source tree that is not installed
    __version__ = "0+unknown"

#: the run API, loaded when first used (``pneuservo.run``, ``pneuservo.prepare``, ``pneuservo.open_log`` …)
_LAZY = {"run": "runs", "RunOutput": "runs", "prepare": "sim.plan", "prepare_learning": "sim.plan",
         "prepare_programme": "sim.plan", "prepare_open_loop": "sim.plan", "RunPlan": "sim.plan",
         "open_log": "sim.logs"}


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
