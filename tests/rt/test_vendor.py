"""Vendor backends against fake vendor modules (no hardware, no drivers here): call sequences, scaling, 5 V on exit."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from pneuservo.params import ParameterError
from pneuservo.rt.config import (
    BackendName,
    ComediIo,
    IoChannels,
    IoConfig,
    IoScaling,
    LabjackIo,
    NidaqmxIo,
    SafetyConfig,
    TimingConfig,
    TimingStrategy,
    ValveScale,
)
from pneuservo.rt.safety import TripReason

from . import fakes
from .helpers import play_scenario, short_position

N = 300  # samples of the short runs (0.3 s)


def install(monkeypatch, modules: dict) -> None:
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)


def run(io: IoConfig):
    return play_scenario(short_position(N * 1e-3), io, install_signals=False)


def check_hardware_result(report) -> None:
    r = report.result
    assert np.allclose(r["x_meas"], 0.0254, atol=2e-5)
    assert np.array_equal(r["x"], r["x_meas"]) and np.all(np.isnan(r["v"]))  # no truth on hardware
    assert r.metadata["rt"]["truth"].startswith("measured")


# --------------------------------------------------------------------------- NI-DAQmx
NI_CHANNELS = IoChannels(position="Dev1/ai0", p1="Dev1/ai1", p2="Dev1/ai2", valve1="Dev1/ao0", valve2="Dev1/ao1")


def ni_io(**safety) -> IoConfig:
    return IoConfig(backend=BackendName.NIDAQMX, channels=NI_CHANNELS, nidaqmx=NidaqmxIo(watchdog_timeout=0.01),
                    safety=SafetyConfig(**safety), timing=TimingConfig(strategy=TimingStrategy.AUTO))


def test_nidaqmx_call_sequence(monkeypatch):
    modules, calls = fakes.fake_nidaqmx(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    report = run(ni_io())
    assert report.exit_code == 0 and report.summary["strategy"] == "device"  # the sample clock paces
    check_hardware_result(report)
    names = [(c[0], c[1]) for c in calls]
    assert calls[:4] == [("pneuservo_ai", "Task"),
                         ("pneuservo_ai", "add_ai_voltage_chan", "Dev1/ai0", "RSE", 0.0, 10.0),
                         ("pneuservo_ai", "add_ai_voltage_chan", "Dev1/ai1", "RSE", 0.0, 10.0),
                         ("pneuservo_ai", "add_ai_voltage_chan", "Dev1/ai2", "RSE", 0.0, 10.0)]
    # before any clock: both valves at 5 V by a software-timed write
    first_write = names.index(("pneuservo_ao", "write"))
    assert calls[first_write][2:] == ([5.0, 5.0], True)
    assert ("pneuservo_watchdog", "cfg_watchdog_ao_expir_states",
            [("Dev1/ao0", 5.0, "VOLTAGE"), ("Dev1/ao1", 5.0, "VOLTAGE")]) in calls
    timing = [c for c in calls if c[1] == "cfg_samp_clk_timing"]
    assert timing == [("pneuservo_ai", "cfg_samp_clk_timing", 1000.0, "", "HW_TIMED_SINGLE_POINT"),
                      ("pneuservo_ao", "cfg_samp_clk_timing", 1000.0, "/Dev1/ai/SampleClock", "HW_TIMED_SINGLE_POINT")]
    assert names.index(("pneuservo_ao", "start")) < names.index(("pneuservo_ai", "start"))  # AO waits for AI's clock
    writes = [c[2] for c in calls if c[1] == "write_one_sample"]
    assert len(writes) >= N + 1
    assert np.allclose(writes[1:N + 1], np.column_stack([report.result["u1"], report.result["u2"]]))
    assert writes[-1] == [5.0, 5.0]  # safe() on the way out
    assert names.count(("pneuservo_watchdog", "reset_timer")) >= N // 3
    for task in ("pneuservo_ai", "pneuservo_ao", "pneuservo_watchdog"):
        assert (task, "close") in names


def test_nidaqmx_late_reads_are_misses(monkeypatch):
    modules, calls = fakes.fake_nidaqmx(fakes.sensor_volts(N), late_at={100, 101, 102})
    install(monkeypatch, modules)
    report = run(ni_io())
    assert report.outcome.trip.reason is TripReason.CONSECUTIVE_MISSES
    assert "late read (error -209802)" in report.message
    assert [c[2] for c in calls if c[1] == "write_one_sample"][-1] == [5.0, 5.0]


@pytest.mark.parametrize("late", [{100}, {100, 101}])
def test_a_late_read_is_one_miss_not_two(monkeypatch, late):
    # the timed-out read is counted once: the device index that skips it next is not a second miss,
    # so two late reads stay below the limit of three in a row
    modules, _ = fakes.fake_nidaqmx(fakes.sensor_volts(N), late_at=late)
    install(monkeypatch, modules)
    report = run(ni_io())
    assert report.outcome.misses == len(late) and report.outcome.trip is None and report.exit_code == 0


def test_a_missing_vendor_package_leaves_no_log_behind(monkeypatch, tmp_path):
    # the backend fails at open (nidaqmx not installed): one clear error, and no empty log in
    # the way of the corrected command
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # "import nidaqmx" raises ImportError
    with pytest.raises(ParameterError, match="nidaqmx"):
        play_scenario(short_position(N * 1e-3), ni_io(), dir=tmp_path, install_signals=False)
    assert not any(tmp_path.iterdir())


def test_nidaqmx_output_range_is_checked_before_opening(monkeypatch):
    modules, calls = fakes.fake_nidaqmx(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    io = dataclasses.replace(ni_io(), nidaqmx=NidaqmxIo(ao_max=5.0))
    with pytest.raises(ParameterError, match="io.scaling.valve1: a valve command of 10 V needs 10 V"):
        run(io)
    assert calls == []  # nothing was opened


# --------------------------------------------------------------------------- LabJack
LJ_CHANNELS = IoChannels(position="AIN0", p1="AIN1", p2="AIN2", valve1="DAC0", valve2="DAC1")
DOUBLED = IoScaling(valve1=ValveScale(gain=2.0), valve2=ValveScale(gain=2.0))


def lj_io(**safety) -> IoConfig:
    return IoConfig(backend=BackendName.LABJACK, channels=LJ_CHANNELS, scaling=DOUBLED,
                    labjack=LabjackIo(watchdog_timeout=0.05), safety=SafetyConfig(**safety))


def test_labjack_call_sequence(monkeypatch):
    modules, calls = fakes.fake_ljm(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    report = run(lj_io())
    assert report.exit_code == 0 and report.summary["strategy"] == "device"
    check_hardware_result(report)
    assert calls[0] == ("openS", "T7", "USB", "ANY")
    assert calls[1][0] == "eWriteNames" and calls[1][3][:3] == ["AIN0_RANGE", "AIN0_RESOLUTION_INDEX", "AIN0_SETTLING_US"]
    assert calls[2] == ("eWriteNames", 7, 2, ["DAC0", "DAC1"], [2.5, 2.5])  # 5 V at the valves after the x2 amplifier
    watchdog = calls[3]
    assert watchdog[3][0] == watchdog[3][-1] == "WATCHDOG_ENABLE_DEFAULT" and watchdog[4][0] == 0 and watchdog[4][-1] == 1
    wd = dict(zip(watchdog[3][1:-1], watchdog[4][1:-1]))
    assert wd["WATCHDOG_DAC0_DEFAULT"] == wd["WATCHDOG_DAC1_DEFAULT"] == 2.5 and wd["WATCHDOG_TIMEOUT_S_DEFAULT"] == 0.05
    assert ("startInterval", 1, 1000) in calls
    transactions = [c for c in calls if c[0] == "eNames"]
    assert len(transactions) == N
    assert all(c[3] == ["DAC0", "DAC1", "AIN0", "AIN1", "AIN2"] and c[4] == [1, 1, 0, 0, 0] for c in transactions)
    # one transaction per period: it carries the previous period's command (halved for the amplifier)
    assert transactions[0][5][:2] == [2.5, 2.5]
    sent = np.array([c[5][:2] for c in transactions[1:]]) * 2.0
    assert np.allclose(sent, np.column_stack([report.result["u1_cmd"], report.result["u2_cmd"]])[:-1])
    assert calls[-3:] == [("eWriteNames", 7, 2, ["DAC0", "DAC1"], [2.5, 2.5]), ("cleanInterval", 1), ("close", 7)]


def test_labjack_skipped_intervals_are_misses(monkeypatch):
    modules, calls = fakes.fake_ljm(fakes.sensor_volts(N), skipped_at={150: 3})
    install(monkeypatch, modules)
    report = run(lj_io())
    assert report.outcome.trip.reason is TripReason.CONSECUTIVE_MISSES
    assert "3 samples skipped by the device clock" in report.message
    assert calls[-3][3:] == (["DAC0", "DAC1"], [2.5, 2.5])


def test_a_failed_safe_state_write_is_reported_not_swallowed(monkeypatch, capsys):
    # safe() never raises (every failure path calls it), so a device that refuses the 5 V write must
    # be said on stderr: the operator needs to know the valves may not be at 5 V
    modules, calls = fakes.fake_ljm(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    from pneuservo.rt.backends.ljm import LabjackBackend

    backend = LabjackBackend(lj_io())
    backend.handle = 7  # as after open()
    backend.ljm = modules["labjack.ljm"]

    def refuse(*args):
        raise RuntimeError("LJME_DEVICE_NOT_OPEN")

    monkeypatch.setattr(backend.ljm, "eWriteNames", refuse)
    backend.safe()  # does not raise ...
    err = capsys.readouterr().err
    assert "labjack backend: writing 5 V to both valves" in err and "LJME_DEVICE_NOT_OPEN" in err  # ... and says so


def test_labjack_dac_range_is_0_to_5V():
    io = IoConfig(backend=BackendName.LABJACK, channels=LJ_CHANNELS)
    with pytest.raises(ParameterError, match="T7 DACs are 0-5 V"):
        run(io)


# --------------------------------------------------------------------------- comedi
def comedi_io(combined: bool = False, device: str = "/dev/comedi0") -> IoConfig:
    return IoConfig(backend=BackendName.COMEDI, comedi=ComediIo(device=device, combined=combined),
                    timing=TimingConfig(strategy=TimingStrategy.FREE))


@pytest.mark.parametrize("combined", [False, True])
def test_comedi_call_sequence(monkeypatch, combined):
    modules, calls, card = fakes.fake_comedi(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    report = run(comedi_io(combined))
    assert report.exit_code == 0
    check_hardware_result(report)
    assert calls[0] == ("comedi_open", "/dev/comedi0")
    lists = [c[1] for c in calls if c[0] == "comedi_do_insnlist"]
    reads = [("read", 0, 0), ("read", 0, 1), ("read", 0, 2)]
    writes = [("write", 1, 0), ("write", 1, 1)]
    if combined:  # one ioctl per period: the previous command, then this period's reads
        assert lists[0] == reads and all(x == writes + reads for x in lists[1:])
        assert len(lists) == N
    else:
        assert lists[0::2] == [reads] * N and lists[1::2] == [writes] * N
    # the applied voltages are what the 12-bit codes give back, and the card ends at 5 V (code 2048 of 4095)
    assert np.allclose(report.result["u1"], report.result["u1_cmd"].clip(0, 10), atol=10 / 4095)
    assert card["ao"] == {0: 2048, 1: 2048}
    assert calls[-1] == ("comedi_close", "dev") and calls[-2][0] == "comedi_data_write"


def test_comedi_failed_instruction_list_is_a_backend_error(monkeypatch):
    modules, calls, card = fakes.fake_comedi(fakes.sensor_volts(N), fail_at={101})
    install(monkeypatch, modules)
    report = run(comedi_io())
    assert report.outcome.trip.reason is TripReason.BACKEND_ERROR
    assert "Input/output error" in report.message and report.exit_code == 1
    assert card["ao"] == {0: 2048, 1: 2048}


def test_comedi_missing_device(monkeypatch):
    modules, calls, card = fakes.fake_comedi(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    report = run(comedi_io(device="/dev/comedi9"))
    assert report.outcome.trip.reason is TripReason.BACKEND_ERROR
    assert "cannot open /dev/comedi9" in report.message and report.outcome.samples == 0


def test_a_failed_safe_state_write_ends_the_run_unconfirmed(monkeypatch, capsys, tmp_path):
    # the card refuses the plain 5 V writes of safe() (the run's own writes go through instruction lists):
    # the run completes its samples, yet it must not end as if the valves were confirmed at 5 V
    modules, calls, card = fakes.fake_comedi(fakes.sensor_volts(N))

    def refuse(*args):
        raise OSError("comedi_data_write: Input/output error")

    monkeypatch.setattr(modules["comedi.comedi"], "comedi_data_write", refuse)
    install(monkeypatch, modules)
    report = play_scenario(short_position(N * 1e-3), comedi_io(), dir=tmp_path, install_signals=False)
    err = capsys.readouterr().err
    assert "comedi backend: writing 5 V to both valves (the valves may not be at 5 V) failed" in err
    assert report.outcome.completed and not report.outcome.safe_confirmed
    assert report.exit_code == 1 and "the 5 V safe state is not confirmed" in report.message
    assert report.summary["safe_confirmed"] is False and report.summary["safe_failures"]
    assert report.result.metadata["rt"]["safe_confirmed"] is False
    from pneuservo.sim.logs import open_log

    saved = open_log(next(p for p in report.files if p.suffix == ".parquet"))
    assert saved.metadata["rt"]["safe_confirmed"] is False


def test_a_run_whose_safe_state_went_out_is_confirmed(monkeypatch):
    modules, calls, card = fakes.fake_comedi(fakes.sensor_volts(N))
    install(monkeypatch, modules)
    report = run(comedi_io())
    assert report.exit_code == 0 and report.outcome.safe_confirmed and report.summary["safe_confirmed"] is True
