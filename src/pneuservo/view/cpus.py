"""The view's CPUs: kept off the CPU(s) a run's loop is pinned to (``[io.timing] cpu``).

On a kernel without full preemption (``Dynamic Preempt: none`` or ``voluntary``, as on most
distribution and VM kernels) a process in a system call holds its CPU until it reaches a
preemption point, whatever the loop's priority; a page, a WebSocket send or a log read of
the view on the loop's CPU then delays the loop's wake-up. Off that CPU, nothing of the view
is in its way (measured in docs/view.md, "The loop's lateness with a browser attached").

``auto`` (the default): the view follows the runs' live feed, whose HELLO carries the CPUs
the loop's process may run on (:func:`pneuservo.rt.feed.loop_cpus`); once a run on this
machine pinned its loop to some of the view's CPUs, the view moves itself (every thread) to
the others, and stays there until a later run pins a different CPU; with several pinned runs
at once it keeps off all their CPUs (or, when they cover every CPU, stays where it is). A run that does not pin
its loop leaves the view where it is. ``none``: never move. A list (``1``, ``2,3``): those
CPUs from the start.
"""

from __future__ import annotations

import os
import socket
import time
from typing import Any, Callable

from ..params import ParameterError

__all__ = ["CpuKeeper", "parse_avoid"]

#: a loop whose HELLO (sent once a second) has not come for this long has ended, s
_LIVE_S = 5.0


def _allowed() -> set[int]:
    return set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else set()


def parse_avoid(text: str) -> str | frozenset[int]:
    """``--avoid-cpus`` as ``"auto"``, ``"none"`` or the CPUs named.

    Raises
    ------
    ParameterError
        Not ``auto``, ``none`` or CPU numbers of this machine leaving the view at least one.
    """
    value = text.strip().lower()
    if value in ("auto", "none"):
        return value
    allowed = _allowed()
    shown = ",".join(str(c) for c in sorted(allowed))
    try:
        cpus = frozenset(int(part) for part in value.split(",") if part.strip())
    except ValueError:
        cpus = frozenset()
    if not cpus:
        raise ParameterError(f"--avoid-cpus {text}: expected auto, none or CPU numbers such as 1 or 2,3 "
                             f"(this view may use CPUs {shown})")
    if not cpus <= allowed or cpus == allowed:
        raise ParameterError(f"--avoid-cpus {text}: allowed are CPUs among {shown}, leaving the view at least one")
    return cpus


class CpuKeeper:
    """Moves the view's threads off the loop's CPUs (see the module docstring).

    Parameters
    ----------
    mode : str or frozenset of int
        What :func:`parse_avoid` returned.
    say : callable
        ``say(level, text)``: a line on the terminal.
    """

    def __init__(self, mode: str | frozenset[int], say: Callable[[str, str], None]):
        self.mode = mode
        self.say = say
        self.allowed = _allowed()
        self.avoided: frozenset[int] = frozenset()
        #: feed session → (CPUs its loop is pinned to, time of its last HELLO)
        self._pinned: dict[Any, tuple[frozenset[int], float]] = {}

    def start(self) -> None:
        """Apply an explicit list (``--avoid-cpus 1``)."""
        if isinstance(self.mode, frozenset):
            self.avoid(self.mode, "--avoid-cpus")

    def hello(self, body: dict[str, Any], nonce: Any = None) -> None:
        """A run's HELLO (``nonce``: its feed session): in ``auto`` mode, keep off the CPUs its loop is
        pinned to (if it is, on this machine), and off those of every other loop still sending
        HELLOs (once a second): two pinned runs at once must not move the view onto each other's CPU."""
        if self.mode != "auto" or body.get("host") not in ("", socket.gethostname()):
            return
        cpus = body.get("loop_cpus")
        if not isinstance(cpus, list) or not all(isinstance(c, int) for c in cpus):
            return
        loop = frozenset(cpus) & self.allowed
        if not loop or loop == self.allowed:
            return  # not pinned: the view stays where it is
        now = time.monotonic()
        self._pinned[nonce] = (loop, now)
        for key in [k for k, (_, seen) in self._pinned.items() if now - seen > _LIVE_S]:
            del self._pinned[key]
        pinned = frozenset().union(*(c for c, _ in self._pinned.values()))
        if pinned == self.allowed:
            # the live loops cover every CPU: no place is off them all, so the view stays where it
            # is (moving each second would put it on each loop's CPU in turn), or keeps off this one
            if self.avoided:
                return
            pinned = loop
        if pinned != self.avoided:
            many = len(self._pinned) > 1
            self.avoid(pinned, f"{len(self._pinned)} pinned loops run there" if many
                       else f"the loop of {body.get('title', 'a run')} is pinned there")

    def avoid(self, cpus: frozenset[int], why: str) -> bool:
        """Every thread of this process to the allowed CPUs but ``cpus``; False if that is not possible."""
        target = self.allowed - cpus
        if not target or not hasattr(os, "sched_setaffinity"):
            return False
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            tids = [0]
        moved = False
        for tid in tids:
            try:
                os.sched_setaffinity(tid, target)
                moved = True
            except OSError:  # a thread that just ended
                pass
        if moved:
            self.avoided = cpus
            self.say("info", f"keeping off CPU {','.join(str(c) for c in sorted(cpus))} ({why}): the view runs on "
                     f"CPU {','.join(str(c) for c in sorted(target))}")
        return moved
