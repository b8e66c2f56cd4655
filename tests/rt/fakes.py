"""Fake vendor modules at the vendor library's boundary: ``nidaqmx``, ``labjack.ljm``, ``comedi.comedi``.

Each records every call in ``calls`` (name, arguments) and answers like the real library
(signatures from nidaqmx 1.7.0, labjack-ljm 1.23.0 and Debian's python3-comedilib 0.11);
sensor voltages come from a script. Nothing here talks to hardware.
"""

from __future__ import annotations

import collections
import types

import numpy as np


def _module(name: str, **attrs) -> types.ModuleType:
    m = types.ModuleType(name)
    m.__dict__.update(attrs)
    m._pneuservo_fake = True
    return m


# --------------------------------------------------------------------------- nidaqmx
def fake_nidaqmx(volts, late_at=()):
    """Modules of a fake nidaqmx whose AI reads return ``volts[i]`` (3 values) at read i; reads in ``late_at``
    raise DaqError −209802 (a missed sample clock). Returns ``(modules, calls)``."""
    calls: list[tuple] = []
    reads = {"n": 0}

    class DaqError(Exception):
        def __init__(self, message, error_code):
            super().__init__(message)
            self.error_code = error_code

    class Enum:
        def __init__(self, name):
            self.name = name

        def __repr__(self):
            return self.name

    constants = _module(
        "nidaqmx.constants",
        TerminalConfiguration=types.SimpleNamespace(DEFAULT="DEFAULT", RSE="RSE", NRSE="NRSE", DIFF="DIFF",
                                                    PSEUDO_DIFF="PSEUDO_DIFF"),
        AcquisitionType=types.SimpleNamespace(HW_TIMED_SINGLE_POINT="HW_TIMED_SINGLE_POINT", FINITE="FINITE"),
        WatchdogAOExpirState=types.SimpleNamespace(VOLTAGE="VOLTAGE"),
        SampleTimingType=types.SimpleNamespace(ON_DEMAND="ON_DEMAND"),
    )

    class Channels:
        def __init__(self, task, kind):
            self.task, self.kind = task, kind

        def add_ai_voltage_chan(self, chan, terminal_config=None, min_val=None, max_val=None):
            calls.append((self.task.name, "add_ai_voltage_chan", chan, terminal_config, min_val, max_val))

        def add_ao_voltage_chan(self, chan, min_val=None, max_val=None):
            calls.append((self.task.name, "add_ao_voltage_chan", chan, min_val, max_val))

    class Timing:
        def __init__(self, task):
            self.task = task

        def cfg_samp_clk_timing(self, rate, source="", active_edge=None, sample_mode=None, samps_per_chan=1000):
            calls.append((self.task.name, "cfg_samp_clk_timing", rate, source, sample_mode))

        @property
        def samp_timing_type(self):
            return None

        @samp_timing_type.setter
        def samp_timing_type(self, value):
            calls.append((self.task.name, "samp_timing_type", value))

    class Task:
        def __init__(self, name=""):
            self.name = name
            self.ai_channels = Channels(self, "ai")
            self.ao_channels = Channels(self, "ao")
            self.timing = Timing(self)
            self.in_stream = ("in_stream", self)
            self.out_stream = ("out_stream", self)
            calls.append((name, "Task"))

        def write(self, data, auto_start=None):
            calls.append((self.name, "write", list(data), auto_start))

        def start(self):
            calls.append((self.name, "start"))

        def stop(self):
            calls.append((self.name, "stop"))

        def close(self):
            calls.append((self.name, "close"))

    class AnalogMultiChannelReader:
        def __init__(self, stream):
            calls.append((stream[1].name, "reader"))

        def read_one_sample(self, data, timeout=10):
            i = reads["n"]
            reads["n"] += 1
            if i in late_at:
                raise DaqError("missed sample clock", -209802)
            data[:] = volts[min(i, len(volts) - 1)]

    class AnalogMultiChannelWriter:
        def __init__(self, stream, auto_start=None):
            self.task = stream[1]
            calls.append((self.task.name, "writer", auto_start))

        def write_one_sample(self, data, timeout=10):
            calls.append((self.task.name, "write_one_sample", [float(v) for v in data]))

    class WatchdogTask:
        def __init__(self, device_name, task_name="", timeout=10):
            self.name = task_name
            calls.append((task_name, "WatchdogTask", device_name, timeout))

        def cfg_watchdog_ao_expir_states(self, states):
            calls.append((self.name, "cfg_watchdog_ao_expir_states", [tuple(s) for s in states]))

        def start(self):
            calls.append((self.name, "start"))

        def stop(self):
            calls.append((self.name, "stop"))

        def reset_timer(self):
            calls.append((self.name, "reset_timer"))

        def close(self):
            calls.append((self.name, "close"))

    AOExpirationState = collections.namedtuple("AOExpirationState", ["physical_channel", "expiration_state",
                                                                     "output_type"])
    root = _module("nidaqmx", Task=Task, constants=constants, errors=_module("nidaqmx.errors", DaqError=DaqError))
    system = _module("nidaqmx.system")
    modules = {
        "nidaqmx": root,
        "nidaqmx.constants": constants,
        "nidaqmx.errors": root.errors,
        "nidaqmx.stream_readers": _module("nidaqmx.stream_readers", AnalogMultiChannelReader=AnalogMultiChannelReader),
        "nidaqmx.stream_writers": _module("nidaqmx.stream_writers", AnalogMultiChannelWriter=AnalogMultiChannelWriter),
        "nidaqmx.system": system,
        "nidaqmx.system.watchdog": _module("nidaqmx.system.watchdog", WatchdogTask=WatchdogTask),
        "nidaqmx.types": _module("nidaqmx.types", AOExpirationState=AOExpirationState),
    }
    system.watchdog = modules["nidaqmx.system.watchdog"]
    return modules, calls


# --------------------------------------------------------------------------- labjack.ljm
def fake_ljm(volts, skipped_at=None):
    """Modules of a fake ``labjack.ljm``: eNames returns ``volts[i]`` for the AIN frames at transaction i;
    waitForNextInterval reports ``skipped_at[i]`` skipped intervals. Returns ``(modules, calls)``."""
    calls: list[tuple] = []
    state = {"n": 0}
    skipped_at = skipped_at or {}

    def openS(device_type, connection, identifier):
        calls.append(("openS", device_type, connection, identifier))
        return 7

    def eWriteNames(handle, n, names, values):
        calls.append(("eWriteNames", handle, n, list(names), [float(v) for v in values]))

    def eNames(handle, n, names, writes, num_values, values):
        i = state["n"]
        state["n"] += 1
        calls.append(("eNames", handle, n, list(names), list(writes), [float(v) for v in values]))
        out = list(values)
        out[2:5] = volts[min(i, len(volts) - 1)]
        return out

    def startInterval(handle, microseconds):
        calls.append(("startInterval", handle, microseconds))

    def waitForNextInterval(handle):
        calls.append(("waitForNextInterval", handle))
        return skipped_at.get(state["n"], 0)

    def cleanInterval(handle):
        calls.append(("cleanInterval", handle))

    def close(handle):
        calls.append(("close", handle))

    constants = _module("labjack.ljm.constants", READ=0, WRITE=1)
    ljm = _module("labjack.ljm", openS=openS, eWriteNames=eWriteNames, eNames=eNames, startInterval=startInterval,
                  waitForNextInterval=waitForNextInterval, cleanInterval=cleanInterval, close=close,
                  constants=constants)
    labjack = _module("labjack", ljm=ljm)
    return {"labjack": labjack, "labjack.ljm": ljm, "labjack.ljm.constants": constants}, calls


# --------------------------------------------------------------------------- comedi
def fake_comedi(volts, fail_at=()):
    """Modules of a fake comedilib (``comedi.comedi``) with a 12-bit card: AI ranges 0-5 V, AO 0-10 V.

    Read instruction list i returns the codes of ``volts[i]``; instruction lists in ``fail_at``
    return -1. Returns ``(modules, calls, card)`` where ``card["ao"]`` holds the codes written."""
    calls: list[tuple] = []
    card = {"reads": 0, "ao": {}, "lists": 0}
    Range = collections.namedtuple("Range", ["min", "max", "unit"])
    ranges = {"ai": Range(0.0, 5.0, 0), "ao": Range(0.0, 10.0, 0)}
    maxdata = 4095

    class insn:
        def __init__(self):
            self.insn = self.n = self.subdev = self.chanspec = 0
            self.data = None

    class lsampl_array(list):
        def __init__(self, n):
            super().__init__([0] * n)

        def cast(self):
            return self

    class insn_array(list):
        def __init__(self, n):
            super().__init__([None] * n)

        def cast(self):
            return self

    class insnlist:
        def __init__(self):
            self.n_insns = 0
            self.insns = None

    def comedi_open(path):
        calls.append(("comedi_open", path))
        return "dev" if path == "/dev/comedi0" else None

    def comedi_do_insnlist(dev, il):
        i = card["lists"]
        card["lists"] += 1
        if i in fail_at:
            calls.append(("comedi_do_insnlist", "failed"))
            return -1
        ops = [il.insns[j] for j in range(il.n_insns)]
        calls.append(("comedi_do_insnlist", [("read" if o.insn == INSN_READ else "write", o.subdev, o.chanspec & 0xFFFF)
                                             for o in ops]))
        reads = [o for o in ops if o.insn == INSN_READ]
        v = volts[min(card["reads"], len(volts) - 1)]
        if reads:
            card["reads"] += 1
        for j, o in enumerate(reads):
            o.data[0] = int(round(v[j] / 5.0 * maxdata))
        for o in ops:
            if o.insn == INSN_WRITE:
                card["ao"][o.chanspec & 0xFFFF] = o.data[0]
        return len(ops)

    def comedi_to_phys(code, rng, mx):
        return rng.min + code * (rng.max - rng.min) / mx

    def comedi_from_phys(value, rng, mx):
        return int(round((value - rng.min) / (rng.max - rng.min) * mx))

    def comedi_data_write(dev, subdev, chan, rng, aref, data):
        calls.append(("comedi_data_write", subdev, chan, rng, aref, data))
        card["ao"][chan] = data
        return 1

    INSN_READ, INSN_WRITE = 0x04000000, 0x04000001
    mod = _module(
        "comedi.comedi",
        comedi_open=comedi_open, comedi_close=lambda dev: calls.append(("comedi_close", dev)),
        comedi_find_subdevice_by_type=lambda dev, kind, start: {"AI": 0, "AO": 1}[kind],
        comedi_get_range=lambda dev, sub, chan, rng: ranges["ai" if sub == 0 else "ao"],
        comedi_get_maxdata=lambda dev, sub, chan: maxdata,
        comedi_to_phys=comedi_to_phys, comedi_from_phys=comedi_from_phys, comedi_do_insnlist=comedi_do_insnlist,
        comedi_data_write=comedi_data_write, comedi_errno=lambda: 5, comedi_strerror=lambda e: "Input/output error",
        insn_array=insn_array, lsampl_array=lsampl_array, comedi_insn_struct=insn, comedi_insnlist_struct=insnlist,
        CR_PACK=lambda chan, rng, aref: chan | (rng << 16) | (aref << 24),
        INSN_READ=INSN_READ, INSN_WRITE=INSN_WRITE, COMEDI_SUBD_AI="AI", COMEDI_SUBD_AO="AO",
        AREF_GROUND=0, AREF_COMMON=1, AREF_DIFF=2, AREF_OTHER=3,
    )
    package = _module("comedi", comedi=mod)
    return {"comedi": package, "comedi.comedi": mod}, calls, card


def sensor_volts(n: int, x: float = 0.0254, p1: float = 3.0e5, p2: float = 2.6e5):
    """``n`` rows of (position, p1, p2) sensor voltages at the paper's scaling (rod at rest)."""
    return np.tile([x / (0.0508 / 5.0), p1 / (690e3 / 5.0), p2 / (690e3 / 5.0)], (n, 1))
