"""Fault-injection rules of the HIL plant server: what goes wrong with which measurement packets.

A rule is ``kind@start[:count[:value]]``: from sample ``start`` on, for ``count`` samples
(0: to the end of the session); the packet rules (``drop``, ``delay``, ``duplicate``,
``reorder``) count measurement packets instead, the same in both modes (in lockstep a
retransmission is a packet too: :mod:`pneuservo.rt.hil` applies them):

=============== ===========================================================================
``drop``        the measurement packet is not sent
``delay``       it is sent ``value`` seconds late (default 0.1 s)
``duplicate``   it is sent twice
``reorder``     it arrives after a newer one (free-running: packets j and j+1 swap; lockstep,
                where only one packet is in flight: packet j−1 is sent again after packet j)
``silent``      the server stops answering at all (drops every packet and ignores commands)
``nan``         the measured position is NaN
``out_of_range`` the measured p1 is ``value`` Pa (default 2 MPa, above any sensor's range)
``crash``       the server process dies (``os._exit``) at the first packet it sends from the
                sample on (a free-running server that missed periods skips sample numbers)
=============== ===========================================================================

The server takes rules from its command line (``--fault``) and, when started with test
hooks, from the client's RESET packet (``[io.udp] faults``), so one server process can
serve a test suite's sessions, each with its own faults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..params import ParameterError

__all__ = ["FAULT_KINDS", "FaultRule", "FaultPlan", "parse_fault"]

FAULT_KINDS = ("drop", "delay", "duplicate", "reorder", "silent", "nan", "out_of_range", "crash")
_DEFAULT_VALUE = {"delay": 0.1, "out_of_range": 2e6}


@dataclass(frozen=True)
class FaultRule:
    """One rule (see the module docstring)."""

    kind: str
    start: int
    count: int = 1
    value: float = math.nan

    def covers(self, j: int) -> bool:
        """True if sample ``j`` is affected."""
        return j >= self.start and (self.count == 0 or j < self.start + self.count)

    def text(self) -> str:
        tail = "" if math.isnan(self.value) else f":{self.value:g}"
        return f"{self.kind}@{self.start}:{self.count}{tail}"


def parse_fault(text: str) -> FaultRule:
    """A :class:`FaultRule` from ``kind@start[:count[:value]]``; errors are one-line ParameterErrors."""
    where = f"fault rule {text!r}"
    kind, sep, rest = str(text).strip().partition("@")
    if not sep or kind not in FAULT_KINDS:
        raise ParameterError(f"{where}: expected kind@start[:count[:value]] with kind one of {', '.join(FAULT_KINDS)}")
    parts = rest.split(":")
    if not 1 <= len(parts) <= 3:
        raise ParameterError(f"{where}: expected kind@start[:count[:value]]")
    if len(parts) == 3 and kind not in _DEFAULT_VALUE:
        raise ParameterError(f"{where}: {kind} takes no value (only {' and '.join(_DEFAULT_VALUE)} do); "
                             f"expected {kind}@start[:count]")
    try:
        start = int(parts[0])
        count = int(parts[1]) if len(parts) > 1 and parts[1] != "" else 1
        value = float(parts[2]) if len(parts) > 2 else _DEFAULT_VALUE.get(kind, math.nan)
    except ValueError:
        raise ParameterError(f"{where}: start and count must be whole numbers, value a number") from None
    if start < 0 or count < 0:
        raise ParameterError(f"{where}: start and count must not be negative (count 0: to the end)")
    if kind == "delay" and not (math.isfinite(value) and 0.0 < value <= 60.0):
        raise ParameterError(f"{where}: the delay must be in (0, 60] s")
    if kind == "out_of_range" and not math.isfinite(value):
        raise ParameterError(f"{where}: the value must be a finite pressure in Pa")
    return FaultRule(kind, start, count, value)


class FaultPlan:
    """The rules of one session; :meth:`active` answers "does rule kind X apply to sample j"."""

    def __init__(self, rules: tuple[FaultRule, ...] | list[FaultRule] = ()):
        self.rules = tuple(rules)
        self._kinds = {r.kind for r in self.rules}
        self.applied: dict[str, int] = {}

    @classmethod
    def from_texts(cls, texts) -> "FaultPlan":
        return cls([parse_fault(t) for t in texts])

    def __bool__(self) -> bool:
        return bool(self.rules)

    def active(self, kind: str, j: int, *, reached: bool = False) -> FaultRule | None:
        """The first rule of ``kind`` covering sample ``j`` (counted in :attr:`applied`), or None.

        ``reached``: the first whose start ``j`` has reached, its count ignored: for a fault that
        happens once and for all, which a free-running server skipping sample numbers must not miss.
        """
        if kind not in self._kinds:
            return None
        for r in self.rules:
            if r.kind == kind and (j >= r.start if reached else r.covers(j)):
                self.applied[kind] = self.applied.get(kind, 0) + 1
                return r
        return None

    def texts(self) -> list[str]:
        return [r.text() for r in self.rules]
