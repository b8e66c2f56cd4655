"""The reference table of a whole run: the float64 array of shape ``(N, N_REF)``, laid out by
:class:`pneuservo.layouts.Ref`, that the closed loop reads one row per control sample, filled
from the reference generators of :mod:`pneuservo.sim.references` (their ``.sample(t)``).
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from ..layouts import N_REF, Ref
from ..params import ParameterError
from .references import Reference, _as_times

__all__ = ["RefMode", "build_reference_table"]


class RefMode(str, Enum):
    """Which columns of the reference table a run fills (see :func:`build_reference_table`)."""

    POSITION = "position"            #: X_D, V_D, A_D
    FORCE_CHAMBER = "force_chamber"  #: F1_D, F2_D, DF1_D, DF2_D
    FORCE_NET = "force_net"          #: FN_D, DFN_D


def build_reference_table(
    mode: RefMode | str,
    t: np.ndarray,
    *,
    position: Reference | None = None,
    force1: Reference | None = None,
    force2: Reference | None = None,
    net_force: Reference | None = None,
) -> np.ndarray:
    """The reference table of a whole run, float64 ``(len(t), N_REF)`` laid out by ``R``.

    Parameters
    ----------
    mode : RefMode or str
        ``"position"`` fills ``X_D, V_D, A_D`` (m, m/s, m/s²) from ``position``;
        ``"force_chamber"`` fills ``F1_D, F2_D, DF1_D, DF2_D`` (N, N/s) from ``force1``
        and ``force2`` (absolute chamber forces ``p_i·a_i``);
        ``"force_net"`` fills ``FN_D, DFN_D`` (N, N/s) from ``net_force``.
    t : ndarray
        Sample times, s.
    position, force1, force2, net_force : Reference
        The references the mode needs; giving one the mode does not use is an error
        (it would be silently ignored otherwise).

    Returns
    -------
    ndarray
        Shape ``(len(t), N_REF)``; the columns the mode does not use are 0.
    """
    try:
        mode = RefMode(mode)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in RefMode)
        raise ParameterError(f"mode = {mode!r}: allowed values are {allowed}") from None
    needs = {
        RefMode.POSITION: ("position",),
        RefMode.FORCE_CHAMBER: ("force1", "force2"),
        RefMode.FORCE_NET: ("net_force",),
    }[mode]
    given = {"position": position, "force1": force1, "force2": force2, "net_force": net_force}
    for name, ref in given.items():
        if name in needs and ref is None:
            raise ParameterError(f"build_reference_table: mode {mode.value!r} needs {name}=")
        if name not in needs and ref is not None:
            raise ParameterError(
                f"build_reference_table: {name}= is not used in mode {mode.value!r} (it uses {', '.join(needs)})"
            )
    tt = _as_times(t)
    table = np.zeros((tt.shape[0], N_REF))
    if mode is RefMode.POSITION:
        v, d1, d2 = position.sample(tt)  # type: ignore[union-attr]
        table[:, Ref.X_D], table[:, Ref.V_D], table[:, Ref.A_D] = v, d1, d2
    elif mode is RefMode.FORCE_CHAMBER:
        v, d1, _ = force1.sample(tt)  # type: ignore[union-attr]
        table[:, Ref.F1_D], table[:, Ref.DF1_D] = v, d1
        v, d1, _ = force2.sample(tt)  # type: ignore[union-attr]
        table[:, Ref.F2_D], table[:, Ref.DF2_D] = v, d1
    else:
        v, d1, _ = net_force.sample(tt)  # type: ignore[union-attr]
        table[:, Ref.FN_D], table[:, Ref.DFN_D] = v, d1
    return table
