"""Optional real-time settings of the loop's process, each reported as applied or not, all undone after the run.

* CPU affinity (``sched_setaffinity``): the loop stays on one CPU (its cache stays warm);
* ``SCHED_FIFO`` at a priority: ordinary processes no longer preempt the loop;
* ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in the loop;
* ``PR_SET_TIMERSLACK`` = 1 ns: the kernel wakes a sleep on time instead of batching wake-ups;
* the garbage collector collected, frozen and disabled: no collection pause during the run.

These change the whole process, so they are applied only when asked for
(``io.timing.realtime``) and :meth:`RealtimeSettings.restore` puts every one back. A setting
that is not permitted (no root, no CAP_SYS_NICE, a memlock limit) is reported with the reason
and the fix, and the run goes on without it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass
from typing import Any

__all__ = ["SettingResult", "RealtimeSettings", "kernel_description"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


@dataclass(frozen=True)
class SettingResult:
    """One real-time setting: whether it was applied, and what happened."""

    name: str
    applied: bool
    detail: str

    def line(self) -> str:
        return f"{self.name}: {'applied' if self.applied else 'NOT applied'} ({self.detail})"


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def kernel_description() -> dict[str, Any]:
    """Kernel release, whether it is PREEMPT_RT, the RT throttling budget and the load average."""
    uname = os.uname()
    preempt = "PREEMPT_RT" in uname.version or os.path.exists("/sys/kernel/realtime")
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us", encoding="ascii") as fh:
            rt_runtime = int(fh.read().strip())
    except (OSError, ValueError):
        rt_runtime = None
    return {"release": uname.release, "version": uname.version, "machine": uname.machine,
            "preempt_rt": preempt, "sched_rt_runtime_us": rt_runtime, "cpus": os.cpu_count(),
            "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


class RealtimeSettings:
    """Apply the settings of a :class:`~pneuservo.rt.config.TimingConfig` and undo them afterwards."""

    def __init__(self) -> None:
        self.results: list[SettingResult] = []
        self._undo: list[Any] = []

    def apply(self, timing: Any) -> list[SettingResult]:
        """Apply what ``timing`` asks for; returns one :class:`SettingResult` per setting tried."""
        if timing.cpu >= 0:
            self._affinity(int(timing.cpu))
        if timing.timer_slack:
            self._timer_slack(int(round(timing.timer_slack * 1e9)))
        if timing.lock_memory:
            self._mlockall()
        if timing.freeze_gc:
            self._freeze_gc()
        self._fifo(int(timing.priority))  # last: the slow steps above run at normal priority
        return list(self.results)

    def restore(self) -> None:
        """Undo every applied setting, last first. Never raises."""
        while self._undo:
            name, undo = self._undo.pop()
            try:
                undo()
            except Exception as exc:  # restoring must not mask the run's own outcome, but is said
                import sys

                print(f"real-time settings: restoring {name} failed ({type(exc).__name__}: {exc})", file=sys.stderr,
                      flush=True)

    # ------------------------------------------------------------------ the settings
    def _ok(self, name: str, detail: str, undo) -> None:
        self.results.append(SettingResult(name, True, detail))
        self._undo.append((name, undo))

    def _no(self, name: str, detail: str) -> None:
        self.results.append(SettingResult(name, False, detail))

    def _affinity(self, cpu: int) -> None:
        if not hasattr(os, "sched_setaffinity"):
            return self._no("cpu affinity", "not available on this system")
        before = os.sched_getaffinity(0)
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, ValueError) as exc:
            return self._no("cpu affinity", f"cannot pin to CPU {cpu}: {exc} (CPUs allowed: {sorted(before)})")
        self._ok("cpu affinity", f"pinned to CPU {cpu}", lambda: os.sched_setaffinity(0, before))

    def _fifo(self, priority: int) -> None:
        if not hasattr(os, "sched_setscheduler"):
            return self._no("SCHED_FIFO", "not available on this system")
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except PermissionError:
            return self._no("SCHED_FIFO", "not permitted: run as root, give python CAP_SYS_NICE, or set an rtprio "
                                          "limit in /etc/security/limits.conf")
        except OSError as exc:
            return self._no("SCHED_FIFO", f"refused: {exc}")
        budget = kernel_description()["sched_rt_runtime_us"]
        note = f"; RT throttling leaves {budget / 1e4:.0f} % of each second to SCHED_FIFO" if budget and budget > 0 else ""
        self._ok("SCHED_FIFO", f"priority {priority}{note}", lambda: os.sched_setscheduler(0, policy, param))

    def _mlockall(self) -> None:
        try:
            libc = _libc()
        except OSError as exc:  # pragma: no cover
            return self._no("mlockall", f"no libc: {exc}")
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            why = {1: "not permitted (needs root or CAP_IPC_LOCK)",
                   12: "the memlock limit is too small (ulimit -l; /etc/security/limits.conf memlock)"}
            return self._no("mlockall", why.get(err, os.strerror(err)))
        self._ok("mlockall", "current and future pages locked", lambda: libc.munlockall())

    def _timer_slack(self, slack_ns: int) -> None:
        try:
            libc = _libc()
            before = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
            ret = libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0)
        except (OSError, AttributeError) as exc:  # pragma: no cover - not Linux
            return self._no("timer slack", f"prctl not available: {exc}")
        if ret != 0:
            return self._no("timer slack", os.strerror(ctypes.get_errno()))
        self._ok("timer slack", f"{slack_ns} ns (was {before} ns)",
                 lambda: libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(max(before, 1)), 0, 0, 0))

    def _freeze_gc(self) -> None:
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()

        def undo() -> None:
            gc.unfreeze()
            if was_enabled:
                gc.enable()

        self._ok("gc frozen", "collected, frozen and disabled for the run", undo)
