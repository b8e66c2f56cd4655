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
from .io import N_TRUTH, BackendError, IOBackend, SampleMissed, report_safe_failure
from .realtime import RealtimeSettings, SettingResult
from .recorder import N_FIXED, Recorder
from .safety import EXIT_FAILURE, ImmediateStop, SafetyMonitor, StopSignals, Trip, TripReason, exit_code_for
from .timing import Clock, DeviceSchedule, MonotonicClock, Pacer

__all__ = ["Runtime", "LoopOutcome"]

# plain ints for the per-period code (an IntEnum attribute costs ~50 ns)
(_K, _T_HOST, _LATE, _READ, _STEP, _WRITE, _MISSED, _SAFE, _TRIP, _STATUS, _ANOM, _XM, _P1M, _P2M, _REF, _U1C, _U2C,
 _U1, _U2) = range(N_FIXED)
_F_EXT, _P_SUPPLY = 6, 7  # in the truth block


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
        self._meas = np.zeros(N_MEAS)  # the controller's measurement: t s, x m, p1 Pa, p2 Pa
        self._cmd = np.full(2, SAFE_COMMAND)  # its commands, V
        self._schedule = DeviceSchedule(int(round(self.period * 1e9)))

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
        """The periods of the run (the module docstring's steps), until the reference's last sample or the end
        of ``post_fault_time`` after a trip."""
        backend, pacer, mon = self.backend, self.pacer, self.monitor
        read, write, write_safe, now = backend.read, backend.write, backend.write_safe, self.clock.now_ns
        n = self.ref.shape[0]
        # one int in shared memory: a view's Stop, set by the writer process (a recorder without one: never set)
        stop_word = getattr(self.recorder, "stop_word", None) or memoryview(bytearray(8)).cast("q")
        device = pacer.device
        reports_previous = backend.caps.applied_later
        self._schedule = DeviceSchedule(int(round(self.period * 1e9)))
        safe_left = -1  # periods still to run at 5 V once the safe state latched (−1: not latched)
        t0 = now()
        pacer.start(t0 + (0 if device or pacer.strategy == "free" else self._schedule.period_ns))
        k = 0
        last_index = -1
        timed_out = 0  # reads that timed out since the last sample: already counted as missed
        # the steps as locals (an attribute lookup per period each otherwise)
        sample_lateness, commit_previous = self._make_sample_lateness(out), self._make_commit_previous()
        check_sample, step_controller, keep_row = mon.check_sample, self._make_step_controller(), self._make_keep_row()
        ref, tracked = self.ref, self.tracked_ref
        while True:
            # 1. wait for the deadline
            k = pacer.wait(k)
            t_wake = now()
            out.periods += 1
            if pacer.missed:
                self._woke_late(out, k)
            # 2. read
            try:
                s = read(k)
            except SampleMissed as exc:
                out.timeouts += 1
                timed_out += 1
                was_safe = mon.safe
                mon.read_timed_out(k, exc.anomalies, str(exc), backend)
                if was_safe:  # already safe and the rig has stopped answering: 5 V, its row, nothing more to read
                    self._log_safe_command(out, k, t0, t_wake)
                    break
                if mon.safe:  # 5 V now (its row comes with the next sample, or as the last row if none comes)
                    self._log_safe_command(out, k, t0, t_wake, log=False)
                    safe_left = self.post_fault_periods
                k += 1
                continue
            except BackendError as exc:
                mon.fire(TripReason.BACKEND_ERROR, max(last_index, 0), f"backend error: {exc}")
                self._log_safe_command(out, k, t0, t_wake)
                break
            t_read = now()
            idx = s.index
            late = sample_lateness(idx, t_read, last_index, timed_out)
            if self._pending:
                commit_previous()
            # 3. the safety rules, then the controller (``mon.trip is None``: not safe; cheaper than the property)
            x, p1, p2 = s.x, s.p1, s.p2
            if mon.trip is None:
                check_sample(idx, x, p1, p2, s.status, s.anomalies, backend)
                if guard.requested or stop_word[0]:  # one read of each per period in the common case
                    mon.check_requests(idx, guard.requested, stop_word[0])
            if mon.trip is None:
                u1, u2, ref_value = step_controller(idx, x, p1, p2)
            else:
                ref_value = ref[min(idx, n - 1), tracked]
            safe = mon.trip is not None  # a controller fault may have tripped
            if safe:
                u1 = u2 = SAFE_COMMAND
                if safe_left < 0:
                    safe_left = self.post_fault_periods
            # 4. write
            t_step = now()
            try:
                a1, a2 = write_safe() if safe else write(u1, u2)
            except BackendError as exc:
                mon.fire(TripReason.BACKEND_ERROR, idx, f"backend error on write: {exc}")
                self._safe_now()
                a1 = a2 = math.nan
                safe_left = 0
                safe = True
            # 5. log: this period's row, completed and committed with the next sample
            keep_row(s, t0, t_wake, t_read, t_step, now(), late, ref_value, u1, u2, a1, a2)
            self._pending = True
            out.samples += 1
            last_index = self._last_index = idx
            timed_out = 0
            if safe:
                if safe_left <= 0:
                    break
                safe_left -= 1
            elif idx >= n - 1:
                out.completed = True
                if reports_previous:
                    self._final_read(read, k + 1)
                break
            k = idx + 1 if device else k + 1

    # ------------------------------------------------------------------ the steps of a period
    def _woke_late(self, out: LoopOutcome, k: int) -> None:
        """The pacer skipped ``pacer.missed`` deadlines to reach deadline ``k``: missed periods."""
        pacer = self.pacer
        out.periods += pacer.missed
        self.monitor.missed(k, pacer.missed, f"woke {pacer.late_ns * 1e-6 + pacer.missed * self.period * 1e3:.2f} "
                            "ms after a deadline")

    def _make_sample_lateness(self, out: LoopOutcome):
        """The period's timing step as a function (the pacer, monitor and schedule bound once, as locals of a
        closure: the loop calls it every period); misses go to the safety rules and ``out.periods``."""
        mon, pacer, schedule = self.monitor, self.pacer, self._schedule
        free = pacer.strategy == "free"

        def paced_lateness(index: int, t_read: int, last_index: int, timed_out: int) -> float:
            """Paced here: the pacer's wake lateness, s (NaN when free-running); a period the pacer did not skip
            ends a run of misses."""
            if not pacer.missed:
                mon.on_time()
            return math.nan if free else pacer.late_ns * 1e-9

        def device_lateness(index: int, t_read: int, last_index: int, timed_out: int) -> float:
            """Device-paced: sample ``index``, read at host time ``t_read`` (ns), is late by its distance from
            the device's schedule (:class:`~pneuservo.rt.timing.DeviceSchedule`), s; the samples the device clock
            skipped since ``last_index``, less the ``timed_out`` reads already counted, are missed periods."""
            gap = index - last_index - 1 - timed_out if last_index >= 0 else 0
            if gap > 0:
                out.periods += gap
                mon.missed(index, gap, f"{gap} samples skipped by the device clock")
            else:
                mon.on_time()
            return schedule.lateness(index, t_read)

        return device_lateness if pacer.device else paced_lateness

    def _make_commit_previous(self):
        """The step that sends the previous period's row to the recorder, as a function (bound once)."""
        row, truth, cstate, backend, commit = self._row, self._truth, self.cstate, self.backend, self.recorder.commit
        reports_previous = backend.caps.applied_later

        def commit_previous() -> None:
            """The previous period's row to the recorder, with the voltages (V), external force (N) and supply
            pressure (Pa) a remote plant applied during it, which arrive with this sample (``applied_later``)."""
            if reports_previous:
                a1, a2, f_ext, p_sup = backend.previous_inputs
                row[_U1], row[_U2] = a1, a2
                truth[_F_EXT], truth[_P_SUPPLY] = f_ext, p_sup
            commit(row, truth, cstate)
            self._pending = False

        return commit_previous

    def _make_step_controller(self):
        """The period's controller step as a function of the sample (its arrays and settings bound once, as
        locals of a closure: the loop calls it every period)."""
        meas, cmd, ref, step, cstate, mon = self._meas, self._cmd, self.ref, self.step, self.cstate, self.monitor
        n, period, tracked = ref.shape[0], self.period, self.tracked_ref
        fault_index, code_index = self.fault_index, self.fault_code_index

        def step_controller(index: int, x: float, p1: float, p2: float) -> tuple[float, float, float]:
            """One controller step on sample ``index`` (``t = index · T`` s, position ``x`` m, pressures ``p1``,
            ``p2`` Pa abs; past the reference's end, its last row) and the check of its fault flag.

            Returns the commands ``(u1, u2)``, V, and the tracked reference of the sample (its unit: m, N).
            """
            meas[0] = index * period
            meas[1] = x
            meas[2] = p1
            meas[3] = p2
            r = ref[index] if index < n else ref[n - 1]
            step(meas, r, cmd)
            if fault_index >= 0 and (cstate[fault_index] != 0.0 or mon.fault_run):  # rare: a call only then
                mon.check_controller_fault(index, cstate, fault_index, code_index)
            return cmd[0], cmd[1], r[tracked]

        return step_controller

    def _make_keep_row(self):
        """The period's log step as a function (its arrays bound once, as locals of a closure)."""
        row, truth, mon = self._row, self._truth, self.monitor

        def keep_row(s, t0: int, t_wake: int, t_read: int, t_step: int, t_write: int, late: float,
                     ref_value: float, u1: float, u2: float, a1: float, a2: float) -> None:
            """This period's log row, kept until the next sample completes it (the commit step).

            ``s`` the sample; host times ``t0`` (the loop's start), ``t_wake``, ``t_read``, ``t_step``,
            ``t_write`` in ns (logged in s from ``t0``, and as the read, step and write durations); ``late`` s;
            the tracked reference; the commands ``u1``, ``u2`` and the applied voltages ``a1``, ``a2``, V.
            """
            trip = mon.trip
            row[:] = (s.index, (t_read - t0) * 1e-9, late, (t_read - t_wake) * 1e-9, (t_step - t_read) * 1e-9,
                      (t_write - t_step) * 1e-9, mon.total_misses, 0.0 if trip is None else 1.0,
                      0 if trip is None else int(trip.reason), s.status, mon.discarded, s.x, s.p1, s.p2,
                      ref_value, u1, u2, a1, a2)
            if s.truth is not None:
                truth[:] = s.truth

        return keep_row

    def _log_safe_command(self, out: LoopOutcome, k: int, t0: int, t_wake: int, log: bool = True) -> None:
        """A read failed at or after the trip: write 5 V (flagged safe) and, with ``log``, log that row with no
        measurement (the last row of the run: a later sample would not come after it in the log).

        ``k`` is the period's index (greater than every logged sample's), ``t0`` / ``t_wake`` the loop's start
        and this wake-up (ns). A write that fails too falls back on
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
        row[_ANOM] = mon.discarded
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
