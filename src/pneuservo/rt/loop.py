"""The real-time loop: wait for the deadline, read, check, step the controller, write, log.

Per period (the order of ``sim/closed_loop.py``'s loop, with the rig outside):

1. the pacer waits for deadline ``k`` (:mod:`pneuservo.rt.timing`); a deadline missed by
   more than ``late_limit`` periods is skipped, never caught up;
2. ``read(k)``: the sample of this period, with its own index; the controller is given
   ``t = index · T``, never the wall time (it integrates with a fixed ``dt``);
3. the safety rules (:class:`~pneuservo.rt.safety.SafetyMonitor`): limits, NaN, misses,
   link faults, the plant's watchdog, a stop signal; then the controller's
   ``step_array(meas, ref[index], out)`` and its fault flag;
   the stop word of the recorder (a Stop pressed in ``pneuservo view``) trips like a signal;
4. ``write(u1, u2)``: the controller's command, or 5 V once the safe state latched;
5. the row of the *previous* period goes to the recorder, completed with what this sample
   told about it (the voltages a remote plant applied), and this period's row is kept.

After a trip the loop keeps reading, writing 5 V and logging for ``post_fault_time``
(the log shows the valves at 5 V and what the rig did), then stops. Every command from the
trip on goes through the backend's ``write_safe`` (a HIL link flags it SAFE); a read that
fails at or after the trip (a silent or vanished plant) still writes 5 V and logs that row,
with the measurements unknown (NaN). However the loop is
left (the end, a trip, an exception, a second signal), ``finally`` sends 5 V again, an
``atexit`` hook does if the interpreter exits on another path, and a second SIGINT/SIGTERM
makes the signal handler itself send 5 V before stopping at once. A step of the safe state
that failed (the backend's or the loop's) is said on stderr, and the run ends with
``safe_confirmed = False`` and a non-zero exit code (:attr:`LoopOutcome.exit_code`).
"""

from __future__ import annotations

import atexit
import math
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constants import SAFE_COMMAND
from ..layouts import N_MEAS
from ..params import ParameterError
from .drain import STOP_WRITE_FAILED
from .io import N_TRUTH, BackendError, IOBackend, SampleMissed, StatusFlag, report_safe_failure
from .realtime import RealtimeSettings, SettingResult
from .recorder import N_FIXED, Recorder
from .safety import EXIT_FAILURE, ImmediateStop, SafetyMonitor, StopSignals, Trip, TripReason, exit_code_for
from .timing import Clock, MonotonicClock, Pacer

__all__ = ["Runtime", "LoopOutcome"]

# plain ints for the per-period code (an IntEnum attribute costs ~50 ns)
(_K, _T_HOST, _LATE, _READ, _STEP, _WRITE, _MISSED, _SAFE, _TRIP, _STATUS, _ANOM, _XM, _P1M, _P2M, _REF, _U1C, _U2C,
 _U1, _U2) = range(N_FIXED)
_F_EXT, _P_SUPPLY = 6, 7  # in the truth block
_WATCHDOG, _PLANT_FAULT, _PLANT_STOPPED = StatusFlag.PLANT_WATCHDOG, StatusFlag.PLANT_FAULT, StatusFlag.PLANT_STOPPED


@dataclass
class LoopOutcome:
    """How a run went: counts, the trip (if any), settings applied, the exit code."""

    samples: int = 0
    periods: int = 0
    misses: int = 0
    timeouts: int = 0
    link_faults: int = 0
    trip: Trip | None = None
    immediate: bool = False
    error: str = ""
    traceback: str = ""
    duration_s: float = 0.0
    strategy: str = ""
    rt_settings: list[SettingResult] = field(default_factory=list)
    backend_stats: dict[str, Any] = field(default_factory=dict)
    safe_calls: int = 0
    completed: bool = False
    #: what failed while setting the safe state (empty: every 5 V write went out as far as the backend knows)
    safe_failures: list[str] = field(default_factory=list)

    @property
    def safe_confirmed(self) -> bool:
        """True if no step of the safe state failed."""
        return not self.safe_failures

    @property
    def exit_code(self) -> int:
        code = exit_code_for(self.trip.reason if self.trip else TripReason.NONE)
        return EXIT_FAILURE if code == 0 and not self.safe_confirmed else code

    @property
    def message(self) -> str:
        unconfirmed = (f"; the 5 V safe state is not confirmed ({self.safe_failures[0]})"
                       if self.safe_failures else "")
        if self.trip is None:
            return ("completed" if self.completed else "stopped") + unconfirmed
        t = self.trip
        tail = " (second signal: stopped at once)" if self.immediate else ""
        if not self.samples and not self.periods:  # the backend never got to the first period
            return f"did not start: {t.message}{tail}{unconfirmed}"
        return f"safe state (both valves at 5 V) at sample {t.index} (t = {t.t:.3f} s): {t.message}{tail}{unconfirmed}"


class Runtime:
    """One run of a controller against a backend (see the module docstring).

    Parameters
    ----------
    backend : IOBackend
        Constructed, not yet opened (:meth:`run` opens and closes it).
    step : callable
        ``step(meas, ref, out)``: the controller (``step_array`` of the controllers here).
    cstate : ndarray
        The controller's state array (recorded signals and the fault flag are read from it).
    ref : ndarray, shape (n, N_REF)
        Reference of each sample; the run ends after sample ``n − 1``.
    period : float
        Control period, s.
    safety : SafetyConfig
        ``[io.safety]``.
    timing : TimingConfig
        ``[io.timing]`` (the real-time settings are applied when ``timing.realtime``).
    pacer : Pacer
        The waiting strategy (:func:`pneuservo.rt.timing.make_pacer`).
    recorder : Recorder
        Where the rows go.
    clock : Clock, optional
        Defaults to :class:`~pneuservo.rt.timing.MonotonicClock` (tests inject a fake).
    fault_index, fault_code_index : int
        The controller-state indices of its fault flag and fault code (−1: none).
    tracked_ref : int
        Column of ``ref`` logged as the tracked reference.
    install_signals : bool
        Install the SIGINT/SIGTERM handlers (main thread only).
    """

    def __init__(self, backend: IOBackend, step, cstate: np.ndarray, ref: np.ndarray, period: float, safety: Any,
                 timing: Any, pacer: Pacer, recorder: Recorder, clock: Clock | None = None, fault_index: int = -1,
                 fault_code_index: int = -1, tracked_ref: int = 0, install_signals: bool = True):
        self.backend = backend
        self.step = step
        self.cstate = cstate
        self.ref = ref
        self.period = float(period)
        self.safety_cfg = safety
        self.timing = timing
        self.pacer = pacer
        self.recorder = recorder
        self.clock = clock if clock is not None else MonotonicClock()
        self.fault_index = int(fault_index)
        self.fault_code_index = int(fault_code_index)
        self.tracked_ref = int(tracked_ref)
        self.install_signals = install_signals
        self.monitor = SafetyMonitor(safety, self.period)
        self.post_fault_periods = int(round(safety.post_fault_time / self.period))
        self._row = np.full(N_FIXED, np.nan)
        self._truth = np.full(N_TRUTH, np.nan)
        self._pending = False
        self._safe_calls = 0
        self._safe_failures: list[str] = []
        self._last_index = -1

    # ------------------------------------------------------------------ safe state
    def _safe_now(self) -> None:
        """Both valves to 5 V through the backend (never raises)."""
        self._safe_calls += 1
        try:
            self.backend.safe()
        except Exception as exc:  # safe() must not raise; if it does, the 5 V write may not have gone out
            line = report_safe_failure(self.backend.name, "safe() (both valves to 5 V)", exc)
            if line not in self._safe_failures:
                self._safe_failures.append(line)

    def _commit(self) -> None:
        if self._pending:
            self.recorder.commit(self._row, self._truth, self.cstate)
            self._pending = False

    # ------------------------------------------------------------------ the run
    def run(self) -> LoopOutcome:
        """Open the backend, run until the reference ends or a trip, close; the valves end at 5 V."""
        out = LoopOutcome(strategy=self.pacer.strategy)
        guard = StopSignals(on_second=self._safe_now)
        rts = RealtimeSettings()
        mon = self.monitor
        atexit.register(self._safe_now)
        t_start = self.clock.now_ns()
        try:
            guard.immediate = True  # until the loop runs (a HIL client may wait for its server)
            if self.install_signals:
                guard.install()
            self.recorder.start()
            self.backend.open()
            if self.timing.realtime:
                out.rt_settings = rts.apply(self.timing)
            self.backend.start(self.period)
            guard.immediate = False
            t_start = self.clock.now_ns()
            self._loop(out, guard)
        except ImmediateStop as exc:
            out.immediate = True
            mon.fire(StopSignals.reason(exc.signum), max(self._last_index, 0), str(exc))
        except BackendError as exc:
            mon.fire(TripReason.BACKEND_ERROR, max(self._last_index, 0), f"backend error: {exc}")
        except ParameterError:
            raise  # the user's to fix (a missing vendor package, a bad channel): after the clean-up below
        except Exception as exc:
            out.error = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            out.traceback = traceback.format_exc()
            mon.fire(TripReason.EXCEPTION, max(self._last_index, 0), f"unexpected error: {out.error}")
        finally:
            self._safe_now()
            rts.restore()
            for finish in (self.backend.stop, self.backend.close):
                try:
                    finish()
                except Exception as exc:  # both send 5 V first: said, and the safe state is not confirmed
                    self._safe_failures.append(report_safe_failure(self.backend.name, f"{finish.__name__}()", exc))
            try:
                self._commit()
            finally:
                guard.restore()
                atexit.unregister(self._safe_now)
        out.duration_s = (self.clock.now_ns() - t_start) * 1e-9
        out.trip = mon.trip
        out.misses = mon.total_misses
        out.link_faults = mon.total_link_faults
        out.safe_calls = self._safe_calls
        out.safe_failures = [*self._safe_failures, *getattr(self.backend, "safe_failures", ())]
        out.backend_stats = self.backend.stats()
        return out

    def _loop(self, out: LoopOutcome, guard: StopSignals) -> None:
        backend, pacer, clock, mon = self.backend, self.pacer, self.clock, self.monitor
        read, write, write_safe, step = backend.read, backend.write, backend.write_safe, self.step
        now = clock.now_ns
        cstate, ref, T = self.cstate, self.ref, self.period
        n = ref.shape[0]
        cfg = self.safety_cfg
        x_lo, x_hi, p_lo, p_hi = cfg.x_min, cfg.x_max, cfg.p_min, cfg.p_max
        fault_i, code_i, tracked = self.fault_index, self.fault_code_index, self.tracked_ref
        row, truth = self._row, self._truth
        meas = np.zeros(N_MEAS)
        cmd = np.full(2, SAFE_COMMAND)
        # one int in shared memory: a view's Stop, set by the writer process (a recorder without one: never set)
        stop_word = getattr(self.recorder, "stop_word", None) or memoryview(bytearray(8)).cast("q")
        device = pacer.device
        free = pacer.strategy == "free"
        reports_previous = backend.caps.applied_later
        period_ns = int(round(T * 1e9))
        safe_left = -1
        anomalies = 0
        schedule_origin = None  # device-paced: min over samples of (host time − index·T)
        t0 = now()
        pacer.start(t0 + (0 if device or free else period_ns))
        k = 0
        last_index = -1
        timed_out = 0  # reads that timed out since the last sample: already counted as missed
        while True:
            k = pacer.wait(k)
            t_wake = now()
            out.periods += 1
            if pacer.missed:
                out.periods += pacer.missed
                mon.missed(k, pacer.missed, f"woke {pacer.late_ns * 1e-6 + pacer.missed * T * 1e3:.2f} ms after a deadline")
            try:
                s = read(k)
            except SampleMissed as exc:
                out.timeouts += 1
                timed_out += 1
                was_safe = mon.safe
                if exc.anomalies:  # packets the read discarded before it gave up
                    anomalies += exc.anomalies
                    if not was_safe:
                        mon.link_faults(k, exc.anomalies, getattr(backend, "last_anomaly", ""))
                mon.missed(k, 1, str(exc))
                if was_safe:  # already safe and the rig has stopped answering: 5 V, its row, nothing more to read
                    self._log_safe_command(out, k, t0, t_wake, anomalies)
                    break
                if mon.safe:  # 5 V now (its row comes with the next sample, or as the last row if none comes)
                    self._log_safe_command(out, k, t0, t_wake, anomalies, log=False)
                    safe_left = self.post_fault_periods
                k += 1
                continue
            except BackendError as exc:
                mon.fire(TripReason.BACKEND_ERROR, max(last_index, 0), f"backend error: {exc}")
                self._log_safe_command(out, k, t0, t_wake, anomalies)
                break
            t_read = now()
            idx = s.index
            if device:
                # samples the device clock skipped, less those whose reads timed out (counted then)
                gap = idx - last_index - 1 - timed_out if last_index >= 0 else 0
                if gap > 0:
                    out.periods += gap
                    mon.missed(idx, gap, f"{gap} samples skipped by the device clock")
                else:
                    mon.on_time()
                origin = t_read - idx * period_ns
                if schedule_origin is None or origin < schedule_origin:
                    schedule_origin = origin
                late = (origin - schedule_origin) * 1e-9
            else:
                if not pacer.missed:
                    mon.on_time()
                late = math.nan if free else pacer.late_ns * 1e-9
            if self._pending:
                if reports_previous:  # what the plant applied during the previous period arrives now
                    a1, a2, f_ext, p_sup = backend.previous_inputs
                    row[_U1], row[_U2] = a1, a2
                    truth[_F_EXT], truth[_P_SUPPLY] = f_ext, p_sup
                self.recorder.commit(row, truth, cstate)
                self._pending = False
            x, p1, p2 = s.x, s.p1, s.p2
            if not mon.safe:
                if not (x_lo <= x <= x_hi and p_lo <= p1 <= p_hi and p_lo <= p2 <= p_hi):
                    mon.measurement(idx, x, p1, p2)
                if s.anomalies:
                    anomalies += s.anomalies
                    mon.link_faults(idx, s.anomalies, getattr(backend, "last_anomaly", ""))
                status = s.status
                if not status:
                    pass
                elif status & _WATCHDOG:
                    mon.fire(TripReason.PLANT_WATCHDOG, idx, "the plant's own watchdog fired (it went to 5 V after "
                             "silent periods)")
                elif status & _PLANT_FAULT:
                    mon.fire(TripReason.BACKEND_ERROR, idx, "the plant reports a fault (simulated plant diverged)")
                elif status & _PLANT_STOPPED:
                    mon.fire(TripReason.OPERATOR_STOP, idx, "Stop pressed in pneuservo view on the HIL plant server "
                             "(it holds both valves at 5 V)")
                if guard.requested:
                    sig = guard.requested
                    mon.fire(StopSignals.reason(sig), idx, f"{StopSignals.reason(sig).name} received")
                elif stop_word[0]:  # one read per period in the common case (nothing set)
                    if stop_word[0] == STOP_WRITE_FAILED:
                        mon.fire(TripReason.EXCEPTION, idx, "the log writer could not write the log (its error above)")
                    else:
                        mon.fire(TripReason.OPERATOR_STOP, idx, "Stop pressed in pneuservo view")
            if not mon.safe:
                meas[0] = idx * T
                meas[1] = x
                meas[2] = p1
                meas[3] = p2
                r = ref[idx] if idx < n else ref[n - 1]
                step(meas, r, cmd)
                if fault_i >= 0:
                    if cstate[fault_i] != 0.0:
                        mon.controller_fault(idx, True, cstate[code_i] if code_i >= 0 else math.nan)
                    elif mon.fault_run:
                        mon.fault_run = 0
                u1, u2 = cmd[0], cmd[1]
                ref_value = r[tracked]
            else:
                ref_value = ref[min(idx, n - 1), tracked]
            if mon.safe:
                u1 = u2 = SAFE_COMMAND
                if safe_left < 0:
                    safe_left = self.post_fault_periods
            t_step = now()
            try:
                a1, a2 = write_safe() if mon.safe else write(u1, u2)
            except BackendError as exc:
                mon.fire(TripReason.BACKEND_ERROR, idx, f"backend error on write: {exc}")
                self._safe_now()
                a1 = a2 = math.nan
                safe_left = 0
            t_write = now()
            row[_K] = idx
            row[_T_HOST] = (t_read - t0) * 1e-9
            row[_LATE] = late
            row[_READ] = (t_read - t_wake) * 1e-9
            row[_STEP] = (t_step - t_read) * 1e-9
            row[_WRITE] = (t_write - t_step) * 1e-9
            row[_MISSED] = mon.total_misses
            row[_SAFE] = 1.0 if mon.safe else 0.0
            row[_TRIP] = int(mon.trip.reason) if mon.trip else 0
            row[_STATUS] = s.status
            row[_ANOM] = anomalies
            row[_XM] = x
            row[_P1M] = p1
            row[_P2M] = p2
            row[_REF] = ref_value
            row[_U1C] = u1
            row[_U2C] = u2
            row[_U1] = a1
            row[_U2] = a2
            if s.truth is not None:
                truth[:] = s.truth
            self._pending = True
            out.samples += 1
            last_index = self._last_index = idx
            timed_out = 0
            if mon.safe:
                if safe_left <= 0:
                    break
                safe_left -= 1
            elif idx >= n - 1:
                out.completed = True
                if reports_previous:
                    self._final_read(read, k + 1)
                break
            k = idx + 1 if device else k + 1

    def _log_safe_command(self, out: LoopOutcome, k: int, t0: int, t_wake: int, anomalies: int,
                          log: bool = True) -> None:
        """A read failed at or after the trip: write 5 V (flagged safe) and, with ``log``, log that row with no
        measurement (the last row of the run: a later sample would not come after it in the log).

        ``k`` is the period's index (greater than every logged sample's), ``t0`` / ``t_wake`` the loop's start
        and this wake-up (ns), ``anomalies`` the discarded packets so far. A write that fails too falls back on
        :meth:`_safe_now`; the row says what was commanded, with the applied voltages unknown.
        """
        now = self.clock.now_ns
        t_step = now()
        try:
            a1, a2 = self.backend.write_safe()
        except BackendError:
            self._safe_now()
            a1 = a2 = math.nan
        t_write = now()
        if not log:
            return
        self._commit()  # the previous sample's row: nothing more will complete it
        mon, row, truth = self.monitor, self._row, self._truth
        n = self.ref.shape[0]
        row[:] = math.nan
        row[_K] = k
        row[_T_HOST] = (t_step - t0) * 1e-9
        row[_READ] = (t_step - t_wake) * 1e-9
        row[_STEP] = 0.0
        row[_WRITE] = (t_write - t_step) * 1e-9
        row[_MISSED] = mon.total_misses
        row[_SAFE] = 1.0
        row[_TRIP] = int(mon.trip.reason) if mon.trip else 0
        row[_STATUS] = 0
        row[_ANOM] = anomalies
        row[_REF] = self.ref[min(k, n - 1), self.tracked_ref]
        row[_U1C] = row[_U2C] = SAFE_COMMAND
        row[_U1], row[_U2] = a1, a2
        truth[:] = math.nan
        self._pending = True
        out.samples += 1
        self._last_index = k

    def _final_read(self, read, k: int) -> None:
        """One more read after the last sample: a remote plant reports what it applied during the last period."""
        try:
            read(k)
        except (SampleMissed, BackendError):
            return
        a1, a2, f_ext, p_sup = self.backend.previous_inputs
        self._row[_U1], self._row[_U2] = a1, a2
        self._truth[_F_EXT], self._truth[_P_SUPPLY] = f_ext, p_sup
