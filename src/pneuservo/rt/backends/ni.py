"""``nidaqmx``: an NI multifunction device (USB-6211 class) through NI-DAQmx, hardware-timed single point.

Set-up (docs/realtime.md, "NI-DAQmx"): the NI-DAQmx driver from ni.com (not on PyPI;
``python -m nidaqmx installdriver``) and ``pip install 'pneuservo[nidaqmx]'``.

* AI task: the three sensor channels, ``HW_TIMED_SINGLE_POINT`` on the device's sample
  clock at the control rate; each :meth:`~NidaqmxBackend.read` blocks until the next
  sample clock (the device paces the loop: ``caps.paces``).
* AO task: the two valve channels, clocked from ``/<device>/ai/SampleClock``, so each
  command is output on the next sample clock (one period after the sample it answers,
  the latency of the paper's one-sample computation delay).
* A device watchdog task whose expiration state is 5 V on both valve channels: if the
  process stops talking (killed, hung), the device itself centres the spools.

A late read is NI's error −209800/−209802 (read not complete before the sample clock, a
missed sample clock): a missed period. Any other DAQmx error is a backend error. This
backend is tested against a fake ``nidaqmx`` module only (no NI hardware or driver here).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...constants import SAFE_COMMAND
from ...params import ParameterError
from ..io import (
    BackendError,
    Capabilities,
    IOBackend,
    RunContext,
    Sample,
    SampleMissed,
    clip_valve,
    import_vendor,
    report_safe_failure,
    reported_step,
)

__all__ = ["NidaqmxBackend", "LATE_ERRORS"]

#: DAQmx error codes of a late hardware-timed single-point read or write (nidaqmx.error_codes.DAQmxErrors)
LATE_ERRORS = (-209800, -209801, -209802, -209803)
_INSTALL = ("install the NI-DAQmx driver (python -m nidaqmx installdriver) and pip install 'pneuservo[nidaqmx]'")
_TERMINALS = {"default": "DEFAULT", "rse": "RSE", "nrse": "NRSE", "diff": "DIFF", "pseudo_diff": "PSEUDO_DIFF"}


class NidaqmxBackend(IOBackend):
    """NI-DAQmx hardware-timed single point (see the module docstring)."""

    name = "nidaqmx"
    caps = Capabilities(paces=True, hw_watchdog=True)

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        self.ni = config.nidaqmx
        self.scale = config.scaling
        self.sample = Sample()
        self._ai = self._ao = self._wd = None
        self._reader = self._writer = None
        self._volts = np.zeros(3)
        self._out = np.full(2, self._device_volts(SAFE_COMMAND, SAFE_COMMAND))
        self._index = -1
        self._running = False
        self.late = 0
        self._wd_every = 1
        self._wd_count = 0
        self._check_range()  # a configuration error, found before anything is opened

    def _device_volts(self, u1: float, u2: float) -> np.ndarray:
        s = self.scale
        return np.array([s.valve1.device_volts(u1), s.valve2.device_volts(u2)])

    def _check_range(self) -> None:
        lo, hi = self.ni.ao_min, self.ni.ao_max
        for name, sc in (("valve1", self.scale.valve1), ("valve2", self.scale.valve2)):
            for u in (0.0, SAFE_COMMAND, 10.0):
                v = sc.device_volts(u)
                if not lo - 1e-9 <= v <= hi + 1e-9:
                    raise ParameterError(f"io.scaling.{name}: a valve command of {u:g} V needs {v:g} V at the device, "
                                         f"outside io.nidaqmx [ao_min, ao_max] = [{lo:g}, {hi:g}] V")

    def open(self) -> None:
        nidaqmx = import_vendor("nidaqmx", self.name, _INSTALL)
        from nidaqmx.constants import TerminalConfiguration

        ch = self.config.channels
        dev = self.ni.device
        try:
            self._ai = nidaqmx.Task("pneuservo_ai")
            term = getattr(TerminalConfiguration, _TERMINALS[self.ni.terminal.value])
            for chan in ch.inputs:
                self._ai.ai_channels.add_ai_voltage_chan(chan, terminal_config=term, min_val=self.ni.ai_min,
                                                         max_val=self.ni.ai_max)
            self._ao = nidaqmx.Task("pneuservo_ao")
            for chan in ch.outputs:
                self._ao.ao_channels.add_ao_voltage_chan(chan, min_val=self.ni.ao_min, max_val=self.ni.ao_max)
            # before any clock runs: a software-timed write puts both valves at 5 V now
            self._ao.write(list(self._device_volts(SAFE_COMMAND, SAFE_COMMAND)), auto_start=True)
            self._ao.stop()
            if self.ni.watchdog_timeout > 0:
                from nidaqmx.constants import WatchdogAOExpirState
                from nidaqmx.system.watchdog import WatchdogTask
                from nidaqmx.types import AOExpirationState

                self._wd = WatchdogTask(dev, "pneuservo_watchdog", timeout=self.ni.watchdog_timeout)
                safe = self._device_volts(SAFE_COMMAND, SAFE_COMMAND)
                self._wd.cfg_watchdog_ao_expir_states([
                    AOExpirationState(physical_channel=chan, expiration_state=float(v),
                                      output_type=WatchdogAOExpirState.VOLTAGE)
                    for chan, v in zip(ch.outputs, safe)])
        except BackendError:
            self._close_tasks()
            raise
        except Exception as exc:  # nidaqmx raises DaqError and others for missing devices or bad channels
            self._close_tasks()
            raise BackendError(f"nidaqmx: cannot set up device {dev!r}: {exc}") from None

    def start(self, period: float) -> None:
        from nidaqmx.constants import AcquisitionType
        from nidaqmx.stream_readers import AnalogMultiChannelReader
        from nidaqmx.stream_writers import AnalogMultiChannelWriter

        self.period = period
        rate = 1.0 / period
        try:
            self._ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
            self._ao.timing.cfg_samp_clk_timing(rate, source=f"/{self.ni.device}/ai/SampleClock",
                                                sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
            self._reader = AnalogMultiChannelReader(self._ai.in_stream)
            self._writer = AnalogMultiChannelWriter(self._ao.out_stream, auto_start=False)
            self._writer.write_one_sample(self._out, timeout=self.ni.read_timeout)
            self._ao.start()  # first: it waits for the AI sample clock
            self._ai.start()
            if self._wd is not None:
                # reset the watchdog a few times per timeout, not every period: each reset is a driver call
                self._wd_every = max(1, int(self.ni.watchdog_timeout / period / 4))
                self._wd.start()
            self._running = True
        except Exception as exc:
            raise BackendError(f"nidaqmx: cannot start the tasks: {exc}") from None

    def _daq_code(self, exc: Exception) -> int:
        return int(getattr(exc, "error_code", 0) or 0)

    def read(self, k: int) -> Sample:
        try:
            self._reader.read_one_sample(self._volts, timeout=self.ni.read_timeout)
        except Exception as exc:
            if self._daq_code(exc) in LATE_ERRORS:
                self.late += 1
                self._index += 1
                raise SampleMissed(f"NI-DAQmx reports a late read (error {self._daq_code(exc)})") from None
            raise BackendError(f"nidaqmx: read failed: {exc}") from None
        self._index += 1
        v = self._volts
        return self.sample.set_sensor_volts(self._index, self._index * self.period, self.scale, v[0], v[1], v[2])

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        sc = self.scale
        out = self._out
        out[0] = min(max(sc.valve1.device_volts(clip_valve(u1)), self.ni.ao_min), self.ni.ao_max)
        out[1] = min(max(sc.valve2.device_volts(clip_valve(u2)), self.ni.ao_min), self.ni.ao_max)
        try:
            self._writer.write_one_sample(out, timeout=self.ni.read_timeout)
            if self._wd is not None:
                self._wd_count += 1
                if self._wd_count >= self._wd_every:
                    self._wd_count = 0
                    self._wd.reset_timer()
        except Exception as exc:
            if self._daq_code(exc) in LATE_ERRORS:
                self.late += 1
                return math.nan, math.nan
            raise BackendError(f"nidaqmx: write failed: {exc}") from None
        return sc.valve1.valve_volts(out[0]), sc.valve2.valve_volts(out[1])

    def safe(self) -> None:
        if self._ao is None:
            return
        safe = self._device_volts(SAFE_COMMAND, SAFE_COMMAND)
        try:
            if self._running:  # the next sample clock outputs it
                self._out[:] = safe
                self._writer.write_one_sample(self._out, timeout=self.ni.read_timeout)
                return
        except Exception as exc:  # said; the on-demand write below is the fallback, and reports if it fails too
            report_safe_failure(self.name, "the clocked write of 5 V to both valves (an on-demand write follows)", exc)
        try:  # no clock running (stopped, or it failed): an on-demand write outputs it now
            from nidaqmx.constants import SampleTimingType

            self._ao.stop()
            self._ao.timing.samp_timing_type = SampleTimingType.ON_DEMAND
            self._ao.write(list(safe), auto_start=True)
        except Exception as exc:  # the device watchdog (if armed) still expires to 5 V
            report_safe_failure(self, "the on-demand write of 5 V to both valves (the valves may not be at "
                                "5 V until the device watchdog expires)", exc)

    def stop(self) -> None:
        self.safe()
        if self._ai is not None:  # a failure is said; the 5 V below goes out on demand either way
            reported_step(self.name, "stopping the input task", self._ai.stop)
        self._running = False
        self.safe()

    def _close_tasks(self) -> None:
        for attr in ("_ai", "_ao", "_wd"):
            task = getattr(self, attr)
            if task is not None:
                reported_step(self.name, f"closing the {attr.lstrip('_')} task", task.close)
                setattr(self, attr, None)

    def close(self) -> None:
        if self._ao is None and self._ai is None:
            return
        self.stop()
        if self._wd is not None:
            reported_step(self.name, "stopping the device watchdog", self._wd.stop)
        self._close_tasks()

    def stats(self) -> dict[str, Any]:
        return {"late": self.late, "samples": self._index + 1}

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "device": self.ni.device, "watchdog_s": self.ni.watchdog_timeout,
                "channels": list(self.config.channels.inputs + self.config.channels.outputs)}
