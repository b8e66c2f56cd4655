"""Hardware in the loop: the udp backend against `hil serve` in another process; faults injected by the server.

Each fault test states its bound: the period by which the runtime has both valves at 5 V
(the plant server confirms it held 5 V), its message, its exit code and a readable log.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from pneuservo.rt.config import TimingConfig, TimingStrategy, UdpIo, UdpMode
from pneuservo.rt.safety import EXIT_FAILURE, EXIT_SAFE_STATE, TripReason
from pneuservo.runs import run
from pneuservo.sim.plan import prepare

from .helpers import check_log, last_session, play_scenario, short_position, start_server, stop_server, udp_io
from .test_sim_backend import assert_same_signals

FAULT_AT = 300


def test_lockstep_equals_the_simulated_run(lockstep_server, tmp_path):
    port, _ = lockstep_server
    sc = short_position()
    simulated = run(prepare(sc))
    report = play_scenario(sc, udp_io(port), dir=tmp_path)
    assert report.exit_code == 0 and report.outcome.completed
    assert_same_signals(simulated, report.result)
    stats = report.outcome.backend_stats
    assert stats["duplicates"] == stats["out_of_order"] == stats["malformed"] == 0
    check_log(report)


def run_fault(port, tmp_path, rule: str, **safety):
    report = play_scenario(short_position(), udp_io(port, faults=(rule,), **safety), dir=tmp_path,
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


def free_io(port, faults=(), **safety):
    """A udp-backend configuration for a free-running server (its packets pace the loop)."""
    io = udp_io(port, faults=faults, **safety)
    return dataclasses.replace(io, udp=dataclasses.replace(io.udp, mode=UdpMode.FREE),
                               timing=TimingConfig(strategy=TimingStrategy.AUTO))


def test_crash_fires_when_a_free_running_server_skips_its_sample(monkeypatch):
    """A free-running server that missed periods sends sample 302 after 299: a crash@300 still dies there
    (before, it needed the packet of sample 300 itself, and the run could end with the server alive)."""
    from pneuservo.rt import hil
    from pneuservo.rt.faults import FaultPlan

    class Crashed(Exception):
        pass

    def crash(code):
        raise Crashed(code)

    monkeypatch.setattr(hil.os, "_exit", crash)
    session = hil._Session.__new__(hil._Session)  # only what send() reads: its faults and its socket
    session.faults, session.packets_hit, session.held_packet = FaultPlan.from_texts(["crash@300"]), [0], b""
    sent = []
    session._out = sent.append
    session.send(b"299", 299, free=True)
    with pytest.raises(Crashed, match="3"):
        session.send(b"302", 302, free=True)
    assert sent == [b"299"]


@pytest.mark.parametrize("mode", ["lockstep", "free"])
def test_server_crash_mid_run_is_one_error(tmp_path, mode):
    """The plant server dies (no goodbye) at sample 300: whichever exchange finds it gone, the run ends the same
    way: a backend error saying so, exit code 1, the 5 V command in the last row, the safe state unconfirmed."""
    proc, port = start_server("--mode", mode, "--test-hooks", *(["--watchdog", "500"] if mode == "free" else []))
    try:
        rule = f"crash@{FAULT_AT}"
        io = udp_io(port, faults=(rule,)) if mode == "lockstep" else free_io(  # free: this VM may miss periods
            port, (rule,), max_consecutive_misses=1000, max_miss_fraction=1.0)
        report = play_scenario(short_position(), io, dir=tmp_path, install_signals=False)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the run ended before the server crashed: {report.message}")
        assert proc.returncode == 3  # the fault's os._exit: a crash, not a clean end
    finally:
        stop_server(proc)
    trip = report.outcome.trip
    assert trip is not None and trip.reason is TripReason.BACKEND_ERROR, report.message
    assert f"the HIL plant server at 127.0.0.1:{port} is gone" in report.message
    assert report.exit_code == EXIT_FAILURE
    # lockstep: the client's sample is the server's; free-running, the server counts from its own clock's start, which
    # leads the client's first period by the session set-up: a few periods on a busy machine
    assert FAULT_AT - (1 if mode == "lockstep" else 10) <= trip.index <= FAULT_AT + 3
    assert not report.outcome.safe_confirmed and "not confirmed" in report.message
    check_log(report)
    last = report.result
    assert last["u1_cmd"][-1] == last["u2_cmd"][-1] == 5.0 and last["safe"][-1] == 1.0
    assert np.isnan(last["x_meas"][-1])  # the 5 V command of a period whose read failed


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
        report = play_scenario(short_position(4.0), io, dir=tmp_path, install_signals=False)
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
        report = play_scenario(short_position(), udp_io(port, faults=("drop@10",)), install_signals=False)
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
    report = play_scenario(short_position(), io, install_signals=False)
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
        report = play_scenario(short_position(0.05), io, install_signals=False)
        assert report.exit_code == EXIT_FAILURE and report.outcome.trip.reason is TripReason.BACKEND_ERROR
        assert "malformed ACK dropped" in report.message and not report.outcome.traceback
    finally:
        server.close()
        thread.join(5.0)


def test_a_silent_server_leaves_the_5V_command_in_the_log(lockstep_server, tmp_path):
    """The server stops answering: the run trips on missed periods and its last row is the 5 V command it sent."""
    port, _ = lockstep_server
    report = run_fault(port, tmp_path, f"silent@{FAULT_AT}:0")
    trip = report.outcome.trip
    assert trip.reason is TripReason.CONSECUTIVE_MISSES
    check_log(report)
    r = report.result
    k = np.round(r.t / 1e-3)
    assert k[-1] >= trip.index and np.isnan(r["x_meas"][-1])
    assert r["u1_cmd"][-1] == r["u2_cmd"][-1] == 5.0 and r["safe"][-1] == 1.0


@pytest.mark.parametrize("delayed", [1, 2])
def test_a_late_answer_and_its_retransmission_are_not_duplicates(lockstep_server, delayed):
    """A late answer makes the client resend; the server answers the resend too. The second copy of the sample
    (the late original, or the flagged answer to the resend when the original came first) is the answer the client
    asked for: three such within a second used to trip the run as duplicates."""
    port, _ = lockstep_server
    rules = tuple(f"delay@{start}:{delayed}:0.06" for start in (100, 150, 200))  # timeout 50 ms: one resend each
    report = play_scenario(short_position(3.0), udp_io(port, faults=rules), install_signals=False)
    stats = report.outcome.backend_stats
    assert report.exit_code == 0 and report.outcome.completed, report.message
    assert stats["duplicates"] == 0 and stats["out_of_order"] == 0
    assert stats["late_answers"] >= 3 and stats["retransmissions"] >= 3  # more if this machine paused as well
    assert report.outcome.link_faults == 0


def test_a_late_answer_that_comes_after_a_newer_resend_is_still_a_late_answer(lockstep_server):
    """Sample 100's original answer is 120 ms late: the client resends it at 50 ms, goes on with the resend's
    answer, and resends sample 102 (60 ms late) before 100's original arrives. That copy is still the second
    answer to a resent command, not a packet out of order (the client keeps every recent resend, not the last)."""
    port, _ = lockstep_server
    rules = ("delay@100:1:0.12", "delay@102:1:0.06")
    report = play_scenario(short_position(2.0), udp_io(port, faults=rules), install_signals=False)
    stats = report.outcome.backend_stats
    assert report.exit_code == 0 and report.outcome.completed, report.message
    assert stats["retransmissions"] >= 2 and stats["late_answers"] >= 2
    assert stats["duplicates"] == 0 and stats["out_of_order"] == 0, stats


def test_packets_discarded_by_a_read_that_times_out_count(lockstep_server):
    """Sample 300 comes twice, then the answer to the next command is lost: the read that discards the copy and
    times out still reports it (twice in the run: two link faults, below the trip's three)."""
    port, _ = lockstep_server
    rules = ("duplicate@300:1", "drop@301:1", "duplicate@600:1", "drop@601:1")
    report = play_scenario(short_position(), udp_io(port, faults=rules), install_signals=False)
    assert report.exit_code == 0 and report.outcome.completed, report.message
    assert report.outcome.backend_stats["duplicates"] == 2
    assert report.outcome.link_faults == 2 and report.outcome.timeouts >= 2
    assert report.result["anomalies"][-1] == 2


def test_three_packets_discarded_by_timed_out_reads_trip(lockstep_server):
    port, _ = lockstep_server
    rules = tuple(r for start in (300, 400, 500) for r in (f"duplicate@{start}:1", f"drop@{start + 1}:1"))
    report = play_scenario(short_position(), udp_io(port, faults=rules), install_signals=False)
    assert report.outcome.trip is not None and report.outcome.trip.reason is TripReason.LINK_FAULT
    assert report.outcome.trip.index >= 500 and report.exit_code == EXIT_SAFE_STATE  # (the period's index)
    assert "duplicate of sample 500" in report.message


class _RecordingProxy:
    """A UDP relay between the client and a plant server that keeps every command the client sends."""

    def __init__(self, server_port: int):
        import socket
        import threading

        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.connect(("127.0.0.1", server_port))
        self.commands: list[tuple] = []
        self.running = True
        self.thread = threading.Thread(target=self._relay, daemon=True)
        self.thread.start()

    def _relay(self) -> None:
        import select

        from pneuservo.rt import protocol as pr

        client = None
        while self.running:
            for sock in select.select([self.front, self.back], [], [], 0.05)[0]:
                try:
                    data, addr = sock.recvfrom(pr.MAX_DATAGRAM)
                except OSError:
                    continue
                if sock is self.front:
                    client = addr
                    if pr.packet_type(data, len(data)) == pr.CMD:
                        self.commands.append(pr.CMD_STRUCT.unpack(data)[3:])  # seq, flags, t_send, u1, u2
                    self.back.send(data)
                elif client is not None:
                    self.front.sendto(data, client)

    def close(self) -> None:
        self.running = False
        self.thread.join(5.0)
        self.front.close()
        self.back.close()


def test_every_command_from_the_trip_on_carries_SAFE(lockstep_server):
    """A NaN at sample 300 trips at once: the command answering sample 300 and every later one (the 50 ms of
    post-fault commands, then the final ones) carry the SAFE flag with 5 V, so the plant knows from the first."""
    from pneuservo.rt import protocol as pr

    port, _ = lockstep_server
    proxy = _RecordingProxy(port)
    try:
        report = play_scenario(short_position(), udp_io(proxy.port, faults=(f"nan@{FAULT_AT}:1",)), install_signals=False)
    finally:
        proxy.close()
    assert report.outcome.trip.reason is TripReason.SENSOR_INVALID and report.outcome.trip.index == FAULT_AT
    before = [c for c in proxy.commands if c[0] < FAULT_AT]
    after = [c for c in proxy.commands if c[0] >= FAULT_AT]
    assert len(after) >= 50  # the post-fault time at 1 ms
    assert all(flags & pr.CMD_SAFE and u1 == u2 == 5.0 for _, flags, _, u1, u2 in after), after[:3]
    assert not any(flags & pr.CMD_SAFE for _, flags, *_ in before)


@pytest.mark.parametrize("mode", ["lockstep", "free"])
def test_a_drop_rule_drops_that_many_packets_in_both_modes(tmp_path, mode):
    """drop@100:5 is five packets whatever the mode: in lockstep sample 100's answer and four retransmissions,
    then the fifth retransmission gets through and the run goes on (it used to drop every one)."""
    proc, port = start_server("--mode", mode, "--test-hooks", "--no-feed", *(["--watchdog", "500"] if mode == "free"
                                                                                else []), log_dir=tmp_path)
    try:
        relaxed = {"max_consecutive_misses": 10, "max_miss_fraction": 0.5}
        io = udp_io(port, faults=("drop@100:5",), **relaxed) if mode == "lockstep" else free_io(
            port, ("drop@100:5",), **relaxed)
        report = play_scenario(short_position(0.5), io, install_signals=False)
        deadline = time.monotonic() + 10
        while not list(tmp_path.glob("session-*.json")) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop_server(proc)
    assert last_session(tmp_path)["faults_applied"]["drop"] == 5
    if mode == "lockstep":
        assert report.exit_code == 0 and report.outcome.completed, report.message
        assert report.outcome.timeouts >= 5
