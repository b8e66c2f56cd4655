"""A 1 kHz loop written by hand around an independent plant, with pneuservo's public controllers only.

The loop is the one of README "Using the controller in your own 1 kHz loop": read the plant's
sensors, one ``step`` of the controller, write the two valve commands. Figures are taken from
the *measured* position (what a user's rig gives), over a steady-state window:

* ``rms_mm``: RMS of x_meas − x_d, mm;
* ``chatter``: mean |Δu| per sample, averaged over the two valves, V (as ``pneuservo tune``'s cost,
  docs/tuning.md);
* ``max_mm``: largest |x_meas − x_d| in the window, mm; ``finite``: every reading and command finite.
"""

import math
from dataclasses import dataclass

import numpy as np

from pneuservo.control import AdaptiveController, ApcGains, ApcSettings
from pneuservo.control.baselines import PIDController, PIDGains
from pneuservo.plant.cylinder import CylinderParams

#: the paper's 1 Hz reference, 38 mm peak-to-peak about mid-stroke on a 50.8 mm stroke, as shares of the stroke
AMPLITUDE_SHARE = 0.019 / 0.0508
OFFSET_SHARE = 0.5


@dataclass(frozen=True)
class Sine:
    """x_d = offset + amplitude · sin(2π f t), m, Hz."""

    amplitude: float
    offset: float
    frequency: float

    @classmethod
    def for_stroke(cls, stroke: float, frequency: float = 1.0) -> "Sine":
        return cls(AMPLITUDE_SHARE * stroke, OFFSET_SHARE * stroke, frequency)

    def at(self, t: float) -> tuple[float, float, float]:
        w = 2.0 * math.pi * self.frequency
        s, c = math.sin(w * t), math.cos(w * t)
        return self.offset + self.amplitude * s, self.amplitude * w * c, -self.amplitude * w * w * s


def cylinder_of(plant) -> CylinderParams:
    """The cylinder a user would describe for ``plant`` (bore, rod, stroke, dead volumes from its options)."""
    return CylinderParams(bore=plant.geometry["bore"], rod_diameter=plant.geometry["rod"],
                          stroke=plant.geometry["stroke"], dead_volume_base=plant.geometry["dead_volume_base"],
                          dead_volume_rod=plant.geometry["dead_volume_rod"])


def shipped_pid() -> PIDController:
    """PID with its shipped gains."""
    return PIDController(PIDGains())


def shipped_apc(cylinder: CylinderParams) -> AdaptiveController:
    """The paper's controller with its shipped gains and settings, the nominal 0.45 V deadband frozen (no calibration)."""
    ctrl = AdaptiveController(cylinder=cylinder, gains=ApcGains(), settings=ApcSettings())
    ctrl.freeze_deadband()
    return ctrl


def track(plant, controller, reference: Sine, duration: float = 4.0, window_start: float = 2.0) -> dict:
    """Run ``controller`` on ``plant`` (reset, rod free) tracking ``reference`` for ``duration`` s; the figures."""
    plant.reset(False)
    n = int(round(duration / plant.period))
    errors = np.empty(n)
    u = np.empty((n, 2))
    finite = True
    for k in range(n):
        t = k * plant.period
        x, p1, p2 = plant.read()
        x_d, v_d, a_d = reference.at(t)
        u1, u2 = controller.step(t, x, p1, p2, x_d, v_d, a_d)
        finite = finite and all(map(math.isfinite, (x, p1, p2, u1, u2)))
        plant.write(u1, u2)
        errors[k] = x - x_d
        u[k] = u1, u2
    w = slice(int(round(window_start / plant.period)), n)
    return {"rms_mm": float(np.sqrt(np.mean(errors[w] ** 2)) * 1e3),
            "chatter": float(np.mean(np.abs(np.diff(u[w], axis=0)))),
            "max_mm": float(np.max(np.abs(errors[w])) * 1e3), "finite": bool(finite)}
