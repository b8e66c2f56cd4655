"""Clocks and pacers: absolute deadlines ``t0 + k·T`` on CLOCK_MONOTONIC.

The measurements on this kind of machine (docs/realtime.md, "Timing") chose the default:
sleep with an *absolute* ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` (a relative
sleep accumulates its own latency; the standard library has no absolute sleep, so it is
called through ctypes) until ``spin`` (200 µs) before the deadline, then busy-wait on the
clock. A whole-period spin is kept as an option but refused with SCHED_FIFO (RT throttling
stalls it for ~50 ms every second).

A pacer never catches up: when a wake-up is more than ``late_limit`` periods late, every
deadline already past counts as missed and the pacer waits for the next one still ahead
(ros2_control's policy). The controller is then given the time of the sample actually read,
never the wall time, because it integrates with a fixed ``dt``.

:class:`MonotonicClock` is the real clock; :class:`FakeClock` is the injectable one the
overrun tests drive (simple-pid's ``time_fn`` idea).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import time
from typing import Protocol

__all__ = ["Clock", "DeviceSchedule", "MonotonicClock", "FakeClock", "Pacer", "SleepSpinPacer", "SleepPacer", "SpinPacer", "FreePacer",
           "DevicePacer", "make_pacer", "clock_nanosleep_available"]

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc_nanosleep():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


_NANOSLEEP = _libc_nanosleep()


def clock_nanosleep_available() -> bool:
    """True if libc's ``clock_nanosleep`` could be loaded (Linux, other POSIX systems)."""
    return _NANOSLEEP is not None


class Clock(Protocol):
    """What the loop needs of a clock: ``now_ns()`` and ``sleep_until_ns(t)`` (both ns, CLOCK_MONOTONIC)."""

    def now_ns(self) -> int: ...

    def sleep_until_ns(self, t_ns: int) -> None: ...


class MonotonicClock:
    """CLOCK_MONOTONIC (``time.monotonic_ns``) and an absolute ``clock_nanosleep`` on it."""

    def __init__(self) -> None:
        self.now_ns = time.monotonic_ns  # bound once: one attribute lookup less per call
        self._ts = _Timespec()
        self._ref = ctypes.byref(self._ts)

    def sleep_until_ns(self, t_ns: int) -> None:
        """Sleep until ``t_ns`` (absolute). A signal ends the sleep early; the caller checks the time."""
        if _NANOSLEEP is None:  # pragma: no cover - no libc clock_nanosleep: a relative sleep
            rest = t_ns - time.monotonic_ns()
            if rest > 0:
                time.sleep(rest * 1e-9)
            return
        ts = self._ts
        ts.tv_sec, ts.tv_nsec = divmod(t_ns, 1_000_000_000)
        ret = _NANOSLEEP(_CLOCK_MONOTONIC, _TIMER_ABSTIME, self._ref, None)
        if ret not in (0, errno.EINTR):  # pragma: no cover - only EINVAL / EFAULT, programming errors
            raise OSError(ret, f"clock_nanosleep: {errno.errorcode.get(ret, ret)}")


class FakeClock:
    """A clock for tests: time moves only when slept on, when advanced, or by ``tick_ns`` per reading.

    Parameters
    ----------
    start_ns : int
        Initial time, ns.
    tick_ns : int
        Added at every :meth:`now_ns` call (lets a spin-wait end), ns.
    """

    def __init__(self, start_ns: int = 1_000_000_000, tick_ns: int = 1_000):
        self.t = int(start_ns)
        self.tick_ns = int(tick_ns)
        self.sleeps = 0

    def now_ns(self) -> int:
        self.t += self.tick_ns
        return self.t

    def sleep_until_ns(self, t_ns: int) -> None:
        self.sleeps += 1
        if t_ns > self.t:
            self.t = int(t_ns)

    def advance(self, dt_ns: int) -> None:
        """Move time forward by ``dt_ns`` (a stall, a slow read)."""
        self.t += int(dt_ns)


class Pacer:
    """Waits for deadline ``k``; after :meth:`wait`, ``late_ns`` is the wake lateness and ``missed``
    the number of deadlines skipped to get there.

    Parameters
    ----------
    period_ns : int
        Control period, ns.
    clock : Clock
        The clock.
    late_limit : float
        A wake-up later than this many periods counts the deadline as missed.
    """

    #: the backend's read paces the loop (no waiting here)
    device = False
    #: the name of the strategy (for reports)
    strategy = ""

    def __init__(self, period_ns: int, clock: Clock, late_limit: float = 0.5):
        self.period_ns = int(period_ns)
        self.clock = clock
        self.late_limit_ns = int(late_limit * period_ns)
        self.t0_ns = 0
        self.late_ns = 0
        self.missed = 0

    def start(self, t0_ns: int) -> None:
        """Deadline 0 is at ``t0_ns``."""
        self.t0_ns = int(t0_ns)

    def deadline(self, k: int) -> int:
        """Absolute time of deadline ``k``, ns."""
        return self.t0_ns + k * self.period_ns

    def _skip(self, k: int, now: int) -> int:
        """The first deadline index ≥ k that ``now`` is not more than late_limit past; sets ``missed``."""
        late = now - (self.t0_ns + k * self.period_ns)
        if late <= self.late_limit_ns:
            self.missed = 0
            return k
        # ceil((late − limit) / T) deadlines are past beyond the limit: skip them, never catch up
        skip = -((self.late_limit_ns - late) // self.period_ns)
        self.missed = skip
        return k + skip

    def wait(self, k: int) -> int:
        """Wait for deadline ``k`` (or the first one not missed beyond ``late_limit``); returns its index."""
        now = self.clock.now_ns()
        k = self._skip(k, now)
        d = self.t0_ns + k * self.period_ns
        self.late_ns = self._wait_until(d, now) - d
        return k

    def _wait_until(self, d: int, now: int) -> int:  # pragma: no cover - abstract
        """Wait from ``now`` to the deadline ``d`` (ns, absolute); returns the clock's time when it is reached."""
        raise NotImplementedError


class SleepSpinPacer(Pacer):
    """Absolute clock_nanosleep until ``spin_ns`` before the deadline, then spin on the clock."""

    strategy = "sleep_spin"

    def __init__(self, period_ns: int, clock: Clock, late_limit: float = 0.5, spin_ns: int = 200_000):
        super().__init__(period_ns, clock, late_limit)
        self.spin_ns = int(spin_ns)

    def _wait_until(self, d: int, now: int) -> int:
        clock = self.clock
        wake_sleep = d - self.spin_ns
        while now < wake_sleep:  # a signal may end a sleep early: sleep again
            clock.sleep_until_ns(wake_sleep)
            now = clock.now_ns()
        while now < d:
            now = clock.now_ns()
        return now


class SleepPacer(Pacer):
    """Absolute clock_nanosleep to the deadline (no spin)."""

    strategy = "sleep"

    def _wait_until(self, d: int, now: int) -> int:
        clock = self.clock
        while now < d:  # a signal may end a sleep early: sleep again
            clock.sleep_until_ns(d)
            now = clock.now_ns()
        return now


class SpinPacer(Pacer):
    """Busy-wait the whole way to the deadline (refused with SCHED_FIFO, see the module docstring)."""

    strategy = "spin"

    def _wait_until(self, d: int, now: int) -> int:
        clock = self.clock
        while now < d:
            now = clock.now_ns()
        return now


class FreePacer(Pacer):
    """No waiting: each period starts when the previous ends (simulation faster than real time, tests)."""

    strategy = "free"

    def wait(self, k: int) -> int:
        self.missed = 0
        self.late_ns = 0
        return k


class DevicePacer(FreePacer):
    """No waiting: the backend's read blocks on the device clock (NI sample clock, LJM interval,
    a free-running HIL plant). Sleeping here as well would lose whole periods."""

    device = True
    strategy = "device"


class DeviceSchedule:
    """The lateness of device-paced samples: each sample's host read time against the device's schedule.

    The schedule's origin is the earliest ``t_read − index · T`` seen so far (the sample read with the least
    delay); a sample's lateness is its own ``t_read − index · T`` less that origin, s.
    """

    def __init__(self, period_ns: int):
        self.period_ns = int(period_ns)
        self.origin_ns: int | None = None

    def lateness(self, index: int, t_read_ns: int) -> float:
        """Lateness of sample ``index`` read at host time ``t_read_ns`` (ns), s (0 for the earliest so far)."""
        origin = t_read_ns - index * self.period_ns
        if self.origin_ns is None or origin < self.origin_ns:
            self.origin_ns = origin
        return (origin - self.origin_ns) * 1e-9


def make_pacer(strategy: str, period: float, clock: Clock, late_limit: float = 0.5, spin: float = 200e-6) -> Pacer:
    """The pacer of a resolved strategy name (``sleep_spin``, ``sleep``, ``spin``, ``free``, ``device``).

    Parameters
    ----------
    strategy : str
        Strategy name (``auto`` must be resolved by the caller).
    period : float
        Control period, s.
    clock : Clock
        The clock.
    late_limit : float
        Periods of lateness before a deadline counts as missed.
    spin : float
        ``sleep_spin``: spin time before each deadline, s.
    """
    period_ns = int(round(period * 1e9))
    if strategy == "sleep_spin":
        return SleepSpinPacer(period_ns, clock, late_limit, int(round(spin * 1e9)))
    classes = {"sleep": SleepPacer, "spin": SpinPacer, "free": FreePacer, "device": DevicePacer}
    if strategy not in classes:
        raise ValueError(f"make_pacer: unknown strategy {strategy!r}")
    return classes[strategy](period_ns, clock, late_limit)
