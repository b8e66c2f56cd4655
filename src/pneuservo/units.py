"""Units a user's file may declare (a CSV log's column map, an FMU's variable map), as factors to SI.

One table for every reader of foreign data: a value ``v`` given in ``unit`` is ``v · factor``
in the SI unit of its quantity (s, V, m, Pa absolute, N). Pressures are absolute only: a
unit that says gauge (``barg``, ``psig``, ``kPa (g)``) is refused, because the chamber
equations (docs/plant.md) and the controller work in absolute pressure.
"""

from __future__ import annotations

import re

from .params import ParameterError

__all__ = ["UNIT_FACTORS", "unit_factor"]

#: SI unit → {unit a file may declare: factor to the SI unit}
UNIT_FACTORS: dict[str, dict[str, float]] = {
    "s": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6},
    "V": {"V": 1.0, "mV": 1e-3},
    "m": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6},
    "Pa": {"Pa": 1.0, "hPa": 1e2, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "mbar": 1e2, "psi": 6894.757293168},
    "N": {"N": 1.0, "kN": 1e3},
}

_GAUGE = re.compile(r"(\bg\b|gauge|\(g\)|barg|psig)", flags=re.IGNORECASE)


def unit_factor(si: str, unit: str, what: str, where: str, needs: str = "pneuservo") -> float:
    """Factor from ``unit`` to the SI unit ``si`` (a key of :data:`UNIT_FACTORS`) of the signal ``what``.

    Parameters
    ----------
    si : str
        The signal's SI unit: ``"s"``, ``"V"``, ``"m"``, ``"Pa"`` or ``"N"``.
    unit : str
        The unit the file declares (surrounding blanks ignored).
    what : str
        The signal's name, for the message.
    where : str
        The file (or table) that declares it, for the message.
    needs : str
        Who needs absolute pressures, for the message of a gauge unit.

    Raises
    ------
    ParameterError
        A gauge pressure, or a unit not in the table for ``si`` (one line listing the allowed units).
    """
    text = unit.strip()
    if si == "Pa" and _GAUGE.search(text):
        raise ParameterError(f"{where}: {what} is in {unit!r}, a gauge pressure; {needs} needs absolute "
                             "pressures (add the atmospheric pressure)")
    table = UNIT_FACTORS[si]
    if text not in table:
        raise ParameterError(f"{where}: {what} is in {unit!r}; allowed units for it: {', '.join(table)}")
    return table[text]
