"""``udp``: hardware in the loop, the client side of the HIL protocol (docs/protocol.md; packets: :mod:`pneuservo.rt.protocol`).

:meth:`UdpBackend.open` sends RESET with the run's scenario (the plant emulates its rig,
initial state, disturbances and noise seed) and waits for the ACK that echoes its nonce; the
server then sends the measurement of sample 0 unprompted.

* **lockstep**: :meth:`~UdpBackend.read` waits up to ``[io.udp] timeout`` for the answer to
  the last command (the next sample). No answer is a missed period: the command is sent
  again (the server answers a repeated command with the same measurement, flagged
  retransmitted), and the loop's miss rules decide when to give up. The second copy of the
  answer to a resent command (the late original, or the flagged answer to the resend),
  whenever it arrives, is the answer the client asked for: dropped without counting, one per
  resend. Any other packet older than the one expected is discarded and reported as an
  anomaly (duplicate or out of order), also when the read then times out.
* **free-running**: the server's clock paces the loop (``caps.paces``): a read waits for the
  next measurement, takes the newest if several queued, and reports index gaps; on a
  timeout the last command is sent again (the server takes it as a sign of life only).

A server that is gone (the port refuses: ICMP port unreachable) ends the run with one
message, whichever exchange learns it first; the safe state is then not confirmed. Every
command from the trip on carries the SAFE flag. Every command carries the client clock; its
echo in the measurement gives the round trip.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from typing import Any

import numpy as np

from ...constants import SAFE_COMMAND
from ...params import ParameterError, check_number
from .. import protocol as pr
from ..io import (
    BackendError,
    Capabilities,
    IOBackend,
    RunContext,
    Sample,
    SampleMissed,
    report_safe_failure,
    reported_step,
)

__all__ = ["UdpBackend"]

#: resent commands whose late second answers are still recognised as such (not counted out of order)
RESENT_KEPT = 32


class UdpBackend(IOBackend):
    """HIL client (see the module docstring)."""

    name = "udp"
    caps = Capabilities(paces=False, hw_watchdog=True, truth=True, simulated=True, applied_later=True)

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        if context is None:
            raise ValueError("the udp backend needs the run's RunContext (the scenario the plant emulates)")
        u = config.udp
        self.free = getattr(u.mode, "value", u.mode) == "free"
        if self.free:  # the plant's packets pace the loop
            self.caps = Capabilities(paces=True, hw_watchdog=True, truth=True, simulated=True, applied_later=True)
        self.server = (u.host, int(u.port))
        self.timeout = float(u.timeout)
        self._timeout_ns = int(self.timeout * 1e9)
        self.sample = Sample(with_truth=True)
        self.sock: socket.socket | None = None
        self._rx = bytearray(pr.MAX_DATAGRAM)
        self._rx_view = memoryview(self._rx)
        self._tx = bytearray(pr.CMD_STRUCT.size)
        self._last_index = -1  # index of the last measurement handed out
        self._last_cmd: bytes = b""
        self.ack: dict[str, Any] = {}
        # round trips of the last 2**16 answered commands (a fixed array: nothing grows during a run)
        self._rtt = np.zeros(1 << 16)
        self._n_rtt = 0
        self.counts = {"sent": 0, "received": 0, "timeouts": 0, "retransmissions": 0, "late_answers": 0,
                       "duplicates": 0, "out_of_order": 0, "malformed": 0, "foreign": 0, "extra_acks": 0}
        self.last_anomaly = ""
        # the commands resent after a timeout → resends of each whose second answer has not arrived (the late
        # original or the flagged answer to the resend may still come, after newer samples' answers); the last
        # RESENT_KEPT of them (bounded: nothing grows during a run)
        self._resent: dict[int, int] = {}
        self._discarded = 0  # anomalies of this read so far (kept across a read that times out)
        self._gone = ""  # why the server is known to be gone (the port refused): every later exchange says it

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        ctx = self.context
        from ...sim.scenario import scenario_to_dict

        self._nonce = int.from_bytes(os.urandom(4), "little") or 1
        body = {"nonce": self._nonce, "scenario": scenario_to_dict(ctx.setup.scenario), "learning": bool(ctx.learning),
                "rig_scenario": scenario_to_dict(ctx.rig_scenario) if ctx.rig_scenario is not None else None,
                "faults": list(self.config.udp.faults)}
        try:
            host = pr.ipv4_address(self.server[0])
        except OSError as exc:
            raise ParameterError(f"io.udp.host = {self.server[0]!r}: {exc}") from None
        self.server = (host, self.server[1])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("0.0.0.0" if host != "127.0.0.1" else "127.0.0.1", int(self.config.udp.local_port)))
            sock.connect(self.server)  # only the server's datagrams arrive; a dead server shows as ECONNREFUSED
        except OSError as exc:
            sock.close()
            raise BackendError(f"udp: cannot open a socket to {host}:{self.server[1]} ({exc})") from None
        self.sock = sock
        try:
            self._handshake(pr.pack_control(pr.RESET, self._nonce, body), host)
        except BackendError:  # no session: nothing to send 5 V to, nothing left open
            sock.close()
            self.sock = None
            raise

    def _handshake(self, reset: bytes, host: str) -> None:
        """RESET (again every second) until the ACK that echoes the nonce; the session's checks."""
        sock = self.sock
        deadline = time.monotonic() + self.config.udp.connect_timeout
        while True:
            try:
                sock.send(reset)
            except OSError:
                pass
            # a RESET is answered once the plant is built (a fraction of a second); resending is for a lost packet
            ack = self._await_ack(min(1.0, max(0.0, deadline - time.monotonic())))
            if ack is not None:
                break
            if time.monotonic() >= deadline:
                dropped = f"; {self.last_anomaly}" if self.last_anomaly else ""
                raise BackendError(f"udp: no HIL plant server answered at {host}:{self.server[1]} within "
                                   f"{self.config.udp.connect_timeout:g} s (start one with `pneuservo hil serve`)"
                                   f"{dropped}")
        if not ack.get("ok"):
            raise BackendError(f"udp: the HIL plant server refused the session: {ack.get('error', '?')}")
        server_mode = ack.get("mode")
        if server_mode != ("free" if self.free else "lockstep"):
            raise BackendError(f"udp: [io.udp] mode = {'free' if self.free else 'lockstep'!r} but the server runs "
                               f"{server_mode!r} (start it with --mode to match)")
        self.ack = ack

    def _await_ack(self, wait: float) -> dict[str, Any] | None:
        end = time.monotonic() + wait
        while True:
            r, _, _ = select.select([self.sock], [], [], max(0.0, end - time.monotonic()))
            if not r:
                return None
            try:
                size = self.sock.recv_into(self._rx)
            except (ConnectionRefusedError, ConnectionResetError):
                raise BackendError(f"udp: no HIL plant server at {self.server[0]}:{self.server[1]} (connection "
                                   "refused: nothing listens there; start one with `pneuservo hil serve`)") from None
            if pr.packet_type(self._rx_view, size) == pr.ACK:
                try:  # a malformed ACK is dropped, like any malformed packet (docs/realtime.md)
                    _, nonce, body = pr.unpack_control(self._rx_view, size)
                    problem = _ack_problem(body) if nonce == self._nonce else None
                except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
                    nonce, problem = self._nonce, f"not a JSON object ({exc})"
                if nonce != self._nonce:
                    continue
                if problem is None:
                    return body
                self.last_anomaly = f"malformed ACK dropped: {problem}"

    def start(self, period: float) -> None:
        server_period = float(self.ack.get("period", period))
        if abs(server_period - period) > 1e-12:
            raise BackendError(f"udp: the plant server's period {server_period} s differs from the loop's {period} s")
        self.period = period
        self.sock.setblocking(False)

    # ------------------------------------------------------------------ per period
    def _server_gone(self) -> BackendError:
        """The server's port refused a datagram (ICMP port unreachable): the one error of a dead server."""
        self._gone = (f"udp: the HIL plant server at {self.server[0]}:{self.server[1]} is gone (connection refused: "
                      "its process ended)")
        return BackendError(self._gone)

    def read(self, k: int) -> Sample:
        if self._gone:
            raise BackendError(self._gone)
        sock = self.sock
        rx, view = self._rx, self._rx_view
        s = self.sample
        expected = self._last_index + 1
        meas = pr.MEAS_STRUCT
        got = False
        end = 0
        while True:
            try:
                size = sock.recv_into(rx)  # the socket is non-blocking: waiting is done with select below
            except BlockingIOError:
                if got:  # free-running: the newest of what had queued is in hand
                    break
                now = time.monotonic_ns()
                if not end:
                    end = now + self._timeout_ns
                if now < end and select.select((sock,), (), (), (end - now) * 1e-9)[0]:
                    continue
                self.counts["timeouts"] += 1
                self._retransmit()  # lockstep: the retransmission; free: a sign of life (raises if gone)
                discarded, self._discarded = self._discarded, 0
                if self.free:
                    raise SampleMissed(f"no measurement within {self.timeout * 1e3:g} ms", discarded) from None
                raise SampleMissed(f"no answer to command {self._last_index} within {self.timeout * 1e3:g} ms",
                                   discarded) from None
            except (ConnectionRefusedError, ConnectionResetError):
                raise self._server_gone() from None
            except OSError as exc:
                raise BackendError(f"udp: receive failed ({exc})") from None
            kind = pr.packet_type(view, size)
            if kind != pr.MEAS:
                if kind == pr.ACK:  # the answer to a RESET sent twice: not a fault of the link
                    self.counts["extra_acks"] += 1
                    continue
                self._anomaly("malformed", f"malformed packet of {size} bytes")
                continue
            (_, _, _, seq, flags, t_echo, _t_plant, x, p1, p2, t0, t1, t2, t3, t4, t5, _f, _ps,
             a1, a2, a3, a4) = meas.unpack_from(rx)
            if seq < expected:
                if not self.free and self._resent.get(seq - 1, 0) > 0:
                    # a second copy of the answer to a command this client resent (the late original, or the
                    # server's flagged answer to the resend): the one the client asked for, one per resend
                    self._resent[seq - 1] -= 1
                    self.counts["late_answers"] += 1
                    continue
                dup = seq == self._last_index
                self._anomaly("duplicates" if dup else "out_of_order",
                              f"{'duplicate of' if dup else 'out-of-order'} sample {seq} (expected {expected})")
                continue
            if not self.free and seq != expected:
                self._anomaly("out_of_order", f"sample {seq} while {expected} was expected")
                continue
            got = True
            self.counts["received"] += 1
            if t_echo:
                self._rtt[self._n_rtt & 0xFFFF] = time.monotonic_ns() - t_echo
                self._n_rtt += 1
            s.index, s.status = seq, flags
            s.x, s.p1, s.p2 = x, p1, p2
            tr = s.truth
            tr[0], tr[1], tr[2], tr[3], tr[4], tr[5] = t0, t1, t2, t3, t4, t5
            tr[6] = tr[7] = math.nan  # this period's inputs: known with the next measurement
            self._prev_inputs = (a1, a2, a3, a4)
            if not self.free:
                break
        self._last_index = s.index
        s.t = s.index * self.period
        s.anomalies, self._discarded = self._discarded, 0
        return s

    @property
    def previous_inputs(self) -> tuple[float, float, float, float]:
        """``(u1, u2, f_ext, p_supply)`` the plant applied during the period before the last sample."""
        return getattr(self, "_prev_inputs", (math.nan,) * 4)

    def _anomaly(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        self._discarded += 1
        self.last_anomaly = text

    def _retransmit(self) -> None:
        """The last command again (lockstep: the retransmission the server answers, flagged retransmitted)."""
        if not self._last_cmd:
            return
        seq = pr.CMD_STRUCT.unpack_from(self._last_cmd)[3]
        self._resent[seq] = self._resent.get(seq, 0) + 1
        if len(self._resent) > RESENT_KEPT:
            del self._resent[next(iter(self._resent))]  # the oldest resend: its copies are long overdue
        self.counts["retransmissions"] += 1
        try:
            self.sock.send(self._last_cmd)
        except (ConnectionRefusedError, ConnectionResetError):
            raise self._server_gone() from None
        except OSError:  # a full buffer or a transient error: the next timeout tries again
            pass

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        return self._send(u1, u2, 0)

    def write_safe(self) -> tuple[float, float]:
        return self._send(SAFE_COMMAND, SAFE_COMMAND, pr.CMD_SAFE)

    def _send(self, u1: float, u2: float, flags: int) -> tuple[float, float]:
        if self._gone:
            raise BackendError(self._gone)
        pr.CMD_STRUCT.pack_into(self._tx, 0, pr.MAGIC, pr.VERSION, pr.CMD, max(self._last_index, 0) & 0xFFFFFFFF,
                                flags, time.monotonic_ns(), u1, u2)
        pkt = bytes(self._tx)
        self._last_cmd = pkt
        try:
            self.sock.send(pkt)
        except (ConnectionRefusedError, ConnectionResetError):
            raise self._server_gone() from None
        except OSError as exc:
            raise BackendError(f"udp: send failed ({exc})") from None
        self.counts["sent"] += 1
        return math.nan, math.nan  # known with the next measurement

    def safe(self) -> None:
        if self.sock is None or not self.ack:  # no session open: no plant to command
            return
        try:
            self._send(SAFE_COMMAND, SAFE_COMMAND, pr.CMD_SAFE)
        except BackendError as exc:  # a plant server still running holds 5 V by its own watchdog
            report_safe_failure(self, "sending the 5 V command (SAFE) to the plant server", exc)

    def stop(self) -> None:
        self.safe()

    def close(self) -> None:
        if self.sock is None:
            return
        self.safe()
        if not self._gone:  # a failed BYE is said; the server's session timeout ends the session instead
            session = int(self.ack.get("session", 0))
            reported_step(self.name, "ending the session (BYE)",
                          lambda: self.sock.send(pr.pack_control(pr.BYE, session, {})))
        self.sock.close()
        self.sock = None

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counts)
        n = min(self._n_rtt, self._rtt.shape[0])
        if n:
            rtt = self._rtt[:n] * 1e-9
            # a command's send to the read of the measurement answering it (in a paced loop the answer
            # waits in the socket for the next deadline: this is not the network round trip)
            out["command_to_answer_s"] = {q: float(np.percentile(rtt, p)) for q, p in
                                          (("p50", 50), ("p99", 99), ("p99.9", 99.9))}
            out["command_to_answer_s"]["max"] = float(rtt.max())
            out["answers"] = int(n)
        out["last_anomaly"] = self.last_anomaly
        return out

    def round_trips(self) -> np.ndarray:
        """Times from a command's send to the read of its answer (at most the last 65536), s."""
        n = min(self._n_rtt, self._rtt.shape[0])
        return self._rtt[:n] * 1e-9

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "server": f"{self.server[0]}:{self.server[1]}",
                "mode": "free" if self.free else "lockstep", "timeout_s": self.timeout, "session": self.ack}


def _ack_problem(body: dict[str, Any]) -> str | None:
    """What is wrong with an ACK's body (None: nothing): the fields the client reads, of their types."""
    if not isinstance(body.get("ok"), bool):
        return f"ok = {body.get('ok')!r} is not true or false"
    if not body["ok"]:
        return None  # a refusal: only its error text is read
    if not isinstance(body.get("mode"), str):
        return f"mode = {body.get('mode')!r} is not a text"
    try:
        check_number("period", body.get("period", 1.0), 0.0, math.inf, "s", lo_open=True)
    except ParameterError as exc:
        return str(exc)
    return None
