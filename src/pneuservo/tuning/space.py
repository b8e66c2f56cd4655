"""What a tuning study searches: the gains (and chosen settings) of a controller, each in a box.

The paper's controller (``apc``): the gains of :class:`~pneuservo.control.ApcGains` that act in a
position run, log-uniform in boxes about the rig's starting gains
(:func:`pneuservo.sim.rig_defaults.rig_gains`). The force-loop boxes keep the structure of
:meth:`~pneuservo.control.ApcGains.from_physical` (Eq. 23, docs/controller.md §3) about the
starting ``G_fd,0``: ``G_fd = c·G_fd,0``, ``G_v = c·γ·G_fd,0``, ``G_f = g·G_fd,0``,
``G_s = (1/Ω)·G_fd,0`` with a fraction ``c`` in [0.2, 5], a force-error decay rate ``g`` in
[10, 36] /s (:data:`G_F_RATE_BOX`: the force loop limit-cycles above ≈ 45 /s on some rigs, so the box
ends with a margin below it; docs/tuning.md) and a coupling ``1/Ω`` in [10³, 10⁵] N/m times the rig's force/length scale;
``K``, ``G_Ψ[b0]`` and the ``G_Γ`` within a factor 10 of the rig's starting gains, ``Λ``
within a factor 5; the Coulomb-friction rate ``G_Γ[4,4]`` (``ggamma_fc``, off in the shipped
gains) linear in [0, 10·G_Γ[3,3]], so the paper's controller (0) stays inside. (Wider boxes were tried: with factors of 100 on ``G_Γ`` and ``1/Ω`` from
10² N/m, 400 TPE trials on the paper's rig found nothing better than the shipped gains;
docs/tuning.md.) ``G_Ψ[d_n]``, ``G_Ψ[d_p]`` act only while the deadband is learned, so they
are left out (the calibration is its own step: docs/tuning.md).
The baselines: PID ``kp, ki, kd`` and sliding mode ``lam, switching_gain, boundary_layer``.

A user narrows, widens or adds dimensions with ``name=lo:hi`` (:func:`parse_dimension`); a name
that is not a gain or setting of the controller, an inverted box or one outside the field's
allowed range is an error naming it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Iterable

from ..constants import GAMMA_AIR
from ..params import ParameterError
from ..plant.rig_params import RigParams
from ..sim.rig_defaults import rig_gains, rig_scales

__all__ = ["Dimension", "default_space", "parse_dimension", "apply_dimensions", "CONTROLLERS", "values_to_overrides",
           "G_F_RATE_BOX"]

#: the box of G_f / G_fd,0, 1/s: the shipped G_f = 0.15 is ≈ 31.5 /s; with a learned calibration the force
#: loop falls off its cliff (a limit cycle near zero flow, docs/tuning.md) from ≈ 45 /s on the 40 mm example
#: rig and ≈ 56 /s on the paper's, so the box ends at 36 /s (a margin of 1.25 below the lower cliff)
G_F_RATE_BOX = (10.0, 36.0)

#: controllers a study can tune, and the section of the scenario their values go to
CONTROLLERS = {"apc": "apc", "pid": "baseline", "pid_deadband": "baseline", "smc": "baseline"}


@dataclass(frozen=True)
class Dimension:
    """One searched value: ``section`` is ``"gains"`` or ``"settings"`` (the paper's controller) or
    ``"baseline"``; ``lo``, ``hi`` the box in the field's unit; ``log`` for a log-uniform search."""

    name: str
    section: str
    lo: float
    hi: float
    log: bool = True

    def __post_init__(self) -> None:
        if self.section not in ("gains", "settings", "baseline"):
            raise ParameterError(f"tuning dimension {self.name!r}: section = {self.section!r}; allowed: gains, settings, "
                                 "baseline")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)) or self.lo >= self.hi:
            raise ParameterError(f"tuning dimension {self.name} = {self.lo!r}:{self.hi!r}: the low bound must be below the "
                                 "high bound (finite numbers)")
        if self.log and self.lo <= 0.0:
            raise ParameterError(f"tuning dimension {self.name} = {self.lo!r}:{self.hi!r}: a log-uniform box needs lo > 0 "
                                 f"(write {self.name}={self.lo!r}:{self.hi!r}:linear for a linear one)")


#: settings of the paper's controller that are the rig's, not a choice: the control period it integrates with
_SET_FROM_THE_RIG = ("dt",)


def _fields(controller: str) -> dict[str, tuple[str, Any]]:
    """Tunable field name → (section, dataclass field) of ``controller``."""
    from ..control import ApcGains, ApcSettings
    from ..control.baselines import BASELINE_GAINS

    if controller == "apc":
        out = {f.name: ("gains", f) for f in dataclasses.fields(ApcGains)}
        out.update({f.name: ("settings", f) for f in dataclasses.fields(ApcSettings)
                    if "unit" in f.metadata and f.type in ("float", float) and f.name not in _SET_FROM_THE_RIG})
        return out
    return {f.name: ("baseline", f) for f in dataclasses.fields(BASELINE_GAINS[controller])
            if "unit" in f.metadata and f.type in ("float", float)}


def _check_controller(controller: str) -> None:
    if controller not in CONTROLLERS:
        raise ParameterError(f"--controller {controller!r}: allowed values are {', '.join(CONTROLLERS)}")


def default_space(controller: str, rig: RigParams) -> tuple[Dimension, ...]:
    """The default search space of ``controller`` on ``rig`` (module docstring)."""
    _check_controller(controller)
    if controller != "apc":
        from ..control.baselines import BASELINE_GAINS

        g = BASELINE_GAINS[controller]()
        if controller == "smc":
            return (Dimension("lam", "baseline", g.lam / 10, min(g.lam * 5, 1e4)),
                    Dimension("switching_gain", "baseline", 0.01, 5.0),
                    Dimension("boundary_layer", "baseline", g.boundary_layer / 100, g.boundary_layer * 100))
        return (Dimension("kp", "baseline", g.kp / 20, g.kp * 20), Dimension("ki", "baseline", g.ki / 100, g.ki * 100),
                Dimension("kd", "baseline", 1e-5, 1.0))
    s = rig_scales(rig)
    start = rig_gains(rig)
    theory = start.g_fd  # G_fd,0, V·s/(N·m)
    coupling = s.force / s.length  # 1/Ω scales as a stiffness
    dims = [
        Dimension("g_fd", "gains", 0.2 * theory, 5.0 * theory),
        Dimension("g_v", "gains", 0.2 * GAMMA_AIR * theory, 5.0 * GAMMA_AIR * theory),
        Dimension("g_f", "gains", G_F_RATE_BOX[0] * theory, G_F_RATE_BOX[1] * theory),
        Dimension("g_s", "gains", 1e3 * coupling * theory, 1e5 * coupling * theory),
        Dimension("k", "gains", start.k / 10, start.k * 10),
        Dimension("lam", "gains", start.lam / 5, start.lam * 5),
        Dimension("gpsi_b0", "gains", start.gpsi_b0 / 10, start.gpsi_b0 * 10),
        Dimension("ggamma_m", "gains", start.ggamma_m / 10, start.ggamma_m * 10),
        Dimension("ggamma_c", "gains", start.ggamma_c / 10, start.ggamma_c * 10),
        Dimension("ggamma_k", "gains", start.ggamma_k / 10, start.ggamma_k * 10),
        Dimension("ggamma_eta", "gains", start.ggamma_eta / 10, start.ggamma_eta * 10),
        # the Coulomb row of the Θ law: linear from 0 (the paper's controller) to the η box's top, the
        # same row with Y5 = ±1 in place of 1 (docs/controller.md §10)
        Dimension("ggamma_fc", "gains", 0.0, max(start.ggamma_eta * 10, start.ggamma_fc), log=False),
    ]
    return tuple(dims)


def parse_dimension(text: str, controller: str) -> Dimension:
    """``name=lo:hi`` (log-uniform) or ``name=lo:hi:linear`` as a :class:`Dimension` of ``controller``.

    Raises
    ------
    ParameterError
        A name that is not a tunable field of the controller (the message lists them), bounds
        that are not numbers, an inverted box, or a box outside the field's allowed range.
    """
    _check_controller(controller)
    if "=" not in text:
        raise ParameterError(f"--param {text!r}: expected name=lo:hi, for example k=1:50")
    name, box = (part.strip() for part in text.split("=", 1))
    fields = _fields(controller)
    if name not in fields:
        raise ParameterError(f"--param {name!r}: not a tunable gain or setting of {controller}; allowed: "
                             f"{', '.join(sorted(fields))}")
    parts = box.split(":")
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] not in ("log", "linear")):
        raise ParameterError(f"--param {text!r}: expected name=lo:hi or name=lo:hi:linear")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ParameterError(f"--param {text!r}: the bounds must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ParameterError(f"--param {text!r}: the bounds must be finite numbers")
    section, f = fields[name]
    meta = f.metadata
    lo_ok = lo > meta["lo"] if meta["lo_open"] else lo >= meta["lo"]
    hi_ok = hi < meta["hi"] if meta["hi_open"] else hi <= meta["hi"]
    if not (lo_ok and hi_ok):
        left, right = "(" if meta["lo_open"] else "[", ")" if meta["hi_open"] else "]"
        raise ParameterError(f"--param {name}={lo:g}:{hi:g}: outside the allowed range of {name} "
                             f"{left}{meta['lo']:g}, {meta['hi']:g}{right} {meta['unit']}")
    return Dimension(name, section, lo, hi, log=len(parts) == 2 or parts[2] == "log")


def apply_dimensions(space: Iterable[Dimension], extra: Iterable[Dimension]) -> tuple[Dimension, ...]:
    """``space`` with each of ``extra`` replacing the dimension of the same name, or added."""
    out = {d.name: d for d in space}
    for d in extra:
        out[d.name] = d
    return tuple(out.values())


def values_to_overrides(space: Iterable[Dimension], values: dict[str, float]) -> dict[str, dict]:
    """Scenario overrides ``{"apc": {"gains": …, "settings": …}, "baseline": …}`` of one trial's values."""
    apc: dict[str, dict] = {}
    baseline: dict[str, float] = {}
    for d in space:
        v = float(values[d.name])
        if d.section == "baseline":
            baseline[d.name] = v
        else:
            apc.setdefault(d.section, {})[d.name] = v
    return {"apc": apc, "baseline": baseline}
