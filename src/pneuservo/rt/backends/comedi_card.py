"""``comedi``: a Linux comedi card, such as the paper's Measurement Computing PCI-DAS1200 (``cb_pcidas`` driver).

Set-up (docs/realtime.md, "comedi"): the kernel modules (``modprobe cb_pcidas``, the card at
``/dev/comedi0``; ``comedi_config`` for ISA cards) and Debian's ``python3-comedilib``
(SWIG bindings: ``import comedi.comedi``; not on PyPI: a venv needs
``--system-site-packages``).

Each period is software-paced (the loop's pacer) and costs one ``comedi_do_insnlist`` for
the three AI reads and one for the two AO writes, as soon as the controller has the
command; with ``[io.comedi] combined = true`` the writes go into the next period's list
(one ioctl per period, one period more latency). Raw codes are converted with the card's
own range tables (``comedi_to_phys`` / ``comedi_from_phys``), then scaled. The card has no
watchdog: if the process is killed (SIGKILL, a kernel panic) the outputs keep their last
value: wire the valves' supply through an external watchdog relay (docs/realtime.md).
Tested against a fake ``comedi`` module only (no card, no kernel module here).
"""

from __future__ import annotations

from typing import Any

from ...constants import SAFE_COMMAND
from ..io import (
    BackendError,
    Capabilities,
    DeviceBackend,
    RunContext,
    Sample,
    clip_valve,
    import_vendor,
)

__all__ = ["ComediBackend"]

_INSTALL = "install Debian's python3-comedilib (apt install python3-comedilib; a venv needs --system-site-packages)"


class ComediBackend(DeviceBackend):
    """comedi instruction lists per period (see the module docstring)."""

    name = "comedi"
    caps = Capabilities(paces=False, hw_watchdog=False)

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        self.cc = config.comedi
        self.scale = config.scaling
        self.sample = Sample()
        self.c = None
        self.dev = None
        self._pending_write = False
        self.errors = 0

    # ------------------------------------------------------------------ set-up
    def open(self) -> None:
        c = self.c = import_vendor("comedi.comedi", self.name, _INSTALL)
        dev = c.comedi_open(self.cc.device)
        if dev is None:
            raise BackendError(f"comedi: cannot open {self.cc.device}: {self._error()} (is the driver loaded?)")
        self.dev = dev
        try:
            self._setup(c, dev)
        except BackendError:
            self.close()
            raise

    def _error(self) -> str:
        try:
            return str(self.c.comedi_strerror(self.c.comedi_errno()))
        except Exception:  # pragma: no cover
            return "unknown error"

    def _subdevice(self, wanted: int, kind, what: str) -> int:
        sub = wanted if wanted >= 0 else self.c.comedi_find_subdevice_by_type(self.dev, kind, 0)
        if sub is None or sub < 0:
            raise BackendError(f"comedi: {self.cc.device} has no {what} subdevice")
        return int(sub)

    def _setup(self, c, dev) -> None:
        cc, ch = self.cc, self.config.channels
        self.ai = self._subdevice(cc.ai_subdevice, c.COMEDI_SUBD_AI, "analog input")
        self.ao = self._subdevice(cc.ao_subdevice, c.COMEDI_SUBD_AO, "analog output")
        aref = {"ground": c.AREF_GROUND, "common": c.AREF_COMMON, "diff": c.AREF_DIFF, "other": c.AREF_OTHER}
        self.aref = aref[cc.aref.value]
        self.in_chan = [int(x) for x in ch.inputs]
        self.out_chan = [int(x) for x in ch.outputs]
        self.in_range = [c.comedi_get_range(dev, self.ai, chan, cc.ai_range) for chan in self.in_chan]
        self.out_range = [c.comedi_get_range(dev, self.ao, chan, cc.ao_range) for chan in self.out_chan]
        self.in_max = [c.comedi_get_maxdata(dev, self.ai, chan) for chan in self.in_chan]
        self.out_max = [c.comedi_get_maxdata(dev, self.ao, chan) for chan in self.out_chan]
        if any(r is None for r in self.in_range + self.out_range):
            raise BackendError(f"comedi: range index ai {cc.ai_range} / ao {cc.ao_range} not available on these channels")
        for name, sc, rng in (("valve1", self.scale.valve1, self.out_range[0]), ("valve2", self.scale.valve2,
                                                                                  self.out_range[1])):
            for u in (0.0, SAFE_COMMAND, 10.0):
                v = sc.device_volts(u)
                if not rng.min - 1e-9 <= v <= rng.max + 1e-9:
                    raise BackendError(f"io.scaling.{name}: a valve command of {u:g} V needs {v:g} V, outside the "
                                       f"card's output range {cc.ao_range} ([{rng.min:g}, {rng.max:g}] V)")
        # the instruction lists, built once: reads, writes, and (combined) writes then reads in one
        self._read_data = [self._sample_buffer(c) for _ in self.in_chan]
        self._write_data = [self._sample_buffer(c) for _ in self.out_chan]
        reads = [(c.INSN_READ, self.ai, chan, cc.ai_range, d) for chan, d in zip(self.in_chan, self._read_data)]
        writes = [(c.INSN_WRITE, self.ao, chan, cc.ao_range, d) for chan, d in zip(self.out_chan, self._write_data)]
        self._read_list = self._insnlist(c, reads)
        self._write_list = self._insnlist(c, writes)
        self._both_list = self._insnlist(c, writes + reads)
        self.safe()

    @staticmethod
    def _sample_buffer(c):
        d = c.lsampl_array(1)
        d[0] = 0
        return d

    def _insnlist(self, c, ops):
        """A comedi_insnlist of one-sample instructions ``(op, subdevice, channel, range, data buffer)``."""
        insns = c.insn_array(len(ops))
        for i, (op, subdev, chan, rng, d) in enumerate(ops):
            insn = c.comedi_insn_struct()
            insn.insn = op
            insn.n = 1
            insn.data = d.cast()
            insn.subdev = subdev
            insn.chanspec = c.CR_PACK(chan, rng, self.aref)
            insns[i] = insn
        il = c.comedi_insnlist_struct()
        il.n_insns = len(ops)
        il.insns = insns.cast()
        self._keep = getattr(self, "_keep", []) + [insns]  # the C arrays must outlive the lists
        return il

    def start(self, period: float) -> None:
        self.period = period

    # ------------------------------------------------------------------ per period
    def _do(self, il, n: int, what: str) -> None:
        ret = self.c.comedi_do_insnlist(self.dev, il)
        if ret != n:
            self.errors += 1
            raise BackendError(f"comedi: {what} failed ({ret} of {n} instructions done: {self._error()})")

    def read(self, k: int) -> Sample:
        c = self.c
        if self._pending_write:  # combined: the last command goes out in the same ioctl as this period's reads
            self._do(self._both_list, 5, "write and read")
            self._pending_write = False
        else:
            self._do(self._read_list, 3, "read")
        d, r, m, sc = self._read_data, self.in_range, self.in_max, self.scale
        v0 = c.comedi_to_phys(d[0][0], r[0], m[0])
        v1 = c.comedi_to_phys(d[1][0], r[1], m[1])
        v2 = c.comedi_to_phys(d[2][0], r[2], m[2])
        return self.sample.set_sensor_volts(k, k * self.period, sc, v0, v1, v2)

    def _codes(self, u1: float, u2: float) -> tuple[float, float]:
        c, sc = self.c, self.scale
        out = []
        for i, (u, scale) in enumerate(((u1, sc.valve1), (u2, sc.valve2))):
            rng = self.out_range[i]
            v = min(max(scale.device_volts(clip_valve(u)), rng.min), rng.max)
            code = int(c.comedi_from_phys(v, rng, self.out_max[i]))
            self._write_data[i][0] = code
            out.append(scale.valve_volts(c.comedi_to_phys(code, rng, self.out_max[i])))
        return out[0], out[1]

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        applied = self._codes(u1, u2)
        if self.cc.combined:
            self._pending_write = True
        else:
            self._do(self._write_list, 2, "write")
        return applied

    def _device_open(self) -> bool:
        return self.dev is not None

    def _write_5v(self) -> None:
        # plain comedi_data_write: no instruction list that a failure might have left half-built (if it fails,
        # a watchdog relay, if wired, still drops the valves to 5 V)
        c = self.c
        for i, scale in enumerate((self.scale.valve1, self.scale.valve2)):
            rng = self.out_range[i]
            code = int(c.comedi_from_phys(scale.device_volts(SAFE_COMMAND), rng, self.out_max[i]))
            c.comedi_data_write(self.dev, self.ao, self.out_chan[i], self.cc.ao_range, self.aref, code)
        self._pending_write = False

    def _close_device(self) -> None:
        dev, self.dev = self.dev, None
        self.c.comedi_close(dev)

    def stats(self) -> dict[str, Any]:
        return {"errors": self.errors}

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "device": self.cc.device, "combined": self.cc.combined,
                "channels": {"in": list(self.config.channels.inputs), "out": list(self.config.channels.outputs)}}
