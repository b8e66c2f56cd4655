"""Checks that stop a run early and clearly instead of late and obscurely.

* :func:`check_run_memory` — before a run: the memory its tables will need against the
  memory the machine has (a 10-hour scenario is allowed, but not on every machine);
* :func:`divergence_message` / :class:`SimulationError` — during a run: the plant state
  became non-finite (NaN or infinite), which a run must never hide or report as finite.
  The message names the time and the likely cause: the stiffness estimates of
  :meth:`~pneuservo.plant.rig_params.RigParams.stiffness_estimates` against RK4's stability
  limit, and the last finite state.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..layouts import RigState
from ..params import ParameterError

__all__ = ["SimulationError", "check_run_memory", "available_memory", "divergence_message",
           "BYTES_PER_SAMPLE", "check_finite_run"]

#: bytes a closed-loop run holds per control sample: reference (9), disturbance (4) and noise
#: (3) tables, the record (13 plant + up to 20 controller columns) and the result's derived
#: signals (about 12 more), float64 each
BYTES_PER_SAMPLE = 8 * (9 + 4 + 3 + 33 + 12)


#: memory a run may take without asking the system, bytes
_ALWAYS_AVAILABLE = 256e6


class SimulationError(ParameterError):
    """A run cannot be done or did not end well because of its inputs (too long for the
    memory, a rig whose simulated state became non-finite); the message says why."""


def available_memory() -> int:
    """Memory available to a new allocation, bytes (``MemAvailable`` of /proc/meminfo, else physical memory)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 1 << 62


def check_run_memory(n_samples: int, what: str, runs: int = 1, bytes_per_sample: int = BYTES_PER_SAMPLE) -> None:
    """Refuse a run whose tables would not fit in memory.

    Raises
    ------
    SimulationError
        If ``runs`` runs of ``n_samples`` control samples need more than 80 % of
        :func:`available_memory`.
    """
    need = float(n_samples) * bytes_per_sample * runs
    if need < _ALWAYS_AVAILABLE:  # the usual run: no need to read /proc/meminfo every time
        return
    have = available_memory()
    if need > 0.8 * have:
        raise SimulationError(
            f"{what}: {n_samples} control samples{f' × {runs} runs' if runs > 1 else ''} need about "
            f"{need / 1e9:.3g} GB of memory ({bytes_per_sample} B per sample), more than the "
            f"{0.8 * have / 1e9:.3g} GB available; make the run shorter"
        )


def _unusual_values(rig) -> list[str]:
    """The rig's numeric values furthest from the paper's rig (factor ≥ 100, or non-zero where the paper's is 0)."""
    from ..params import describe
    from ..plant.rig_params import default_rig

    defaults = {name: value for name, value, *_ in describe(default_rig())}
    scored = []
    for name, value, unit, _, _ in describe(rig):
        ref = defaults.get(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not isinstance(ref, (int, float)):
            continue
        if value == ref:
            continue
        if ref == 0.0 or value == 0.0:
            score = 2.0 if abs(value - ref) > 0 else 0.0
        else:
            score = abs(math.log10(abs(value / ref)))
        if score >= 2.0:
            scored.append((score, f"{name} = {value:g} {unit} (the paper's rig: {ref:g})"))
    return [text for _, text in sorted(scored, reverse=True)[:3]]


def divergence_message(rig, t: float, state_before: np.ndarray | None, state_after: np.ndarray) -> str:
    """Why a run stopped: the time, the first non-finite state entry and the likely cause."""
    from ..plant.rig_params import RK4_REAL_AXIS_LIMIT

    bad = [s.name.lower() for s in RigState if not math.isfinite(float(state_after[s]))]
    what = ", ".join(bad[:3]) + (" …" if len(bad) > 3 else "")
    stiff = rig.stiffness_estimates()
    worst, lam_h = max(stiff.items(), key=lambda kv: kv[1])
    unusual = _unusual_values(rig)
    if lam_h > RK4_REAL_AXIS_LIMIT:
        cause = (f"the plant is too stiff for RK4 at h = {rig.substep:.3g} s: |λ|·h of the {worst.replace('_', ' ')} "
                 f"mode is {lam_h:.3g} (RK4 is stable below {RK4_REAL_AXIS_LIMIT}); raise rig.substeps or "
                 "soften the rig values behind that mode")
    else:
        cause = (f"every single-mode stiffness estimate is below RK4's limit {RK4_REAL_AXIS_LIMIT} (largest: "
                 f"{worst.replace('_', ' ')} {lam_h:.3g}), which does not rule out coupled modes")
    if unusual:
        cause += "; values far from the paper's rig: " + ", ".join(unusual)
    last = ""
    if state_before is not None and np.all(np.isfinite(state_before)):
        sb = state_before
        last = (f"; the last finite state: x = {sb[RigState.X]:.4g} m, v = {sb[RigState.V]:.4g} m/s, "
                f"p1 = {sb[RigState.P1]:.4g} Pa, p2 = {sb[RigState.P2]:.4g} Pa")
    return f"the simulated rig's state became non-finite ({what}) at t = {t:.6g} s: {cause}{last}"


def check_finite_run(states: np.ndarray, time: np.ndarray, rig) -> None:
    """Raise :class:`SimulationError` at the first row of ``states`` (rig states per sample) that is not finite."""
    finite = np.all(np.isfinite(states), axis=1)
    if finite.all():
        return
    k = int(np.argmin(finite))
    raise SimulationError(divergence_message(rig, float(time[k]), states[k - 1] if k > 0 else None, states[k]))
