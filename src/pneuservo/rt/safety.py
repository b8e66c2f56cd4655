"""When the rig goes to the safe state (both valves at 5 V), and the signals that ask for it.

:class:`SafetyMonitor` holds the rules of ``[io.safety]``: 3 missed periods in a row, more
than 1 % of the periods of any 1 s window missed, a measurement outside the position or
pressure limits (or not a number), the controller's fault flag held for a few samples,
duplicate / out-of-order / malformed packets, the plant side's own watchdog, and the
operator's Stop in ``pneuservo view`` (exit code :data:`EXIT_SAFE_STATE`). A rule that
fires is a :class:`Trip` (reason, sample, time, message); the safe state latches: nothing
but an explicit :meth:`SafetyMonitor.reset` between runs leaves it.

:class:`StopSignals` turns SIGINT and SIGTERM into a request the loop reads once per period
(it then trips with that reason); a second signal stops at once: the handler calls the
backend's ``safe()`` and raises :class:`ImmediateStop` through the loop, whose ``finally``
sends 5 V again and closes the log.
"""

from __future__ import annotations

import collections
import math
import signal
import threading
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Callable

from .drain import STOP_WRITE_FAILED
from .io import StatusFlag

__all__ = ["TripReason", "Trip", "SafetyMonitor", "StopSignals", "ImmediateStop", "exit_code_for",
           "EXIT_OK", "EXIT_FAILURE", "EXIT_SAFE_STATE"]

# plain ints for the per-period checks (an IntEnum attribute costs ~50 ns)
_WATCHDOG, _PLANT_FAULT, _PLANT_STOPPED = (int(StatusFlag.PLANT_WATCHDOG), int(StatusFlag.PLANT_FAULT),
                                           int(StatusFlag.PLANT_STOPPED))

#: the run ended as asked
EXIT_OK = 0
#: a failure: the device or link failed, or an unexpected error
EXIT_FAILURE = 1
#: a safety rule sent the rig to the safe state (misses, limits, controller fault, link faults)
EXIT_SAFE_STATE = 3


class TripReason(IntEnum):
    """Why the runtime went to the safe state (the log's ``trip`` column)."""

    NONE = 0
    CONSECUTIVE_MISSES = 1
    MISS_RATE = 2
    POSITION_LIMIT = 3
    PRESSURE_LIMIT = 4
    SENSOR_INVALID = 5
    CONTROLLER_FAULT = 6
    BACKEND_ERROR = 7
    LINK_FAULT = 8
    PLANT_WATCHDOG = 9
    SIGINT = 10
    SIGTERM = 11
    EXCEPTION = 12
    OPERATOR_STOP = 13  #: Stop pressed in ``pneuservo view`` (the recorder's stop word, :mod:`pneuservo.rt.feed`)


def exit_code_for(reason: TripReason) -> int:
    """Process exit code of a run that ended with ``reason`` (128 + signal number for signals)."""
    if reason is TripReason.NONE:
        return EXIT_OK
    if reason is TripReason.SIGINT:
        return 128 + signal.SIGINT
    if reason is TripReason.SIGTERM:
        return 128 + signal.SIGTERM
    if reason in (TripReason.BACKEND_ERROR, TripReason.EXCEPTION):
        return EXIT_FAILURE
    return EXIT_SAFE_STATE


@dataclass(frozen=True)
class Trip:
    """A safety rule that fired: why, at which sample and time, in words."""

    reason: TripReason
    index: int
    t: float
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"reason": self.reason.name.lower(), "code": int(self.reason), "index": self.index,
                "t": self.t, "message": self.message}


class _Window:
    """Events counted over a sliding window of periods (misses, bad packets): O(1) per event."""

    def __init__(self, length: int):
        self.length = max(1, int(length))
        self.events: collections.deque[int] = collections.deque()

    def add(self, k: int, n: int = 1) -> int:
        """Add ``n`` events at period ``k``; returns the count within the last ``length`` periods."""
        ev = self.events
        for _ in range(min(n, self.length + 1)):
            ev.append(k)
        while ev and ev[0] <= k - self.length:
            ev.popleft()
        return len(ev)


class SafetyMonitor:
    """The rules of ``[io.safety]`` for a loop of period ``period`` s (see the module docstring)."""

    def __init__(self, safety: Any, period: float):
        self.cfg = safety
        self.period = period
        window = int(round(safety.miss_window / period))
        self._misses = _Window(window)
        self._links = _Window(window)
        self.max_misses_in_window = math.floor(safety.max_miss_fraction * window)
        self._limits = (safety.x_min, safety.x_max, safety.p_min, safety.p_max)  # m, m, Pa, Pa: one lookup a period
        self.consecutive = 0
        self.total_misses = 0
        self.total_link_faults = 0
        self.fault_run = 0
        #: packets the backend discarded so far (duplicate, out of order, malformed): the log's ``anomalies``
        self.discarded = 0
        self.trip: Trip | None = None

    @property
    def safe(self) -> bool:
        """True once any rule fired (latched)."""
        return self.trip is not None

    def reset(self) -> None:
        """Leave the safe state: only between runs, by an operator's explicit decision."""
        self.trip = None
        self.consecutive = 0
        self.fault_run = 0

    def fire(self, reason: TripReason, index: int, message: str) -> Trip:
        """Record a trip (the first one is kept: the state is latched)."""
        if self.trip is None:
            self.trip = Trip(reason, int(index), index * self.period, message)
        return self.trip

    # ------------------------------------------------------------------ rules (each returns True when it trips)
    def missed(self, k: int, n: int, why: str) -> bool:
        """``n`` periods missed at period ``k`` (``why``: what was missed, for the message)."""
        self.consecutive += n
        self.total_misses += n
        in_window = self._misses.add(k, n)
        cfg = self.cfg
        if self.consecutive >= cfg.max_consecutive_misses:
            self.fire(TripReason.CONSECUTIVE_MISSES, k, f"{self.consecutive} periods missed in a row "
                      f"(limit {cfg.max_consecutive_misses}; last: {why})")
            return True
        if in_window > self.max_misses_in_window:
            self.fire(TripReason.MISS_RATE, k, f"{in_window} periods missed within {cfg.miss_window:g} s "
                      f"(limit {cfg.max_miss_fraction:.2%} = {self.max_misses_in_window}; last: {why})")
            return True
        return False

    def on_time(self) -> None:
        """A period ran on time: the run of consecutive misses ends."""
        self.consecutive = 0

    def link_faults(self, k: int, n: int, last: str) -> bool:
        """``n`` discarded packets at period ``k``."""
        self.total_link_faults += n
        count = self._links.add(k, n)
        if count >= self.cfg.link_fault_limit:
            self.fire(TripReason.LINK_FAULT, k, f"{count} duplicate, out-of-order or malformed packets within "
                      f"{self.cfg.miss_window:g} s (limit {self.cfg.link_fault_limit}; last: {last})")
            return True
        return False

    def measurement(self, k: int, x: float, p1: float, p2: float) -> bool:
        """Check one measurement against the limits; NaN and infinity are invalid."""
        cfg = self.cfg
        if cfg.x_min <= x <= cfg.x_max and cfg.p_min <= p1 <= cfg.p_max and cfg.p_min <= p2 <= cfg.p_max:
            return False
        if not (math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)):
            self.fire(TripReason.SENSOR_INVALID, k, f"sensor value not a number at sample {k}: "
                      f"x = {x!r} m, p1 = {p1!r} Pa, p2 = {p2!r} Pa")
        elif not cfg.x_min <= x <= cfg.x_max:
            self.fire(TripReason.POSITION_LIMIT, k, f"position {x * 1e3:.3f} mm outside the limits "
                      f"[{cfg.x_min * 1e3:g}, {cfg.x_max * 1e3:g}] mm at sample {k}")
        else:
            which, bad = ("p1", p1) if not cfg.p_min <= p1 <= cfg.p_max else ("p2", p2)
            self.fire(TripReason.PRESSURE_LIMIT, k, f"pressure {which} = {bad / 1e3:.1f} kPa outside the limits "
                      f"[{cfg.p_min / 1e3:g}, {cfg.p_max / 1e3:g}] kPa at sample {k}")
        return True

    # ------------------------------------------------------------------ one period's checks
    def check_sample(self, k: int, x: float, p1: float, p2: float, status: int, discarded: int, link: Any) -> None:
        """The rules on sample ``k`` as read: position ``x`` (m) and pressures ``p1``, ``p2`` (Pa abs) within the
        limits, the ``discarded`` packets its read dropped (link faults; ``link.last_anomaly``, if the backend has
        one, names the last), and the plant's ``status`` word (:class:`~pneuservo.rt.io.StatusFlag`: its
        watchdog, a diverged simulated plant, a Stop on the HIL plant server). Call it while not :attr:`safe`."""
        x_min, x_max, p_min, p_max = self._limits
        if not (x_min <= x <= x_max and p_min <= p1 <= p_max and p_min <= p2 <= p_max):
            self.measurement(k, x, p1, p2)
        if discarded:
            self.discarded += discarded
            self.link_faults(k, discarded, getattr(link, "last_anomaly", ""))
        if not status:
            pass
        elif status & _WATCHDOG:
            self.fire(TripReason.PLANT_WATCHDOG, k, "the plant's own watchdog fired (it went to 5 V after silent "
                      "periods)")
        elif status & _PLANT_FAULT:
            self.fire(TripReason.BACKEND_ERROR, k, "the plant reports a fault (simulated plant diverged)")
        elif status & _PLANT_STOPPED:
            self.fire(TripReason.OPERATOR_STOP, k, "Stop pressed in pneuservo view on the HIL plant server (it holds "
                      "both valves at 5 V)")

    def check_requests(self, k: int, signum: int, stop_word: int) -> None:
        """The requests to stop at sample ``k``: a SIGINT/SIGTERM received (``signum``, 0: none), else the log
        writer's ``stop_word`` (:data:`~pneuservo.rt.drain.STOP_WRITE_FAILED`: it could not write the log; any
        other non-zero value: Stop pressed in ``pneuservo view``)."""
        if signum:
            reason = StopSignals.reason(signum)
            self.fire(reason, k, f"{reason.name} received")
        elif stop_word:
            if stop_word == STOP_WRITE_FAILED:
                self.fire(TripReason.EXCEPTION, k, "the log writer could not write the log (its error above)")
            else:
                self.fire(TripReason.OPERATOR_STOP, k, "Stop pressed in pneuservo view")

    def read_timed_out(self, k: int, discarded: int, why: str, link: Any) -> None:
        """No sample within the read's timeout at period ``k`` (``why``: the backend's words): a missed period,
        and the ``discarded`` packets the read dropped before it gave up (link faults while not yet :attr:`safe`;
        ``link.last_anomaly`` names the last)."""
        if discarded:
            self.discarded += discarded
            if self.trip is None:
                self.link_faults(k, discarded, getattr(link, "last_anomaly", ""))
        self.missed(k, 1, why)

    def check_controller_fault(self, k: int, state: Any, fault_index: int, code_index: int) -> None:
        """The controller's fault flag ``state[fault_index]`` after its step at sample ``k`` (its fault code at
        ``code_index``, −1: none): :meth:`controller_fault` when set; a clear flag ends a run of faults."""
        if state[fault_index] != 0.0:
            self.controller_fault(k, True, state[code_index] if code_index >= 0 else math.nan)
        elif self.fault_run:
            self.fault_run = 0

    def controller_fault(self, k: int, faulted: bool, code: float) -> bool:
        """The controller's fault flag for this sample; trips once it has been held long enough."""
        if not faulted:
            self.fault_run = 0
            return False
        self.fault_run += 1
        if self.fault_run >= self.cfg.controller_fault_samples:
            self.fire(TripReason.CONTROLLER_FAULT, k, f"controller fault flag held for {self.fault_run} samples "
                      f"(fault code {int(code) if math.isfinite(code) else code})")
            return True
        return False


class ImmediateStop(BaseException):
    """A second SIGINT/SIGTERM: leave the loop at once (a BaseException: no ``except Exception`` catches it)."""

    def __init__(self, signum: int):
        super().__init__(f"second {signal.Signals(signum).name}: stopped at once")
        self.signum = signum


class StopSignals:
    """SIGINT/SIGTERM handlers for the duration of a run (main thread only; restored afterwards).

    Parameters
    ----------
    on_second : callable
        Called from the handler of a second signal before :class:`ImmediateStop` is raised
        (the backend's ``safe()``).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_second: Callable[[], None]):
        self.on_second = on_second
        self.requested = 0
        #: before the loop runs (opening the backend, connecting to a HIL server) there is no
        #: control to wind down: the first signal stops at once, as a second one does later
        self.immediate = False
        self._previous: dict[int, Any] = {}

    @property
    def installed(self) -> bool:
        return bool(self._previous)

    def install(self) -> bool:
        """Install the handlers; False (nothing installed) outside the main thread."""
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)
        return True

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested or self.immediate:
            try:
                self.on_second()
            finally:
                raise ImmediateStop(signum)
        self.requested = signum

    @staticmethod
    def reason(signum: int) -> TripReason:
        return TripReason.SIGINT if signum == signal.SIGINT else TripReason.SIGTERM
