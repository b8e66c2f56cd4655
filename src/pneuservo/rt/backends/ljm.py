"""``labjack``: a LabJack T4/T7/T8 through the LJM library, command-response paced by an LJM interval.

Set-up (docs/realtime.md, "LabJack"): LabJack's LJM installer (the C library) and
``pip install 'pneuservo[labjack]'``.

**1 kHz is marginal on a T7.** One command-response round trip costs 0.6–0.7 ms over USB
(1.0–1.1 ms over Ethernet, 6.5 ms over WiFi: LabJack's own figures), so a period can hold
one transaction, not two: each :meth:`~LabjackBackend.read` is a single ``eNames`` call that
writes the previous period's command and reads the three AIN channels (the command reaches
the valves one period late), and the loop is paced by ``startInterval`` /
``waitForNextInterval`` (which reports skipped intervals). 500 Hz is the safe rate.
**The T7's DAC0/DAC1 are 0–5 V**; the valves need 0–10 V: use an LJTick-DAC (±10 V, channels
``TDAC0``/``TDAC1``) or a ×2 amplifier on DAC0/DAC1 with ``[io.scaling.valve1] gain = 2``.
The device watchdog (``[io.labjack] watchdog_timeout``) can only set DAC0/DAC1, so it protects
the valves only with the amplifier wiring. Tested against a fake ``labjack.ljm`` module only.
"""

from __future__ import annotations

from typing import Any

from ...constants import SAFE_COMMAND
from ...params import ParameterError
from ..io import (
    BackendError,
    Capabilities,
    DeviceBackend,
    RunContext,
    Sample,
    clip_valve,
    import_vendor,
    reported_step,
)

__all__ = ["LabjackBackend", "DAC_RANGE", "TDAC_RANGE"]

_INSTALL = "install LabJack's LJM library (labjack.com/ljm) and pip install 'pneuservo[labjack]'"
#: output ranges, V: the T7's own DACs and an LJTick-DAC
DAC_RANGE = (0.0, 5.0)
TDAC_RANGE = (-10.0, 10.0)
_INTERVAL = 1  # LJM interval handle of the loop


class LabjackBackend(DeviceBackend):
    """LJM command-response (see the module docstring)."""

    name = "labjack"
    caps = Capabilities(paces=True, hw_watchdog=False, deferred_write=True)

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        self.lj = config.labjack
        self.scale = config.scaling
        self.sample = Sample()
        self.ljm = None
        self.handle = None
        ch = config.channels
        self.dacs = list(ch.outputs)
        self.ains = list(ch.inputs)
        self.ranges = [TDAC_RANGE if d.startswith("TDAC") else DAC_RANGE for d in self.dacs]
        # the device watchdog can set DAC0/DAC1 only, not an LJTick-DAC
        watched = self.lj.watchdog_timeout > 0 and all(d in ("DAC0", "DAC1") for d in self.dacs)
        self.caps = Capabilities(paces=True, hw_watchdog=watched, deferred_write=True)
        self._names = self.dacs + self.ains
        self._next = [self._device(SAFE_COMMAND, i) for i in range(2)]
        self._values = [*self._next, 0.0, 0.0, 0.0]
        self._index = -1
        self.skipped = 0
        self._check_range()  # a configuration error, found before anything is opened

    def _device(self, u: float, i: int) -> float:
        sc = (self.scale.valve1, self.scale.valve2)[i]
        lo, hi = self.ranges[i]
        return min(max(sc.device_volts(clip_valve(u)), lo), hi)

    def _check_range(self) -> None:
        for i, name in enumerate(("valve1", "valve2")):
            sc = (self.scale.valve1, self.scale.valve2)[i]
            lo, hi = self.ranges[i]
            for u in (0.0, SAFE_COMMAND, 10.0):
                v = sc.device_volts(u)
                if not lo - 1e-9 <= v <= hi + 1e-9:
                    raise ParameterError(
                        f"io.scaling.{name}: a valve command of {u:g} V needs {v:g} V at {self.dacs[i]}, which outputs "
                        f"{lo:g}-{hi:g} V only (T7 DACs are 0-5 V: use an LJTick-DAC (TDAC0) or a x2 amplifier with "
                        f"io.scaling.{name}.gain = 2)")

    def open(self) -> None:
        ljm = self.ljm = import_vendor("labjack.ljm", self.name, _INSTALL)
        try:
            self.handle = ljm.openS(self.lj.device_type, self.lj.connection, self.lj.identifier)
        except Exception as exc:
            raise BackendError(f"labjack: cannot open {self.lj.device_type} over {self.lj.connection} "
                               f"({self.lj.identifier}): {exc}") from None
        try:
            names, values = [], []
            for ain in self.ains:
                names += [f"{ain}_RANGE", f"{ain}_RESOLUTION_INDEX", f"{ain}_SETTLING_US"]
                values += [self.lj.ai_range, self.lj.resolution_index, self.lj.settling * 1e6]
            ljm.eWriteNames(self.handle, len(names), names, values)
            self.safe()
            if self.lj.watchdog_timeout > 0:
                self._arm_watchdog(ljm)
        except BackendError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise BackendError(f"labjack: configuration failed: {exc}") from None

    def _arm_watchdog(self, ljm) -> None:
        """The watchdog sets DAC0/DAC1 to 5 V-equivalent after ``watchdog_timeout`` s without communication.

        The order follows LabJack's example (disable, configure, enable). These ``_DEFAULT``
        registers are the device's power-up configuration: they stay set after the run.
        """
        safe = [self._device(SAFE_COMMAND, i) for i in range(2)]
        dac_enable = [1 if "DAC0" in self.dacs else 0, 1 if "DAC1" in self.dacs else 0]
        dac_value = [safe[self.dacs.index("DAC0")] if "DAC0" in self.dacs else 0.0,
                     safe[self.dacs.index("DAC1")] if "DAC1" in self.dacs else 0.0]
        names = ["WATCHDOG_ENABLE_DEFAULT", "WATCHDOG_ADVANCED_DEFAULT", "WATCHDOG_TIMEOUT_S_DEFAULT",
                 "WATCHDOG_STARTUP_DELAY_S_DEFAULT", "WATCHDOG_STRICT_ENABLE_DEFAULT", "WATCHDOG_RESET_ENABLE_DEFAULT",
                 "WATCHDOG_DIO_ENABLE_DEFAULT", "WATCHDOG_DAC0_ENABLE_DEFAULT", "WATCHDOG_DAC0_DEFAULT",
                 "WATCHDOG_DAC1_ENABLE_DEFAULT", "WATCHDOG_DAC1_DEFAULT", "WATCHDOG_ENABLE_DEFAULT"]
        values = [0, 0, self.lj.watchdog_timeout, 0, 0, 0, 0, dac_enable[0], dac_value[0], dac_enable[1],
                  dac_value[1], 1]
        ljm.eWriteNames(self.handle, len(names), names, values)

    def start(self, period: float) -> None:
        self.period = period
        try:
            self.ljm.startInterval(_INTERVAL, int(round(period * 1e6)))
        except Exception as exc:
            raise BackendError(f"labjack: cannot start the {period * 1e3:g} ms interval: {exc}") from None

    def read(self, k: int) -> Sample:
        ljm = self.ljm
        try:
            skipped = ljm.waitForNextInterval(_INTERVAL)
            v = self._values
            v[0], v[1] = self._next
            # one transaction per period: the previous command out, the three inputs in
            res = ljm.eNames(self.handle, 5, self._names, self._writes, [1] * 5, v)
        except Exception as exc:
            raise BackendError(f"labjack: transaction failed: {exc}") from None
        self.skipped += skipped
        self._index += 1 + skipped
        return self.sample.set_sensor_volts(self._index, self._index * self.period, self.scale, res[2], res[3],
                                            res[4])

    @property
    def _writes(self) -> list[int]:
        c = self.ljm.constants
        return [c.WRITE, c.WRITE, c.READ, c.READ, c.READ]

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        self._next = [self._device(u1, 0), self._device(u2, 1)]
        # the voltages the valves get with the next transaction (one period from now)
        return self.scale.valve1.valve_volts(self._next[0]), self.scale.valve2.valve_volts(self._next[1])

    def _device_open(self) -> bool:
        return self.handle is not None

    def _write_5v(self) -> None:
        self._next = [self._device(SAFE_COMMAND, i) for i in range(2)]
        self.ljm.eWriteNames(self.handle, 2, self.dacs, list(self._next))

    def stop(self) -> None:
        self.safe()
        if self.ljm is not None:
            reported_step(self.name, "cleaning the sample interval", lambda: self.ljm.cleanInterval(_INTERVAL))

    def _close_device(self) -> None:
        handle, self.handle = self.handle, None
        self.ljm.close(handle)

    def stats(self) -> dict[str, Any]:
        return {"skipped_intervals": self.skipped}

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "device": f"{self.lj.device_type} {self.lj.connection} {self.lj.identifier}",
                "dacs": self.dacs, "watchdog_s": self.lj.watchdog_timeout,
                "note": "1 kHz is marginal on a T7 (one USB transaction ~0.6-0.7 ms); T7 DACs are 0-5 V"}
