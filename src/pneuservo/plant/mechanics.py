"""Rod mechanics: moving mass, orientation and gravity, friction, end stops, loads.

Force balance along +x (rod extending), paper Eq. 1 for the pneumatic force:

    m_tot ẍ = F_pneu − F_fric(ẋ) + F_stop(x, ẋ) + F_ext + F_load − k_s (x − x_s) + m_tot g_x
    F_pneu = p1 a1 − p2 a2 − p_atm (a1 − a2)

Friction is Coulomb + viscous with an optional Stribeck peak, regularised near zero
velocity by the algebraic sigmoid σ(u) = u / sqrt(1 + u²):

    F_fric = [F_c + (F_s − F_c) exp(−(ẋ/v_s)²)] σ(ẋ / v_reg) + b ẋ

so F_fric·ẋ ≥ 0 always (friction never adds energy) and the derivative stays bounded
(slope (F_s/v_reg + b) at ẋ = 0, which sets an RK4 step limit, docs/plant.md). σ has the
slope of tanh at 0 and the same limits ±1 (within 0.5 % from |ẋ| = 10 v_reg); unlike tanh
it needs only a square root, which compilers vectorise: the batch kernel runs several
rigs per SIMD instruction (docs/performance.md).
End stops at 0 and L are penalty contacts (spring k, damper c) that only push.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum

from .._jit import fma, inline_ir
from ..constants import G_STANDARD
from ..params import spec, validate

__all__ = ["MechanicsParams", "Orientation"]


class Orientation(str, Enum):
    """Mounting of the cylinder; sets the gravity component along +x."""

    HORIZONTAL = "horizontal"  #: no gravity along the axis (paper Fig. 10, 11, 13–17)
    ROD_UP = "rod_up"          #: vertical, extending lifts the payload (paper Fig. 12)
    ROD_DOWN = "rod_down"      #: vertical, gravity pulls the rod out

    @property
    def gravity_sign(self) -> float:
        """−1, 0 or +1: direction of gravity along +x."""
        return {"horizontal": 0.0, "rod_up": -1.0, "rod_down": 1.0}[self.value]


@dataclass(frozen=True)
class MechanicsParams:
    """Moving mass, friction, end stops and loads on the rod.

    Notes
    -----
    Friction defaults sit inside the range of docs/plant.md for a low-friction cylinder (Richer &
    Hurmuzlu's: 0.49 N, 4.5 N·s/m). End-stop stiffness 1e7 N/m keeps a 355 N push (full
    supply on the base side) to 36 µm static penetration while the contact frequency
    (sqrt(k/m) = 1e4 rad/s at 0.1 kg) stays inside RK4's stability limit at h = 1e-4 s.
    """

    moving_mass: float = spec(0.1, "kg", 0.0, 1000.0, "piston + rod mass (unloaded; assumption)", lo_open=True)
    payload_mass: float = spec(0.0, "kg", 0.0, 1000.0, "extra mass carried by the rod (paper Fig. 12: 16.9 N → 1.723 kg)")
    orientation: Orientation = dataclasses.field(
        default=Orientation.HORIZONTAL,
        metadata={"doc": "mounting: horizontal, rod_up (gravity opposes extension), rod_down"},
    )
    coulomb_friction: float = spec(1.0, "N", 0.0, 1000.0, "Coulomb friction F_c")
    static_friction: float = spec(1.0, "N", 0.0, 1000.0, "Stribeck peak F_s at zero velocity (= F_c: no Stribeck effect)")
    stribeck_velocity: float = spec(0.01, "m/s", 0.0, 10.0, "Stribeck velocity v_s", lo_open=True)
    viscous_friction: float = spec(10.0, "N·s/m", 0.0, 1.0e5, "viscous friction coefficient b")
    friction_smoothing_velocity: float = spec(1.0e-3, "m/s", 0.0, 1.0, "v_reg of σ(ẋ/v_reg) = (ẋ/v_reg)/sqrt(1 + (ẋ/v_reg)²) regularising the Coulomb term", lo_open=True)
    end_stop_stiffness: float = spec(1.0e7, "N/m", 0.0, 1.0e10, "penalty stiffness of the end stops at 0 and L", lo_open=True)
    end_stop_damping: float = spec(1.0e3, "N·s/m", 0.0, 1.0e7, "end-stop damping (≈ ζ 0.5 at 0.1 kg)")
    load_force: float = spec(0.0, "N", -1.0e5, 1.0e5, "constant external load force along +x")
    spring_stiffness: float = spec(0.0, "N/m", 0.0, 1.0e8, "load spring k_s, force −k_s (x − x_s)")
    spring_free_position: float = spec(0.0254, "m", -10.0, 10.0, "load spring free position x_s")
    gravity: float = spec(G_STANDARD, "m/s²", 0.0, 100.0, "gravitational acceleration (used when vertical)")
    blocked: bool = spec(False, "-", doc="clamp the rod at blocked_position (force experiments, docs/controller.md §12.10)")
    blocked_position: float = spec(0.0254, "m", 0.0, 5.0, "rod position when blocked (default mid-stroke)")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def total_mass(self) -> float:
        """Moving mass plus payload, kg."""
        return self.moving_mass + self.payload_mass

    @property
    def gravity_along_x(self) -> float:
        """Gravitational acceleration along +x, m/s² (0 when horizontal)."""
        return self.orientation.gravity_sign * self.gravity


@inline_ir
def _friction_force(v, f_c, f_s, v_s, b, inv_v_reg):
    """Friction force opposing velocity v (N; same sign as v, so F·v ≥ 0); inv_v_reg = 1/v_reg."""
    level = f_c
    if f_s > f_c or f_s < f_c:  # not "!=": LLVM can prove this false when f_s is f_c (batch blocks)
        r = v / v_s
        level = f_c + (f_s - f_c) * math.exp(-r * r)
    u = v * inv_v_reg
    return fma(level, u / math.sqrt(fma(u, u, 1.0)), b * v)


@inline_ir
def _end_stop_force(x, v, stroke, k, c):
    """Penalty contact force along +x at the end stops (only pushes, never pulls), N."""
    if x < 0.0:
        return max(-k * x - c * v, 0.0)
    if x > stroke:
        return min(-k * (x - stroke) - c * v, 0.0)
    return 0.0

