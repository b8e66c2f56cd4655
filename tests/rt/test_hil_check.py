"""``pneuservo hil check``: hil serve and the example server pass; a server that breaks a rule fails that rule."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from pneuservo.rt.hil_check import NOT_REACHED, RULES, check_server
from pneuservo.rt.safety import EXIT_FAILURE
from pneuservo.sim.scenario import Calibration, builtin_scenario

from .helpers import play_scenario, pneuservo, start_server, stop_server, udp_io

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "hil_plant_server.py"
LOCKSTEP_ONLY = {"retransmission", "stale-and-future"}


def start_example(path: Path = EXAMPLE, *args: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, str(path), "--port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "udp://" not in line:
        proc.kill()
        raise RuntimeError(f"the example server did not start: {line!r} {proc.stderr.read()}")
    return proc, int(line.split("udp://", 1)[1].split()[0].rsplit(":", 1)[1])


def verdicts(results) -> dict[str, bool | None]:
    return {r.rule: r.passed for r in results}


@pytest.mark.parametrize("mode", ["lockstep", "free"])
def test_hil_serve_passes_every_rule(mode):
    proc, port = start_server("--mode", mode, "--no-feed")
    try:
        results = check_server("127.0.0.1", port, 0.001, mode)
    finally:
        stop_server(proc)
    expected = {rule: (None if mode == "free" and rule in LOCKSTEP_ONLY else True) for rule in RULES}
    assert verdicts(results) == expected, [r for r in results if r.passed is not expected[r.rule]]


def test_the_example_server_passes_the_checker_on_the_command_line(capsys):
    proc, port = start_example()
    try:
        code = pneuservo(["hil", "check", f"127.0.0.1:{port}", "--mode", "lockstep"])
    finally:
        stop_server(proc)
    out = capsys.readouterr().out
    assert code == 0, out
    assert "every rule passed (15 passed, 0 not applicable to this mode)" in out
    assert all(rule in out for rule in RULES)


@pytest.mark.parametrize("original, broken, rule", [
    # the ACK does not echo the RESET's nonce
    ("sock.sendto(ack, peer)\n        pending", "sock.sendto(ack[:8] + bytes(4) + ack[12:], peer)\n        pending",
     "nonce-echo"),
    # a repeated command is answered without the retransmitted flag
    ('struct.unpack_from("<I", last, 12)[0] | FLAG_RETRANSMITTED', 'struct.unpack_from("<I", last, 12)[0]',
     "retransmission"),
    # no measurement 0 until the first command
    ("    sock.sendto(last, peer)  # measurement 0, unprompted", "    pass", "measurement-0"),
    # the watchdog never fires
    ("flags |= FLAG_WATCHDOG  # silent", "last_command = time.monotonic()  # silent", "watchdog"),
], ids=["no-nonce-echo", "no-retransmitted-flag", "no-measurement-0", "no-watchdog"])
def test_a_server_that_breaks_a_rule_fails_that_rule(tmp_path, capsys, original, broken, rule):
    source = EXAMPLE.read_text()
    assert original in source
    path = tmp_path / "broken_server.py"
    path.write_text(source.replace(original, broken))
    proc, port = start_example(path)
    try:
        code = pneuservo(["hil", "check", f"127.0.0.1:{port}", "--timeout", "0.2"])
    finally:
        stop_server(proc)
    captured = capsys.readouterr()
    assert code == 1
    failed = captured.err.split("failed:", 1)[1].split()
    assert rule in [name.strip(",") for name in failed]
    assert "handshake" not in captured.err


def test_no_server_fails_the_handshake():
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    results = check_server("127.0.0.1", port, 0.001, connect_timeout=0.5)
    failed = [r for r in results if r.passed is False]
    assert len(failed) == 1 and "connection refused" in failed[0].detail  # the first exchange finds nobody
    assert all(r.passed is None and r.detail == NOT_REACHED for r in results if r not in failed)


@pytest.mark.parametrize("args, words", [
    (["localhost"], "HOST:PORT = 'localhost'"),
    (["127.0.0.1:0"], "[1, 65535]"),
    (["127.0.0.1:port"], "not a whole number"),
    (["no-such-host.invalid:47800"], "cannot resolve"),
    (["::1:47800"], "::1 is an IPv6 address; the UDP links run over IPv4: give an IPv4 address or a host name"),
    (["[::1]:47800"], "::1 is an IPv6 address; the UDP links run over IPv4"),
    (["[]:47800"], "HOST:PORT = '[]:47800': no host given: give an IPv4 address or a host name"),
    (["127.0.0.1:47800", "--timeout", "0"], "--timeout 0"),
    (["127.0.0.1:47800", "--mode", "fast"], "--mode 'fast'"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, args, words):
    assert pneuservo(["hil", "check", *args]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


def test_the_example_server_runs_position_adaptive_to_the_end_in_lockstep():
    sc = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE)
    proc, port = start_example()
    try:
        report = play_scenario(sc, udp_io(port, timeout=0.5), install_signals=False)
    finally:
        stop_server(proc)
    assert report.exit_code == 0 and report.outcome.completed, report.message
    assert report.outcome.samples == round(sc.duration / 0.001)
    stats = report.outcome.backend_stats
    assert stats["duplicates"] == stats["out_of_order"] == stats["malformed"] == 0


def test_a_server_with_another_period_is_refused_and_fails_period_match():
    proc, port = start_example(EXAMPLE, "--period", "0.002")
    try:
        results = verdicts(check_server("127.0.0.1", port, 0.001))
        io = udp_io(port)
        io = dataclasses.replace(io, udp=dataclasses.replace(io.udp, connect_timeout=5.0))
        report = play_scenario(builtin_scenario("position_adaptive").replace(duration=0.1, metrics_start=0.0,
                                                                             calibration=Calibration.NONE),
                               io, install_signals=False)
    finally:
        stop_server(proc)
    assert results["period-match"] is False and results["handshake"] is True
    assert report.exit_code == EXIT_FAILURE and "period 0.002 s differs from the loop's 0.001 s" in report.message
