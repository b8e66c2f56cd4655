"""Named indices of the vectors that cross layer boundaries.

The measurement vector ``meas`` goes from the sensors (or a real rig) to a controller;
the reference vector ``ref`` goes from a reference generator to a controller. Both are
plain float64 arrays so that compiled kernels can pass them without allocation.
"""

from collections import namedtuple
from enum import IntEnum
from typing import Any

__all__ = ["M", "N_MEAS", "R", "N_REF", "index_constants"]


def index_constants(layout: type[IntEnum]) -> Any:
    """The members of an index enum as a namedtuple of plain ints (same names and values).

    Compiled kernels index with these: Numba indexes an array with an IntEnum member but
    not a tuple, and the vectorised batch kernel hands each run's parameters to the plant
    equations as a tuple (docs/performance.md). The enum stays the documented layout.
    """
    cls = namedtuple(layout.__name__, [m.name for m in layout])
    cls.__doc__ = layout.__doc__
    return cls(*[int(m) for m in layout])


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
