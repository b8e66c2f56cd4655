"""Named indices of the vectors that cross layer boundaries (a leaf module: imports nothing of pneuservo).

* ``meas`` (:class:`Meas`) goes from the sensors, or a real rig, to a controller;
* ``ref`` (:class:`Ref`) goes from a reference generator to a controller;
* the rig state ``x`` (:class:`RigState`) and inputs ``inp`` (:class:`RigInputIndex`) are
  what the plant kernels, the sensors and the closed loops share.

All are plain float64 arrays so that compiled kernels pass them without allocation.
docs/architecture.md documents each layout.
"""

from enum import IntEnum
from types import ModuleType

__all__ = ["Meas", "N_MEAS", "Ref", "N_REF", "RigState", "N_STATE", "RigInputIndex", "RigInput", "N_INPUT",
           "index_constants"]


def index_constants(layout: type[IntEnum]) -> ModuleType:
    """The members of an index enum as plain ints (same names and values), attributes of a
    namespace module.

    Compiled kernels index with these: Numba indexes an array with an IntEnum member but
    not a tuple, and the vectorised batch kernel hands each run's parameters to the plant
    equations as a tuple (docs/performance.md). A module, not a namedtuple: Numba reads a
    module's int attribute as a constant at once, while each index through a namedtuple
    constant cost ≈ 5 ms of typing (docs/performance.md, "Compile time"). The enum stays
    the documented layout.
    """
    namespace = ModuleType(f"{layout.__module__}.{layout.__name__}", layout.__doc__)
    for member in layout:
        setattr(namespace, member.name, int(member))
    return namespace


class Meas(IntEnum):
    """Measurement vector indices (one control sample)."""

    T = 0   #: sample time, s
    X = 1   #: rod position, m (0 = fully retracted)
    P1 = 2  #: base-side chamber pressure, Pa absolute
    P2 = 3  #: rod-side chamber pressure, Pa absolute


N_MEAS = len(Meas)


class Ref(IntEnum):
    """Reference vector indices (one control sample)."""

    X_D = 0    #: desired position x_d, m
    V_D = 1    #: desired velocity ẋ_d, m/s
    A_D = 2    #: desired acceleration ẍ_d, m/s²
    F1_D = 3   #: desired base-chamber force f1_d (absolute, p1·a1), N (chamber-force mode)
    F2_D = 4   #: desired rod-chamber force f2_d (absolute, p2·a2), N (chamber-force mode)
    DF1_D = 5  #: rate of f1_d, N/s
    DF2_D = 6  #: rate of f2_d, N/s
    FN_D = 7   #: desired net force F_d (Eq. 1), N (net-force mode)
    DFN_D = 8  #: rate of F_d, N/s


N_REF = len(Ref)


class RigState(IntEnum):
    """Rig state vector indices (docs/architecture.md)."""

    X = 0    #: rod position from fully retracted, m
    V = 1    #: rod velocity, m/s
    P1 = 2   #: base-chamber pressure, Pa abs
    P2 = 3   #: rod-chamber pressure, Pa abs
    M1 = 4   #: air mass in chamber 1, kg
    M2 = 5   #: air mass in chamber 2, kg
    Z1 = 6   #: spool position of valve 1 relative to centre, V-equivalent
    ZD1 = 7  #: spool velocity of valve 1, V/s
    Z2 = 8   #: spool position of valve 2, V-equivalent
    ZD2 = 9  #: spool velocity of valve 2, V/s


N_STATE = len(RigState)


class RigInputIndex(IntEnum):
    """Rig input vector indices, held constant over one control sample (as ints: :data:`RigInput`)."""

    U1 = 0        #: valve 1 command, V (0–10, 5 = centre)
    U2 = 1        #: valve 2 command, V
    F_EXT = 2     #: external force on the rod, N (positive extends)
    P_SUPPLY = 3  #: supply pressure, Pa abs


#: :class:`RigInputIndex` as plain ints, for the kernels (the plant step also takes the inputs as a tuple)
RigInput = index_constants(RigInputIndex)
N_INPUT = len(RigInputIndex)
