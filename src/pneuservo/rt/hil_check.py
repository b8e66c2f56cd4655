"""``pneuservo hil check HOST:PORT``: a plant server against the HIL protocol (docs/protocol.md), rule by rule.

:func:`check_server` plays a client that follows docs/protocol.md and provokes every case a
server must handle: malformed datagrams before and during a session, the handshake (nonce
echo, mode, period, a repeated RESET), measurement 0 unprompted, the answer to a command, a
retransmission and stale or future commands (lockstep), the SAFE flag, the watchdog after
silence, BYE followed by a new session, and a RESET the server must refuse. Each rule is a
:class:`RuleResult` (passed, failed, or not applicable to the server's mode) with what was
seen; the rules and their order are the table of docs/protocol.md, "Checking a server".
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from dataclasses import dataclass
from typing import Any

from ..params import ParameterError, check_count, check_number
from . import protocol as pr
from .io import StatusFlag

__all__ = ["RULES", "NOT_REACHED", "RuleResult", "check_server", "parse_address"]

#: rule name → what it checks (docs/protocol.md, "Checking a server")
RULES: dict[str, str] = {
    "malformed-before-session": "malformed datagrams before any RESET get no answer",
    "handshake": "RESET is answered by an ACK with ok = true and well-typed session, mode, period",
    "nonce-echo": "the ACK's header carries the RESET's nonce",
    "mode": "the ACK's mode is lockstep or free (the one asked for)",
    "period-match": "the ACK's period equals the rig's control period within 1e-12 s",
    "repeated-reset": "the same RESET again gets the same ACK; the session is kept",
    "measurement-0": "measurement 0 arrives unprompted after the ACK",
    "command-answer": "a command is answered by the next sample, its t_send_ns echoed",
    "retransmission": "lockstep: a repeated command gets the same measurement, flagged retransmitted",
    "stale-and-future": "lockstep: commands behind or ahead of the plant do not advance it",
    "malformed-in-session": "malformed datagrams in a session get no answer; the session goes on",
    "safe-flag": "a command with SAFE latches both valves at 5 V",
    "watchdog": "after silence the server flags its watchdog (5 V held)",
    "bye": "after BYE a new RESET opens a new session with its measurement 0",
    "refusal": "a RESET without a scenario is refused: ACK ok = false with an error text",
}

#: the detail of a rule the check did not get to (an earlier one failed so that it could not go on)
NOT_REACHED = "not reached"

_RETRANSMITTED, _WATCHDOG = StatusFlag.RETRANSMITTED, StatusFlag.PLANT_WATCHDOG
#: silence the watchdog rule may need at most, s (a server ends a silent session after a few seconds)
_MAX_WATCHDOG_WAIT = 4.0


@dataclass
class RuleResult:
    """One rule's outcome: ``passed`` True, False, or None (not applicable / not reached)."""

    rule: str
    passed: bool | None
    detail: str


@dataclass
class _Meas:
    seq: int
    flags: int
    t_echo: int
    values: tuple[float, ...]  # x, p1, p2, the 8 truth fields, the 4 previous inputs
    raw: bytes

    @property
    def previous_u(self) -> tuple[float, float]:
        return self.values[11], self.values[12]


class _ServerGone(Exception):
    """The server's port refused a datagram."""


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` → ``(host, port)``; a :class:`ParameterError` naming the argument otherwise."""
    host, sep, port = str(text).strip().rpartition(":")
    if not sep or not host:
        raise ParameterError(f"HOST:PORT = {text!r}: expected a host and a UDP port, e.g. 127.0.0.1:47800")
    try:
        number = int(port)
    except ValueError:
        raise ParameterError(f"HOST:PORT = {text!r}: the port {port!r} is not a whole number") from None
    if not 1 <= number <= 65535:
        raise ParameterError(f"HOST:PORT = {text!r}: the port must be in [1, 65535]")
    try:
        return pr.ipv4_address(host), number
    except OSError as exc:
        raise ParameterError(f"HOST:PORT = {text!r}: {exc}") from None


class _Link:
    """The checker's socket: packets in arrival order, those not asked for kept for later."""

    def __init__(self, address: tuple[str, int]):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if address[0] == "127.0.0.1" else "0.0.0.0", 0))
        self.sock.connect(address)
        self.kept: list[bytes] = []

    def close(self) -> None:
        self.sock.close()

    def send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except (ConnectionRefusedError, ConnectionResetError):
            raise _ServerGone() from None

    def _recv(self, wait: float) -> bytes | None:
        if not select.select([self.sock], [], [], max(wait, 0.0))[0]:
            return None
        try:
            return self.sock.recv(pr.MAX_DATAGRAM)
        except (ConnectionRefusedError, ConnectionResetError):
            raise _ServerGone() from None

    def next(self, kind: int, wait: float) -> bytes | None:
        """The first packet of type ``kind`` (kept or arriving within ``wait`` s); others are kept."""
        for i, data in enumerate(self.kept):
            if pr.packet_type(data, len(data)) == kind:
                return self.kept.pop(i)
        end = time.monotonic() + wait
        while True:
            data = self._recv(end - time.monotonic())
            if data is None:
                return None
            if pr.packet_type(data, len(data)) == kind:
                return data
            self.kept.append(data)

    def quiet(self, wait: float) -> list[bytes]:
        """Every packet arriving within ``wait`` s (kept ones included), none kept."""
        got, self.kept = list(self.kept), []
        end = time.monotonic() + wait
        while (data := self._recv(end - time.monotonic())) is not None:
            got.append(data)
        return got

    def meas(self, wait: float) -> _Meas | None:
        data = self.next(pr.MEAS, wait)
        if data is None:
            return None
        f = pr.MEAS_STRUCT.unpack(data)
        return _Meas(f[3], f[4], f[5], tuple(f[7:]), data)

    def command(self, seq: int, u1: float, u2: float, flags: int = 0) -> tuple[bytes, int]:
        t_send = time.monotonic_ns()
        data = pr.CMD_STRUCT.pack(pr.MAGIC, pr.VERSION, pr.CMD, seq & 0xFFFFFFFF, flags, t_send, u1, u2)
        self.send(data)
        return data, t_send


def _malformed() -> list[bytes]:
    """Datagrams every receiver must drop: short, wrong magic, wrong version, a CMD of the wrong size, an unknown type."""
    good = pr.CMD_STRUCT.pack(pr.MAGIC, pr.VERSION, pr.CMD, 0, 0, 1, 5.0, 5.0)
    return [b"PNSV", b"XXXX" + good[4:], good[:4] + (pr.VERSION + 1).to_bytes(2, "little") + good[6:], good[:-1],
            good[:6] + (9).to_bytes(2, "little") + good[8:]]


def _reset(nonce: int, scenario: dict[str, Any] | None) -> bytes:
    body: dict[str, Any] = {"nonce": nonce, "learning": False, "rig_scenario": None, "faults": []}
    if scenario is not None:
        body["scenario"] = scenario
    return pr.pack_control(pr.RESET, nonce, body)


def _nonce() -> int:
    return int.from_bytes(os.urandom(4), "little") or 1


def _ack_body(data: bytes) -> tuple[int, dict[str, Any] | None, str]:
    """``(nonce, body, problem)`` of an ACK datagram (body None: not a JSON object)."""
    try:
        _, nonce, body = pr.unpack_control(data, len(data))
    except ValueError as exc:
        return pr.CONTROL_HEADER.unpack_from(data)[3], None, f"its body is not a JSON object ({exc})"
    return nonce, body, ""


def _ack_problem(body: dict[str, Any]) -> str:
    if body.get("ok") is not True:
        return f"ok = {body.get('ok')!r}" + (f", error: {body.get('error')}" if body.get("error") else "")
    session, mode, period = body.get("session"), body.get("mode"), body.get("period")
    try:
        check_count("session", session, 0, 0xFFFFFFFF)  # BYE sends it back in its u32 header field
        if not isinstance(mode, str):
            return f"mode = {mode!r} is not a text"
        check_number("period", period, 0.0, math.inf, "s", lo_open=True)
    except ParameterError as exc:
        return str(exc)
    return ""


class _Checker:
    def __init__(self, link: _Link, period: float, mode: str | None, timeout: float, connect_timeout: float,
                 scenario: dict[str, Any]):
        self.link, self.period, self.want_mode = link, period, mode
        self.timeout, self.connect_timeout, self.scenario = timeout, connect_timeout, scenario
        self.results: dict[str, RuleResult] = {}
        self.mode = "lockstep"
        self.session = 0
        self.watchdog_periods = 0

    def record(self, rule: str, passed: bool | None, detail: str) -> bool:
        if rule not in self.results:
            self.results[rule] = RuleResult(rule, passed, detail)
        return bool(passed)

    # ------------------------------------------------------------------ the session's opening
    def malformed_before(self) -> None:
        for data in _malformed():
            self.link.send(data)
        got = self.link.quiet(0.2)
        self.record("malformed-before-session", not got,
                    "no answer to 5 malformed datagrams" if not got else f"answered with {len(got)} packet(s)")

    def open(self, nonce: int) -> bool:
        """RESET (again every second) until an ACK; the handshake rules. True if a session is open."""
        reset = _reset(nonce, self.scenario)
        deadline = time.monotonic() + self.connect_timeout
        data = None
        while data is None and time.monotonic() < deadline:
            self.link.send(reset)
            data = self.link.next(pr.ACK, min(1.0, deadline - time.monotonic()))
        if data is None:
            self.record("handshake", False, f"no ACK within {self.connect_timeout:g} s")
            return False
        echoed, body, problem = _ack_body(data)
        problem = problem or _ack_problem(body)
        self.record("handshake", not problem, problem or f"session {body['session']}, {body['mode']}, "
                    f"period {body['period']:g} s")
        self.record("nonce-echo", echoed == nonce, f"nonce {echoed:#010x}" + ("" if echoed == nonce else
                                                                               f", the RESET's {nonce:#010x}"))
        if problem:
            return False
        mode, period = body["mode"], float(body["period"])
        mode_ok = mode in ("lockstep", "free") and (self.want_mode is None or mode == self.want_mode)
        self.record("mode", mode_ok, f"{mode!r}" + ("" if mode_ok or self.want_mode is None else
                                                    f", --mode {self.want_mode!r} asked for"))
        self.record("period-match", abs(period - self.period) <= 1e-12,
                    f"{period!r} s, the rig's {self.period!r} s")
        self.mode = mode if mode in ("lockstep", "free") else "lockstep"
        self.session = body["session"]
        wd = body.get("watchdog_periods")
        self.watchdog_periods = wd if isinstance(wd, int) and wd > 0 else (200 if self.mode == "lockstep" else 5)
        self.link.send(reset)  # the same RESET again: the same ACK, the session kept
        again = self.link.next(pr.ACK, max(self.timeout, 1.0))
        if again is None:
            self.record("repeated-reset", False, "no ACK to the repeated RESET")
        else:
            _, body2, _ = _ack_body(again)
            same = body2 is not None and body2.get("ok") is True and body2.get("session") == self.session
            self.record("repeated-reset", same, "the same session" if same else f"answered {body2!r}")
        return True

    def first_measurement(self) -> _Meas | None:
        m = self.link.meas(self.timeout + 3 * self.period)
        if m is None:
            self.record("measurement-0", False, f"no measurement within {self.timeout + 3 * self.period:g} s of "
                        "the ACK")
        else:
            self.record("measurement-0", m.seq == 0, f"seq {m.seq}" if m.seq else "seq 0, 152 bytes")
        return m

    # ------------------------------------------------------------------ lockstep
    def exchange(self, seq: int, u1: float = 5.5, u2: float = 4.5, flags: int = 0) -> tuple[_Meas | None, int]:
        _, t_send = self.link.command(seq, u1, u2, flags)
        return self.link.meas(self.timeout), t_send

    def lockstep(self) -> None:
        link = self.link
        first, t_send = self.exchange(0)
        ok = first is not None and first.seq == 1 and not first.flags & _RETRANSMITTED and first.t_echo == t_send
        self.record("command-answer", ok, "no answer" if first is None else
                    f"seq {first.seq}, flags {first.flags}, t_echo_ns {'echoed' if first.t_echo == t_send else first.t_echo}")
        # the same command again (the bytes the client sent): the same measurement, flagged
        data = pr.CMD_STRUCT.pack(pr.MAGIC, pr.VERSION, pr.CMD, 0, 0, t_send, 5.5, 4.5)
        link.send(data)
        again = link.meas(self.timeout)
        if again is None or first is None:
            self.record("retransmission", False, "no answer to the repeated command")
        else:
            same = again.raw[:12] == first.raw[:12] and again.raw[16:] == first.raw[16:]
            ok = again.seq == 1 and bool(again.flags & _RETRANSMITTED) and same
            self.record("retransmission", ok, f"seq {again.seq}, flags {again.flags}" +
                        ("" if same else ", the measurement differs from the first answer"))
        nxt, _ = self.exchange(1)
        if nxt is None or nxt.seq != 2 or nxt.flags & _RETRANSMITTED:
            self.record("retransmission", False, "the next command (seq 1) was not answered by sample 2: "
                        + ("no answer" if nxt is None else f"seq {nxt.seq}, flags {nxt.flags}"))
        # behind: answered as a retransmission; ahead: not answered; then the plant is where it was
        behind, _ = self.exchange(0)
        _, _ = link.command(10, 5.5, 4.5)
        ahead = [d for d in link.quiet(0.1) if pr.packet_type(d, len(d)) == pr.MEAS]
        after, _ = self.exchange(2)
        problems = []
        if behind is None or behind.seq != 2 or not behind.flags & _RETRANSMITTED:
            problems.append("a command behind: " + ("no answer" if behind is None else
                                                    f"seq {behind.seq}, flags {behind.flags}"))
        if ahead:
            problems.append(f"a command ahead answered ({len(ahead)} packet(s))")
        if after is None or after.seq != 3:
            problems.append("then seq 2: " + ("no answer" if after is None else f"seq {after.seq}"))
        self.record("stale-and-future", not problems, "; ".join(problems) or "behind: retransmitted sample 2; "
                    "ahead: no answer; then sample 3")
        for d in _malformed():
            link.send(d)
        got = link.quiet(0.1)
        m, _ = self.exchange(3)
        ok = not got and m is not None and m.seq == 4
        self.record("malformed-in-session", ok, f"answered with {len(got)} packet(s)" if got else
                    "no answer; the session goes on (sample 4)" if ok else
                    "the next command was not answered by sample 4")
        safe1, _ = self.exchange(4, 6.0, 4.0, pr.CMD_SAFE)
        safe2, _ = self.exchange(5, 6.0, 4.0)
        self._safe_rule([m for m in (safe1, safe2)], 2)
        wait = self.watchdog_periods * self.period * 1.5 + 0.05
        if wait > _MAX_WATCHDOG_WAIT:
            self.record("watchdog", None, f"not checked: {self.watchdog_periods} periods are more than "
                        f"{_MAX_WATCHDOG_WAIT:g} s of silence")
            return
        time.sleep(wait)
        link.quiet(0.0)
        m, _ = self.exchange(6)
        self.record("watchdog", m is not None and bool(m.flags & _WATCHDOG),
                    f"after {wait:.3f} s of silence: " + ("no answer" if m is None else
                                                          f"sample {m.seq}, flags {m.flags}"))

    def _safe_rule(self, answers: list[_Meas | None], expected: int) -> None:
        got = [m for m in answers if m is not None]
        if len(got) < expected:
            self.record("safe-flag", False, f"{len(got)} of {expected} commands answered")
            return
        worst = max(abs(u - 5.0) for m in got for u in m.previous_u)
        self.record("safe-flag", worst <= 0.05, f"applied {got[-1].previous_u[0]:.4g} V, {got[-1].previous_u[1]:.4g} "
                    f"V after 6 V / 4 V commands (the first with SAFE)")

    # ------------------------------------------------------------------ free-running
    def free(self, first: _Meas | None) -> None:
        link = self.link
        sent: set[int] = set()
        seqs: list[int] = []
        echoes_ok = True
        m = first
        for _ in range(50):
            if m is not None:
                seqs.append(m.seq)
                echoes_ok &= m.t_echo == 0 or m.t_echo in sent
                sent.add(link.command(m.seq, 5.5, 4.5)[1])
            m = link.meas(self.timeout + 3 * self.period)
            if m is None:
                break
        increasing = all(b > a for a, b in zip(seqs, seqs[1:]))
        ok = len(seqs) >= 40 and increasing and echoes_ok
        self.record("command-answer", ok, f"{len(seqs)} samples, seq {seqs[0] if seqs else '-'}..{seqs[-1] if seqs else '-'}"
                    + ("" if increasing else ", not increasing") + ("" if echoes_ok else ", t_echo_ns not ours"))
        self.record("retransmission", None, "lockstep only")
        self.record("stale-and-future", None, "lockstep only")
        for d in _malformed():
            link.send(d)
        later = [m] if m is not None else []
        for _ in range(20):
            if later and later[-1] is not None:
                link.command(later[-1].seq, 5.5, 4.5)
            later.append(link.meas(self.timeout + 3 * self.period))
            if later[-1] is None:
                break
        got = [x for x in later if x is not None]
        self.record("malformed-in-session", len(got) >= 20, f"{len(got)} samples after them")
        last = got[-1] if got else None
        safe_seq = last.seq if last else 0
        answers = []
        flags = pr.CMD_SAFE
        for _ in range(30):
            if last is not None:
                link.command(last.seq, 6.0, 4.0, flags)
                flags = 0
            last = link.meas(self.timeout + 3 * self.period)
            if last is None:
                break
            if last.seq >= safe_seq + 3:  # applied from the tick after the command arrives
                answers.append(last)
        self._safe_rule(answers, 20)
        wait = self.watchdog_periods * self.period * 1.5 + 0.5
        end = time.monotonic() + min(wait, _MAX_WATCHDOG_WAIT)
        seen = None
        while time.monotonic() < end:
            m = link.meas(max(0.0, end - time.monotonic()))
            if m is not None and m.flags & _WATCHDOG:
                seen = m
                break
        self.record("watchdog", seen is not None, f"flagged at sample {seen.seq}" if seen else
                    f"no flagged measurement within {min(wait, _MAX_WATCHDOG_WAIT):.3f} s of silence")

    # ------------------------------------------------------------------ the end
    def bye_and_again(self) -> None:
        link = self.link
        link.send(pr.pack_control(pr.BYE, self.session, {}))
        link.quiet(0.1)  # what the ended session still had in flight
        nonce = _nonce()
        link.send(_reset(nonce, self.scenario))
        data = link.next(pr.ACK, max(self.connect_timeout, 1.0))
        if data is None:
            self.record("bye", False, "no ACK to a RESET after BYE")
            return
        echoed, body, problem = _ack_body(data)
        problem = problem or _ack_problem(body) or ("" if echoed == nonce else "the nonce not echoed")
        if problem:
            self.record("bye", False, f"the new session's ACK: {problem}")
            return
        m = link.meas(self.timeout + 3 * self.period)
        self.record("bye", m is not None and m.seq == 0, f"new session {body['session']}, " +
                    ("no measurement 0" if m is None else f"first sample {m.seq}"))
        link.send(pr.pack_control(pr.BYE, body["session"], {}))
        link.quiet(0.1)

    def refusal(self) -> None:
        link = self.link
        nonce = _nonce()
        link.send(_reset(nonce, None))
        data = link.next(pr.ACK, max(self.timeout, 2.0))
        if data is None:
            self.record("refusal", False, "no ACK to a RESET without a scenario")
            return
        echoed, body, problem = _ack_body(data)
        if problem or body.get("ok") is not False:
            self.record("refusal", False, problem or f"ok = {body.get('ok')!r}: accepted a RESET without a scenario")
            if body and body.get("ok") is True:
                link.send(pr.pack_control(pr.BYE, body.get("session", 0), {}))
            return
        error = body.get("error")
        stray = [d for d in link.quiet(0.2) if pr.packet_type(d, len(d)) == pr.MEAS]
        problems = [p for p, bad in (("no error text", not (isinstance(error, str) and error.strip())),
                                     ("the nonce not echoed", echoed != nonce),
                                     (f"{len(stray)} measurement(s) followed", bool(stray))) if bad]
        self.record("refusal", not problems, "; ".join(problems) or f"error: {error}")


def check_server(host: str, port: int, period: float, mode: str | None = None, timeout: float = 0.5,
                 connect_timeout: float = 30.0) -> list[RuleResult]:
    """Drive the plant server at ``host:port`` through docs/protocol.md; one :class:`RuleResult` per rule.

    Parameters
    ----------
    host, port : str, int
        The server (an IPv4 address, resolved).
    period : float
        The control period the server must report, s (the rig's ``control_period``).
    mode : str, optional
        ``"lockstep"`` or ``"free"``: the mode it must run in (default: the mode its ACK names).
    timeout : float
        How long to wait for each answer, s.
    connect_timeout : float
        How long to wait for the first ACK (a server may build its plant first), s.
    """
    from ..sim.scenario import Calibration, builtin_scenario, scenario_to_dict

    scenario = scenario_to_dict(builtin_scenario("position_adaptive").replace(
        duration=20.0, metrics_start=10.0, calibration=Calibration.NONE))
    link = _Link((host, port))
    checker = _Checker(link, period, mode, timeout, connect_timeout, scenario)
    try:
        checker.malformed_before()
        if checker.open(_nonce()):
            first = checker.first_measurement()
            if checker.mode == "free":
                checker.free(first)
            else:
                checker.lockstep()
            checker.bye_and_again()
            checker.refusal()
    except _ServerGone:
        if not checker.results:  # nothing listens there: no session to speak of
            checker.record("handshake", False, f"no server at {host}:{port} (connection refused)")
        else:  # the rule under way fails with it; the later ones are not reached
            current = next(rule for rule in RULES if rule not in checker.results)
            checker.record(current, False, f"the server at {host}:{port} is gone (connection refused)")
    finally:
        link.close()
    return [checker.results.get(rule, RuleResult(rule, None, NOT_REACHED)) for rule in RULES]

