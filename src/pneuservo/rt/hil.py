"""The hardware-in-the-loop plant server: pneuservo's simulated rig behind UDP (``pneuservo hil serve``).

A client (the ``udp`` backend) opens a session with a RESET packet naming the scenario the
plant emulates (its rig changes, initial state, disturbances and noise seed, exactly as the
scenario's plan on the server's rig builds them: :func:`pneuservo.sim.instance.instantiate` of
:func:`~pneuservo.sim.plan.prepare` or :func:`~pneuservo.sim.plan.prepare_learning`); the server
answers ACK and the first measurement, then (docs/protocol.md specifies the protocol; :mod:`pneuservo.rt.protocol` has the packets):

* **lockstep**: each command advances the plant by exactly one control period and is
  answered by the next measurement. Deterministic: a lockstep run equals the in-process
  run bit for bit. A repeated command (the client timed out) is answered by the last
  measurement again.
* **free-running**: the plant runs on the server's own clock (absolute deadlines,
  :mod:`pneuservo.rt.timing`); at each tick it applies the newest command received,
  advances one period and sends the measurement; the client is paced by these packets.

Either way the server goes to 5 V by itself after ``watchdog_periods`` periods without a
command (latched for the session, flagged in every later measurement), as a device
watchdog would. Fault-injection rules (:mod:`pneuservo.rt.faults`) make it drop, delay,
duplicate or reorder packets, go silent, corrupt sensor values or crash, for the tests. The
packet rules (``drop``, ``delay``, ``duplicate``, ``reorder``) count packets from their start
sample on, the same in both modes: ``drop@100:5`` drops five measurement packets, in lockstep
sample 100's answer and four of its retransmissions, not every retransmission of sample 100.
A JSON summary of each session (commands, retransmissions, watchdog, the last applied
voltages, the time from an injected sensor fault to the client's 5 V command) is returned
and, with ``log_dir``, written there.

With ``feed`` the server sends the plant's side to ``pneuservo view`` (:mod:`pneuservo.rt.feed`):
every ``decimation``-th sample's true state and applied voltages
(:class:`pneuservo.rt.feed.PlantFeed`), one datagram per 100 ms, non-blocking (a few µs every 100 ms). A Stop from the view latches
the session's valves at 5 V, as the watchdog does, and flags every later measurement
``PLANT_STOPPED``, which makes the client trip too.

(Somewhat over 500 lines: the lockstep and free-running loops share the session's packets,
faults, watchdog and one dispatch of the datagrams received, which read best next to them.)
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from pathlib import Path
from typing import Any

from ..constants import SAFE_COMMAND
from ..params import ParameterError, check_count
from ..plant.cylinder import atmospheric_force
from . import protocol as pr
from .faults import FaultPlan
from .io import StatusFlag
from .simplant import PlantDiverged, SimPlant
from .timing import MonotonicClock, SleepSpinPacer

__all__ = ["HilServer", "DEFAULT_PORT", "DEFAULT_WATCHDOG_PERIODS", "MAX_WATCHDOG_PERIODS"]

DEFAULT_PORT = 47800
#: silent periods before the plant goes to 5 V: free-running / lockstep (in lockstep the plant's time stands
#: still while it waits, so the wall-clock periods counted there tolerate a client pausing for a moment)
DEFAULT_WATCHDOG_PERIODS = {"free": 5, "lockstep": 200}
#: the largest watchdog, periods (100 s at 1 kHz: beyond it a silent client is never noticed)
MAX_WATCHDOG_PERIODS = 100_000
_PLANT_STOPPED = StatusFlag.PLANT_STOPPED
#: :meth:`HilServer._dispatch`'s answer to a datagram that ends the session (BYE, another RESET)
_SESSION_ENDS = object()
class _Session:
    """One client session's plant, faults and counters."""

    def __init__(self, server: "HilServer", peer, session_id: int, nonce: int, setup, faults: FaultPlan,
                 scenario_name: str):
        self.server = server
        self.peer = peer
        self.id = session_id
        self.nonce = nonce
        self.ack = b""
        self.plant = SimPlant(setup)
        self.faults = faults
        self.buf = bytearray(pr.MEAS_STRUCT.size)
        self.last_packet = b""
        self.previous_packet = b""
        self.held_packet = b""
        self.delayed: list[tuple[int, bytes]] = []
        self.t_echo = 0
        self.watchdog_index = -1
        self.safe_latched = False  # the client asked for 5 V: held for the rest of the session
        self.first_safe_index = -1
        self.fault_sent_ns = 0
        self.fault_to_safe_ns = -1
        self.end_reason = ""
        self.counts = {"commands": 0, "retransmitted": 0, "ignored": 0, "late_commands": 0, "sent": 0,
                       "repeated_resets": 0}
        self.scenario_name = scenario_name
        self.diverged = False
        self.view_stop = False  # a Stop from pneuservo view: valves latched at 5 V, measurements flagged
        self.feed = None  # PlantFeed: the plant side of this RESET's run, sent to pneuservo view
        self.packets_hit = [0] * len(faults.rules)  # packets each packet rule has acted on

    def packet_rule(self, kind: str, j: int):
        """The first rule of packet kind ``kind`` (drop, delay, duplicate, reorder) acting on the packet of sample
        ``j`` now: started at or before ``j`` and not yet through its ``count`` packets (0: no end)."""
        for i, rule in enumerate(self.faults.rules):
            if rule.kind == kind and j >= rule.start and (rule.count == 0 or self.packets_hit[i] < rule.count):
                self.packets_hit[i] += 1
                self.faults.applied[kind] = self.faults.applied.get(kind, 0) + 1
                return rule
        return None

    # ------------------------------------------------------------------ measurement packets
    def measurement(self, flags: int) -> bytes:
        """The MEAS packet of the plant's current sample (faults on sensor values applied)."""
        plant, j = self.plant, self.plant.k
        meas, tr, last = plant.meas, plant.truth, plant.last_inputs
        x, p1, p2 = meas[1], meas[2], meas[3]
        if self.faults:
            if self.faults.active("nan", j):
                x = math.nan
                self._fault_started()
            rule = self.faults.active("out_of_range", j)
            if rule:
                p1 = rule.value
                self._fault_started()
        if self.watchdog_index >= 0:
            flags |= StatusFlag.PLANT_WATCHDOG
        if plant.past_end:
            flags |= StatusFlag.PLANT_END
        if self.diverged:
            flags |= StatusFlag.PLANT_FAULT
        if self.view_stop:
            flags |= _PLANT_STOPPED
        pr.MEAS_STRUCT.pack_into(self.buf, 0, pr.MAGIC, pr.VERSION, pr.MEAS, j & 0xFFFFFFFF, flags, self.t_echo,
                                 time.monotonic_ns(), x, p1, p2, *tr, *last)
        return bytes(self.buf)

    def _fault_started(self) -> None:
        if not self.fault_sent_ns:
            self.fault_sent_ns = time.monotonic_ns()

    def send(self, packet: bytes, j: int, free: bool) -> None:
        """Send the measurement of sample ``j`` through the fault rules."""
        f = self.faults
        if f:
            if f.active("crash", j, reached=True):
                os._exit(3)  # a crash: no clean-up, no goodbye (what the test of a killed plant needs)
            if f.active("silent", j) or self.packet_rule("drop", j):
                return
            rule = self.packet_rule("delay", j)
            if rule:
                self.delayed.append((time.monotonic_ns() + int(rule.value * 1e9), packet))
                return
            if self.packet_rule("reorder", j):
                if free:  # j is held back and goes out after j + 1
                    if not self.held_packet:
                        self.held_packet = packet
                        return
                else:  # one packet in flight: an older one arrives after the newest
                    self._out(packet)
                    if self.previous_packet:
                        self._out(self.previous_packet)
                    return
            if self.packet_rule("duplicate", j):
                self._out(packet)
        self._out(packet)
        if self.held_packet:
            self._out(self.held_packet)
            self.held_packet = b""

    def _out(self, packet: bytes) -> None:
        try:
            self.server.sock.sendto(packet, self.peer)
            self.counts["sent"] += 1
        except OSError:  # the client is gone: its watchdog and ours handle it
            pass

    def flush_delayed(self) -> int | None:
        """Send the delayed packets that are due; returns the next due time (ns) or None."""
        if not self.delayed:
            return None
        now = time.monotonic_ns()
        keep = []
        for due, pkt in self.delayed:
            if due <= now:
                self._out(pkt)
            else:
                keep.append((due, pkt))
        self.delayed = keep
        return min((d for d, _ in keep), default=None)

    def advance(self, u1: float, u2: float) -> None:
        """One period with the command (5 V once the watchdog fired); the plant then samples."""
        if self.watchdog_index >= 0 or self.safe_latched:
            u1 = u2 = SAFE_COMMAND
        try:
            self.plant.apply(u1, u2)
        except PlantDiverged:
            self.diverged = True
        self.plant.sample()
        if self.feed is not None:
            plant = self.plant
            status = (StatusFlag.PLANT_WATCHDOG if self.watchdog_index >= 0 else 0) | (_PLANT_STOPPED if self.view_stop else 0)
            if self.feed.tick(plant.k, plant.truth, plant.last_inputs, self.safe_latched or self.watchdog_index >= 0,
                              status) and not self.view_stop:
                self.view_stop = True
                self.safe_latched = True  # the valves at 5 V for the rest of the session, as the watchdog holds them

    def command_seen(self, flags: int, u1: float, u2: float, t_send: int, seq: int) -> None:
        self.counts["commands"] += 1
        self.t_echo = t_send
        if flags & pr.CMD_SAFE:
            self.safe_latched = True
        if flags & pr.CMD_SAFE or (u1 == SAFE_COMMAND and u2 == SAFE_COMMAND):
            if self.first_safe_index < 0:
                self.first_safe_index = seq
            if self.fault_sent_ns and self.fault_to_safe_ns < 0:  # the first 5 V command after a sensor fault
                self.fault_to_safe_ns = time.monotonic_ns() - self.fault_sent_ns

    def summary(self) -> dict[str, Any]:
        p = self.plant
        return {"session": self.id, "mode": self.server.mode, "scenario": self.scenario_name, "samples": p.k,
                "period": p.period, "watchdog_periods": self.server.watchdog_periods,
                "watchdog_index": self.watchdog_index, "first_safe_command_index": self.first_safe_index,
                "last_applied": [float(p.last_inputs[0]), float(p.last_inputs[1])],
                "valves_held_at_5V": self.safe_latched or self.watchdog_index >= 0,
                "fault_to_safe_s": self.fault_to_safe_ns * 1e-9 if self.fault_to_safe_ns >= 0 else None,
                "faults": self.faults.texts(), "faults_applied": dict(self.faults.applied), "diverged": self.diverged,
                "stopped_from_view": self.view_stop, "end": self.end_reason, **self.counts}


class HilServer:
    """The plant server (see the module docstring).

    Parameters
    ----------
    rig_base : RigParams, optional
        The rig the plant starts from (default: the paper's rig); each session's scenario
        applies its rig changes on top.
    host : str
        Address to listen on.
    port : int
        UDP port (0: any free port; :attr:`port` tells which).
    mode : str
        ``"lockstep"`` or ``"free"``.
    watchdog_periods : int, optional
        Silent periods before the plant goes to 5 V (default :data:`DEFAULT_WATCHDOG_PERIODS`).
    faults : iterable of str
        Fault rules for every session (:func:`pneuservo.rt.faults.parse_fault`).
    allow_remote_faults : bool
        Accept fault rules from the client's RESET (test hooks; never on a shared network).
    session_timeout : float
        A session ends after this long without any command, s.
    log_dir : path, optional
        Write each session's JSON summary there (never over an existing file).
    timing : TimingConfig, optional
        Free-running mode: spin time, late limit and the real-time settings of the server.
    feed : (host, port, rate), optional
        Send each session's plant side to ``pneuservo view`` there at ``rate`` rows/s.
    """

    def __init__(self, rig_base=None, host: str = "127.0.0.1", port: int = DEFAULT_PORT, mode: str = "lockstep",
                 watchdog_periods: int | None = None, faults=(), allow_remote_faults: bool = False,
                 session_timeout: float = 5.0, log_dir: str | os.PathLike | None = None, timing=None,
                 feed: tuple[str, int, float] | None = None):
        mode = getattr(mode, "value", mode)
        if mode not in ("lockstep", "free"):
            raise ParameterError(f"hil serve --mode {mode!r}: allowed values are 'lockstep', 'free'")
        if watchdog_periods is not None:
            watchdog_periods = check_count("hil serve --watchdog", watchdog_periods, 1, MAX_WATCHDOG_PERIODS, "periods")
        if not isinstance(host, str) or not host.strip():
            raise ParameterError(f"hil serve --host {host!r}: expected an address to listen on (127.0.0.1: this "
                                 "machine only; 0.0.0.0: every interface)")
        self.rig_base = rig_base
        self.mode = mode
        self.watchdog_periods = watchdog_periods or DEFAULT_WATCHDOG_PERIODS[mode]
        self.faults = FaultPlan.from_texts(faults)
        self.allow_remote_faults = allow_remote_faults
        self.session_timeout = session_timeout
        self.log_dir = Path(log_dir) if log_dir else None
        self.timing = timing
        self.feed = feed
        self.sessions: list[dict[str, Any]] = []
        self.stop_requested = False
        self._session_count = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ParameterError(f"hil serve: cannot listen on {host}:{port} ({exc.strerror})") from None
        self.host, self.port = self.sock.getsockname()[:2]
        self._rx = bytearray(pr.MAX_DATAGRAM)
        self._rx_view = memoryview(self._rx)
        self._pending = None  # a RESET that ended the run before: the start of the next one

    def close(self) -> None:
        self.sock.close()

    def warm_up(self) -> None:
        """Build one plant now: its kernels load (or compile, after an edit of pneuservo's sources) before the
        first client waits for its session."""
        from ..sim.instance import instantiate
        from ..sim.plan import prepare
        from ..sim.scenario import Calibration, builtin_scenario

        sc = builtin_scenario("position_adaptive").replace(duration=0.01, metrics_start=0.0,
                                                           calibration=Calibration.NONE)
        SimPlant(instantiate(prepare(sc, rig=self.rig_base, rig_defaults=False)))

    # ------------------------------------------------------------------ serving
    def serve(self, max_sessions: int | None = None) -> list[dict[str, Any]]:
        """Serve sessions until :attr:`stop_requested` (or ``max_sessions`` sessions); returns their summaries."""
        while not self.stop_requested and (max_sessions is None or len(self.sessions) < max_sessions):
            got, self._pending = self._pending or self._receive(0.2), None
            if got is None:
                continue
            kind, size, peer = got
            if kind == pr.RESET:
                self._session(self._rx_view, size, peer)
        return self.sessions

    def _receive(self, timeout: float):
        """One datagram within ``timeout`` s: ``(kind, size, peer)`` (kind 0: malformed) or None."""
        r, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        if not r:
            return None
        try:
            size, peer = self.sock.recvfrom_into(self._rx)
        except (ConnectionError, OSError):
            return None
        return pr.packet_type(self._rx_view, size), size, peer

    def _session(self, data, size: int, peer) -> None:
        nonce = 0
        try:
            _, nonce, body = pr.unpack_control(data, size)
            setup, faults, name = self._build(body)
        except (ParameterError, ValueError, KeyError, TypeError) as exc:
            error = f"the RESET's body has no {exc}" if isinstance(exc, KeyError) else str(exc)
            self.sock.sendto(pr.pack_control(pr.ACK, nonce, {"ok": False, "error": error}), peer)
            return
        self._session_count += 1
        s = _Session(self, peer, self._session_count, nonce, setup, faults, name)
        s.ack = pr.pack_control(pr.ACK, nonce, {
            "ok": True, "session": s.id, "mode": self.mode, "period": s.plant.period, "samples": s.plant.n,
            "watchdog_periods": self.watchdog_periods})
        self.sock.sendto(s.ack, peer)
        s.plant.sample()
        if self.feed is not None:
            s.feed = self._plant_feed(s, setup)
        try:
            (self._lockstep if self.mode == "lockstep" else self._free)(s)
        finally:
            if s.feed is not None:
                s.feed.end({"rows": s.plant.k, "lost": 0, "ending": s.end_reason or "ended"})
            summary = s.summary()
            self.sessions.append(summary)
            self._write_summary(summary)

    def _plant_feed(self, s: _Session, setup):
        """The session's feed to pneuservo view (None without a socket for it: the session runs without)."""
        from .feed import PlantFeed

        host, port, rate = self.feed
        c = setup.rig.cylinder
        hello = {"source": "hil serve", "title": f"HIL plant: {s.scenario_name} (session {s.id}, {self.mode})",
                 "scenario": s.scenario_name, "mode": setup.scenario.mode.value, "controller": "",
                 "backend": f"hil {self.mode}", "truth": True, "period": s.plant.period, "samples": s.plant.n,
                 "duration": s.plant.n * s.plant.period, "a1": c.area_base, "a2": c.area_rod,
                 "f_atm": atmospheric_force(c.area_base, c.area_rod, setup.rig.supply.atmospheric_pressure)}
        try:
            return PlantFeed(host, port, rate, s.plant.period, hello)
        except OSError:
            return None

    def _build(self, body: dict[str, Any]):
        from ..sim.instance import instantiate
        from ..sim.plan import prepare, prepare_learning
        from ..sim.run import build_rig
        from ..sim.scenario import Calibration, scenario_from_dict

        scenario = scenario_from_dict(body["scenario"])
        base = self.rig_base
        if body.get("rig_scenario"):  # a learning run before that scenario: on its rig (rt.session.learning_first)
            base = build_rig(scenario_from_dict(body["rig_scenario"]), base)
        if body.get("learning"):
            plan = prepare_learning(base, scenario)
        else:  # the scenario as written on this rig; the plant needs no deadband (none is learned or loaded here)
            plan = prepare(scenario.replace(calibration=Calibration.NONE), rig=base, rig_defaults=False)
        setup = instantiate(plan)
        rules = list(self.faults.texts())
        if body.get("faults"):
            if not self.allow_remote_faults:
                raise ParameterError("this server was started without test hooks: it takes no fault rules from clients")
            rules.extend(body["faults"])
        return setup, FaultPlan.from_texts(rules), scenario.name

    def _write_summary(self, summary: dict[str, Any]) -> None:
        if self.log_dir is None:
            return
        from ..files import OutputExistsError, write_json

        for n in range(summary["session"], summary["session"] + 10_000):
            try:
                write_json(self.log_dir / f"session-{os.getpid()}-{n:04d}.json", summary)
                return
            except OutputExistsError:
                continue

    def _same_session(self, s: _Session, size: int) -> bool:
        """A RESET the client sent again before our ACK reached it: answer it again, keep the session."""
        try:
            _, nonce, _ = pr.unpack_control(self._rx_view, size)
        except ValueError:
            return False
        if nonce != s.nonce:
            return False
        s.counts["repeated_resets"] += 1
        s._out(s.ack)
        return True

    # ------------------------------------------------------------------ one datagram, both modes
    def _dispatch(self, s: _Session, kind: int, size: int, peer):
        """What the datagram just received into the buffer (``kind``, ``size`` bytes, from ``peer``) means for
        session ``s`` (docs/protocol.md), the same in lockstep and free-running mode.

        Returns ``(seq, flags, u1, u2)`` (voltages in V) for a command the session hears (counted and its SAFE
        flag latched by :meth:`_Session.command_seen`); ``None`` for a datagram that changes nothing (from
        another peer, malformed, or not a command: counted ``ignored``; a RESET repeated before our ACK
        arrived: answered again; a command while the ``silent`` fault holds: not even heard); or
        :data:`_SESSION_ENDS` for a BYE or another RESET (kept as the start of the next session).
        """
        if peer != s.peer or kind == 0:
            s.counts["ignored"] += 1
            return None
        if kind == pr.RESET and self._same_session(s, size):
            return None
        if kind in (pr.BYE, pr.RESET):
            s.end_reason = "bye" if kind == pr.BYE else "new session"
            if kind == pr.RESET:
                self._pending = (kind, size, peer)
            return _SESSION_ENDS
        if kind != pr.CMD:
            s.counts["ignored"] += 1
            return None
        _, _, _, seq, flags, t_send, u1, u2 = pr.CMD_STRUCT.unpack_from(self._rx_view)
        if s.faults and s.faults.active("silent", s.plant.k):
            return None  # gone silent: commands are not even heard
        s.command_seen(flags, u1, u2, t_send, seq)
        return seq, flags, u1, u2

    # ------------------------------------------------------------------ lockstep
    def _lockstep(self, s: _Session) -> None:
        period_ns = int(round(s.plant.period * 1e9))
        watchdog_ns = self.watchdog_periods * period_ns
        timeout_ns = int(self.session_timeout * 1e9)
        s.last_packet = s.measurement(0)
        s.send(s.last_packet, 0, free=False)
        last_cmd = time.monotonic_ns()
        while not self.stop_requested:
            due = s.flush_delayed()
            now = time.monotonic_ns()
            wake = last_cmd + (timeout_ns if s.watchdog_index >= 0 else watchdog_ns)
            if due is not None:
                wake = min(wake, due)
            got = self._receive((wake - now) * 1e-9)
            now = time.monotonic_ns()
            if got is None:
                if s.watchdog_index < 0 and now - last_cmd >= watchdog_ns:
                    s.watchdog_index = s.plant.k  # silent: the valves go to 5 V, latched
                if now - last_cmd >= timeout_ns:
                    s.end_reason = "client silent"
                    return
                continue
            command = self._dispatch(s, *got)
            if command is _SESSION_ENDS:
                return
            if command is None:
                continue
            seq, flags, u1, u2 = command
            last_cmd = now
            j = s.plant.k
            if seq == j:
                s.advance(u1, u2)
                s.previous_packet = s.last_packet
                s.last_packet = s.measurement(0)
                s.send(s.last_packet, s.plant.k, free=False)
                if flags & pr.CMD_STOP:
                    s.end_reason = "stop"
                    return
            elif seq < j:  # the client missed our answer: the same measurement again
                s.counts["retransmitted"] += 1
                retry = bytearray(s.last_packet)  # bytes 12-15: the flags word, after seq
                flags_now = int.from_bytes(retry[12:16], "little") | StatusFlag.RETRANSMITTED
                retry[12:16] = flags_now.to_bytes(4, "little")
                s.send(bytes(retry), j, free=False)
            else:
                s.counts["ignored"] += 1

    # ------------------------------------------------------------------ free-running
    def _free(self, s: _Session) -> None:
        from .realtime import RealtimeSettings

        period_ns = int(round(s.plant.period * 1e9))
        timing = self.timing
        spin_ns = int((timing.spin if timing else 200e-6) * 1e9)
        pacer = SleepSpinPacer(period_ns, MonotonicClock(), timing.late_limit if timing else 0.5, spin_ns)
        rt = RealtimeSettings()
        if timing is not None and timing.realtime:
            rt.apply(timing)
        rx = self._rx_view
        sock = self.sock
        latest_seq, u1, u2 = -1, SAFE_COMMAND, SAFE_COMMAND
        silent = 0
        limit = max(1, int(self.session_timeout * 1e9 / period_ns))
        sock.setblocking(False)
        try:
            pacer.start(time.monotonic_ns() + period_ns)
            j = pacer.wait(0)
            s.send(s.measurement(0), 0, free=True)
            j = 1
            while not self.stop_requested:
                j = pacer.wait(j)
                got_cmd = False
                while True:  # every datagram that arrived during the period
                    try:
                        size, peer = sock.recvfrom_into(self._rx)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    command = self._dispatch(s, pr.packet_type(rx, size), size, peer)
                    if command is _SESSION_ENDS:
                        return
                    if command is None:
                        continue
                    seq, flags, c1, c2 = command
                    got_cmd = True
                    if seq < s.plant.k - 1:
                        s.counts["late_commands"] += 1
                    if seq > latest_seq:
                        latest_seq, u1, u2 = seq, c1, c2
                        if flags & pr.CMD_STOP:
                            s.end_reason = "stop"
                            return
                silent = 0 if got_cmd else silent + 1 + pacer.missed
                if silent >= self.watchdog_periods and s.watchdog_index < 0:
                    s.watchdog_index = s.plant.k
                if silent >= limit:
                    s.end_reason = "client silent"
                    return
                while s.plant.k < j:  # periods the server itself missed are lived through too
                    s.advance(u1, u2)
                s.flush_delayed()
                s.send(s.measurement(0), j, free=True)
                j += 1
        finally:
            sock.setblocking(True)
            rt.restore()
