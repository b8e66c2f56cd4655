"""Hardware in the loop: the udp backend against `hil serve` in another process; faults injected by the server.

Each fault test states its bound: the period by which the runtime has both valves at 5 V
(the plant server confirms it held 5 V), its message, its exit code and a readable log.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time

import numpy as np
import pytest

from pneuservo.rt.config import UdpIo
from pneuservo.rt.safety import EXIT_FAILURE, EXIT_SAFE_STATE, TripReason
from pneuservo.rt.session import run_on_rig
from pneuservo.sim.run import run_scenario

from .helpers import check_log, last_session, short_position, start_server, stop_server, udp_io
from .test_sim_backend import assert_same_signals

FAULT_AT = 300


def test_lockstep_equals_run_scenario(lockstep_server, tmp_path):
    port, _ = lockstep_server
    sc = short_position()
    simulated = run_scenario(sc)
    report = run_on_rig(sc, udp_io(port), out_dir=tmp_path)
    assert report.exit_code == 0 and report.outcome.completed
    assert_same_signals(simulated, report.result)
    stats = report.outcome.backend_stats
    assert stats["duplicates"] == stats["out_of_order"] == stats["malformed"] == 0
    check_log(report)


def run_fault(port, tmp_path, rule: str, **safety):
    report = run_on_rig(short_position(), udp_io(port, faults=(rule,), **safety), out_dir=tmp_path,
                        install_signals=False)
    assert report.outcome.trip is not None, f"{rule}: the run did not go to the safe state"
    return report


@pytest.mark.parametrize("rule, reason, periods, words", [
    (f"drop@{FAULT_AT}:0", TripReason.CONSECUTIVE_MISSES, 3, "missed in a row"),
    (f"delay@{FAULT_AT}:0:0.3", TripReason.CONSECUTIVE_MISSES, 3, "missed in a row"),
    (f"silent@{FAULT_AT}:0", TripReason.CONSECUTIVE_MISSES, 3, "no answer to command"),
    (f"duplicate@{FAULT_AT}:0", TripReason.LINK_FAULT, 3, "duplicate"),
    (f"reorder@{FAULT_AT}:0", TripReason.LINK_FAULT, 3, "out-of-order"),
    (f"nan@{FAULT_AT}:0", TripReason.SENSOR_INVALID, 0, "not a number"),
    (f"out_of_range@{FAULT_AT}:0:2e6", TripReason.PRESSURE_LIMIT, 0, "p1 = 2000.0 kPa"),
])
def test_fault_sends_both_valves_to_5V(lockstep_server, tmp_path, rule, reason, periods, words):
    port, log_dir = lockstep_server
    report = run_fault(port, tmp_path, rule)
    trip = report.outcome.trip
    assert trip.reason is reason, trip
    assert FAULT_AT <= trip.index <= FAULT_AT + periods
    assert words in report.message and "both valves at 5 V" in report.message
    assert report.exit_code == EXIT_SAFE_STATE
    server = last_session(log_dir)
    kind = rule.split("@")[0]
    assert server["faults_applied"].get(kind, 0) >= 1  # the server did inject it
    if reason is not TripReason.CONSECUTIVE_MISSES or rule.startswith(("drop", "delay")):
        # the plant received the 5 V command within the stated periods and held it (a command answers the
        # last sample the client got: 299 when sample 300 never arrived)
        assert server["valves_held_at_5V"]
        assert FAULT_AT - 1 <= server["first_safe_command_index"] <= FAULT_AT + periods
    rows_after = report.outcome.samples > trip.index
    check_log(report, safe_after=trip.index if rows_after else None)


def test_server_crash_mid_run(lockstep_server, tmp_path):
    """The plant server dies (no goodbye) at sample 300: the next exchange finds it gone."""
    proc, port = start_server("--mode", "lockstep", "--test-hooks")
    try:
        report = run_fault(port, tmp_path, f"crash@{FAULT_AT}")
        proc.wait(10)
        assert proc.returncode == 3  # the fault's os._exit: a crash, not a clean end
    finally:
        stop_server(proc)
    trip = report.outcome.trip
    assert trip.reason in (TripReason.BACKEND_ERROR, TripReason.CONSECUTIVE_MISSES)
    assert FAULT_AT - 1 <= trip.index <= FAULT_AT + 3
    assert report.exit_code in (EXIT_FAILURE, EXIT_SAFE_STATE)
    assert report.outcome.safe_calls >= 1  # 5 V was sent (to whatever is left of the plant)
    check_log(report)


def test_server_killed_during_a_real_time_run(tmp_path):
    """SIGKILL to the plant server of a run paced at 1 kHz: the runtime stops early, safe, with a complete log."""
    import dataclasses

    from pneuservo.rt.config import SafetyConfig, TimingConfig, TimingStrategy

    proc, port = start_server("--mode", "lockstep")
    try:
        io = dataclasses.replace(udp_io(port, timeout=0.05), timing=TimingConfig(strategy=TimingStrategy.SLEEP_SPIN),
                                 safety=SafetyConfig(max_consecutive_misses=50, max_miss_fraction=0.5))
        import threading

        def kill_later():
            time.sleep(1.0)
            os.kill(proc.pid, signal.SIGKILL)

        threading.Thread(target=kill_later, daemon=True).start()
        report = run_on_rig(short_position(4.0), io, out_dir=tmp_path, install_signals=False)
    finally:
        stop_server(proc)
    assert not report.outcome.completed and report.outcome.samples < 4000
    assert report.outcome.trip.reason in (TripReason.BACKEND_ERROR, TripReason.CONSECUTIVE_MISSES)
    assert report.exit_code != 0 and report.outcome.safe_calls >= 1
    check_log(report)


WATCHDOG = 25  #: periods without a command before the plant server holds 5 V (test below)


def test_free_running_server_goes_to_5V_when_the_client_falls_silent(tmp_path):
    """The plant's own watchdog: no command for k periods and it holds 5 V (latched, flagged in every packet).

    k = 25 here (the free-running server's default is 5): the client below is Python on a shared machine, and a
    pause of 5 ms before it answered sample 16 once tripped the watchdog early (correctly, but
    before the silence this test stages); 25 ms pauses of the client are far rarer."""
    import socket

    from pneuservo.rt import protocol as pr
    from pneuservo.sim.scenario import scenario_to_dict

    proc, port = start_server("--mode", "free", "--watchdog", str(WATCHDOG), log_dir=tmp_path)
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect(("127.0.0.1", port))
        sock.settimeout(5.0)
        sock.send(pr.pack_control(pr.RESET, 7, {"nonce": 7, "scenario": scenario_to_dict(short_position(2.0))}))
        buf = bytearray(pr.MAX_DATAGRAM)
        flags_seen = []
        while True:
            n = sock.recv_into(buf)
            kind = pr.packet_type(buf, n)
            if kind != pr.MEAS:
                continue
            _, _, _, seq, flags, *_ = pr.MEAS_STRUCT.unpack_from(buf)
            flags_seen.append((seq, flags))
            if seq < 50:  # answer the first 50 samples with a command that is not 5 V
                sock.send(pr.CMD_STRUCT.pack(pr.MAGIC, pr.VERSION, pr.CMD, seq, 0, time.monotonic_ns(), 6.0, 4.0))
            if seq > 200:
                break
        sock.send(pr.pack_control(pr.BYE, 7, {}))
        sock.close()
        deadline = time.monotonic() + 10
        while not list(tmp_path.glob("session-*.json")) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop_server(proc)
    server = last_session(tmp_path)
    # the last command answered sample 49; the k-th period without a command (period 49 + k) is
    # at 5 V (later if the server itself missed ticks)
    assert 49 + WATCHDOG <= server["watchdog_index"] <= 49 + WATCHDOG + 20
    assert server["valves_held_at_5V"]
    flagged = [seq for seq, flags in flags_seen if flags & 1]
    assert flagged and flagged[0] >= server["watchdog_index"]
    assert all(flags & 1 for seq, flags in flags_seen if seq >= flagged[0])


def test_session_refused_for_remote_faults_without_test_hooks(tmp_path):
    proc, port = start_server("--mode", "lockstep")
    try:
        report = run_on_rig(short_position(), udp_io(port, faults=("drop@10",)), install_signals=False)
    finally:
        stop_server(proc)
    assert report.outcome.trip.reason is TripReason.BACKEND_ERROR
    assert "without test hooks" in report.message and report.exit_code == EXIT_FAILURE
    assert report.outcome.samples == 0


def test_no_server_is_a_clear_backend_error():
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # a port nobody listens on
    io = dataclasses.replace(udp_io(port), udp=UdpIo(port=port, connect_timeout=0.3))
    report = run_on_rig(short_position(), io, install_signals=False)
    assert report.outcome.trip.reason is TripReason.BACKEND_ERROR
    assert "no HIL plant server at" in report.message and "connection refused" in report.message
    assert np.isnan(report.summary["timing"]["lateness_us"]["p50"])


@pytest.mark.parametrize("reply", [b"{not json", b'{"ok": true, "mode": "lockstep", "period": "abc"}', b"[1, 2]"])
def test_a_malformed_ack_is_dropped_and_named(reply):
    # a server that answers RESET with a valid header and a broken body: the client drops the
    # packet (as any malformed one), keeps waiting, and its error at the end names what it dropped
    import socket
    import threading

    from pneuservo.rt import protocol as pr

    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(120.0)  # the client may compile its kernels before it sends RESET

    def answer() -> None:
        try:
            data, addr = server.recvfrom(pr.MAX_DATAGRAM)
            _, session, _ = pr.unpack_control(data, len(data))
            server.sendto(pr.CONTROL_HEADER.pack(pr.MAGIC, pr.VERSION, pr.ACK, session) + reply, addr)
        except OSError:
            pass

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    try:
        io = udp_io(server.getsockname()[1])
        io = dataclasses.replace(io, udp=dataclasses.replace(io.udp, connect_timeout=1.0))
        report = run_on_rig(short_position(0.05), io, install_signals=False)
        assert report.exit_code == EXIT_FAILURE and report.outcome.trip.reason is TripReason.BACKEND_ERROR
        assert "malformed ACK dropped" in report.message and not report.outcome.traceback
    finally:
        server.close()
        thread.join(5.0)
