"""The view's side of the live feed: receive the runs' datagrams, keep recent rows, tell the pages, ask for a stop.

A :class:`FeedHub` listens on one UDP port (``pneuservo view --feed-port``, ``[io.feed] port``
of the runs) inside the web server's event loop. Each run is a :class:`LiveSession` keyed by
its nonce: its description (HELLO, sent again every second, so a view started mid-run picks
the run up), the last :data:`HISTORY_S` seconds of its decimated rows, how it ended (END from
the log writer, OUTCOME from the run's process) or that its feed stopped (:data:`LOST_AFTER`
seconds without a datagram while it should be running). Only datagrams signed with the
user's feed key (:func:`pneuservo.rt.feed.feed_key`) are read; the others are counted and
said on the terminal at most every :data:`UNSIGNED_WARN_EVERY` s. The id a page knows a
session by is random, never the nonce a stop must quote. Pages subscribe to one session
through :meth:`FeedHub.subscribe`; a page that does not keep up loses rows, never slows
anything (each page's queue is bounded).

Stop (:meth:`FeedHub.stop`): a STOP datagram with the session's nonce to the address its
feed comes from, repeated until the writer (or the HIL server) answers STOP_ACK; with no
answer, and only for a run on this machine whose process is a pneuservo one, SIGINT to the
run's process: the runtime's Ctrl-C path (docs/realtime.md, "Safety").
"""

from __future__ import annotations

import asyncio
import collections
import math
import os
import secrets
import signal
import socket
import time
from typing import Any, Callable

import numpy as np

from ..rt import feed as proto
from .signals import STATUS_FLAGS, layout_for, series_from_log_columns, trip_name

__all__ = ["LiveSession", "FeedHub", "HISTORY_S", "LOST_AFTER", "json_series"]

#: seconds of decimated rows kept per session (the page's longest window)
HISTORY_S = 120.0
#: seconds without a datagram after which a running session's feed counts as lost (HELLO comes every second)
LOST_AFTER = 3.0
#: sessions kept (the oldest finished ones are forgotten first)
MAX_SESSIONS = 24
#: events a page may fall behind by before its rows are dropped
QUEUE_LIMIT = 2000
#: seconds between two terminal lines about unsigned datagrams
UNSIGNED_WARN_EVERY = 30.0
#: seconds after END that a run on another machine (whose process the view cannot see) may take to send OUTCOME
OUTCOME_WAIT = 60.0
#: the state lamp's words (the page shows them large): what the operator can rely on about the valves
LAMP_TEXT = {"running": "RUNNING", "safe": "SAFE STATE — both valves at 5 V",
             "gone": "RUN GONE — valve state unknown", "lost": "FEED LOST — valve state unknown",
             "ending": "ENDING — waiting for the run's outcome", "ended": "ENDED"}


def json_series(series: dict[str, np.ndarray]) -> dict[str, list]:
    """Series as JSON lists (NaN and inf become null: JSON has no such numbers)."""
    out = {}
    for key, values in series.items():
        arr = np.asarray(values, dtype=float)
        bad = ~np.isfinite(arr)
        items = arr.tolist()
        if bad.any():
            for j in np.flatnonzero(bad):
                items[j] = None
        out[key] = items
    return out


def _process_alive(pid: int) -> bool:
    """True if process ``pid`` runs (a zombie, dead but not yet reaped by its parent, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: it exists
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in (b"Z", b"X")


def _is_pneuservo_process(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return b"pneuservo" in fh.read()
    except OSError:
        return False


class LiveSession:
    """One run's (or HIL plant session's) feed as the view knows it."""

    def __init__(self, nonce: int, hello: dict[str, Any], addr):
        self.nonce = nonce
        self.id = secrets.token_hex(8)  # what pages see: not the nonce a stop request must quote
        self.addr = addr
        self.hello = hello
        self.columns: list[str] = list(hello.get("columns", []))
        self.col = {n: j for j, n in enumerate(self.columns)}
        self.state = "live"
        self.last_seen = time.monotonic()
        self.first_seen = time.time()
        self.ended_at: float | None = None
        self.gone = ""
        self.blocks: collections.deque[np.ndarray] = collections.deque()
        self.rows_received = 0
        self.datagrams = 0
        self.last_row: np.ndarray | None = None
        self.end: dict[str, Any] | None = None
        self.outcome: dict[str, Any] | None = None
        self.notice = ""
        self.stop: dict[str, Any] | None = None
        self.last_seq = -1
        self.gaps = 0

    # ------------------------------------------------------------------ data
    @property
    def info(self) -> dict[str, Any]:
        h = self.hello
        return {"period": h.get("period", 1e-3), "mode": h.get("mode", "position"), "truth": h.get("truth", False),
                "a1": h.get("a1", math.nan), "a2": h.get("a2", math.nan), "f_atm": h.get("f_atm", math.nan)}

    def add_rows(self, seq: int, block: np.ndarray) -> None:
        if self.last_seq >= 0 and seq != (self.last_seq + 1) & 0xFFFFFFFF:
            self.gaps += 1
        self.last_seq = seq
        self.blocks.append(block)
        self.rows_received += block.shape[0]
        self.last_row = block[-1]
        horizon = block[-1, 0] - HISTORY_S / float(self.info["period"])
        while len(self.blocks) > 1 and self.blocks[0][-1, 0] < horizon:
            self.blocks.popleft()

    def series(self, block: np.ndarray) -> dict[str, np.ndarray]:
        return series_from_log_columns({n: block[:, j] for j, n in enumerate(self.columns)}, self.info)

    def history(self, seconds: float) -> dict[str, list]:
        """The last ``seconds`` of rows as the charts' series (JSON-ready)."""
        if not self.blocks:
            return json_series(self.series(np.empty((0, len(self.columns)))))
        table = np.vstack(list(self.blocks))
        keep = table[:, 0] >= table[-1, 0] - seconds / float(self.info["period"])
        return json_series(self.series(table[keep]))

    def charts(self) -> list[dict[str, Any]]:
        keys = self.series(np.zeros((1, len(self.columns)))).keys()
        return layout_for(keys, self.info["mode"])

    # ------------------------------------------------------------------ what the status panel shows
    def _value(self, row, name: str) -> float:
        j = self.col.get(name)
        return float(row[j]) if j is not None and row is not None else math.nan

    def status(self) -> dict[str, Any]:
        h, row = self.hello, self.last_row
        last = (self.end or {}).get("last")
        if isinstance(last, list) and len(last) == len(self.columns):  # the run's very last row, not a decimated one
            row = np.array([math.nan if v is None else v for v in last], dtype=float)
        k = self._value(row, "k")
        io_bits = self._value(row, "io_status")
        flags = [name for bit, name in STATUS_FLAGS.items() if math.isfinite(io_bits) and int(io_bits) & bit]
        fault = self._value(row, "fault")
        out = {
            "session": self.id, "state": self.state, "title": h.get("title", "?"), "source": h.get("source", "run"),
            "mode": h.get("mode", "?"), "controller": h.get("controller", ""), "backend": h.get("backend", ""),
            "pid": h.get("pid"), "writer_pid": h.get("writer_pid"), "host": h.get("host", ""),
            "duration": h.get("duration"), "t": k * float(h.get("period", 1e-3)) if math.isfinite(k) else None,
            "missed": _int(self._value(row, "missed")), "anomalies": _int(self._value(row, "anomalies")),
            "safe": bool(self._value(row, "safe") == 1.0), "trip": trip_name(self._value(row, "trip")),
            "io_flags": flags, "controller_fault": bool(math.isfinite(fault) and fault != 0.0),
            "late_us": _round(self._value(row, "late") * 1e6), "rows": self.rows_received, "gaps": self.gaps,
            "notice": self.notice, "stream": h.get("stream", ""),
            "message": (self.outcome or {}).get("message", ""), "exit_code": (self.outcome or {}).get("exit_code"),
            "files": (self.outcome or {}).get("files", []), "stop": self.stop,
            "can_stop": self.state == "live" or (self.state == "lost" and self._signal_target() is not None),
            "started": self.started, "out": self.out_folder, "age": round(time.monotonic() - self.last_seen, 1),
        }
        out["lamp"] = self.lamp(out["safe"])
        out["lamp_text"] = LAMP_TEXT[out["lamp"]]
        if out["lamp"] == "gone" and self.gone:
            out["notice"] = self.gone
        return out

    @property
    def started(self) -> float:
        """When the run started (its HELLO's ``started``, else when the view first heard of it), Unix time."""
        t = self.hello.get("started")
        return float(t) if isinstance(t, (int, float)) and math.isfinite(t) else self.first_seen

    @property
    def out_folder(self) -> str:
        out = self.hello.get("out")
        if isinstance(out, str):
            return out
        stream = self.hello.get("stream")
        return os.path.dirname(stream) if isinstance(stream, str) else ""

    def lamp(self, safe: bool) -> str:
        """The state lamp: ``running``, ``safe`` (latched, both valves at 5 V by the runtime), ``lost`` (feed silent,
        the run's process still there or not visible), ``gone`` (its process is gone without an outcome),
        ``ending`` (the log writer ended, the outcome not yet there), ``ended``."""
        if self.state == "gone":
            return "gone"
        if self.state == "lost":
            return "lost"
        if safe:
            return "safe"
        if self.state == "live":
            return "running"
        if self.outcome is None and not self.is_plant:
            return "ending"
        return "ended"

    @property
    def is_plant(self) -> bool:
        """The HIL plant server's own session: its END is its outcome (it sends no OUTCOME)."""
        return self.hello.get("source") == "hil serve"

    def on_this_machine(self) -> bool:
        return self.hello.get("host") in ("", socket.gethostname())

    def process_gone(self) -> bool:
        """True when the run's process is known to be gone (on this machine, its pid no longer a live process)."""
        pid = self.hello.get("pid")
        return isinstance(pid, int) and self.on_this_machine() and not _process_alive(pid)

    def _signal_target(self) -> int | None:
        """The run's process, if a SIGINT can be sent to it: on this machine, alive, a pneuservo process."""
        pid = self.hello.get("pid")
        if not isinstance(pid, int) or self.hello.get("host") not in ("", socket.gethostname()):
            return None
        if self.hello.get("source") == "hil serve":
            return None  # the plant server's SIGINT ends the server, it does not stop a run
        return pid if _process_alive(pid) and _is_pneuservo_process(pid) else None


def _int(v: float) -> int | None:
    return int(v) if math.isfinite(v) else None


def _round(v: float) -> float | None:
    return round(v, 1) if math.isfinite(v) else None


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, hub: "FeedHub"):
        self.hub = hub

    def datagram_received(self, data: bytes, addr) -> None:
        self.hub.datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # an ICMP error of our own STOP: the run is gone
        pass


class FeedHub:
    """The feed listener and the sessions it knows (see the module docstring).

    Parameters
    ----------
    say : callable
        ``say(level, text)``: a line for the terminal (level ``info``, ``warning``, ``error``).
    """

    def __init__(self, say: Callable[[str, str], None] | None = None, key: bytes | None = None):
        self.key = key if key is not None else proto.feed_key()
        self.unsigned = 0
        self._unsigned_said = -math.inf
        self.sessions: collections.OrderedDict[str, LiveSession] = collections.OrderedDict()
        self.by_nonce: dict[int, LiveSession] = {}
        self.transport: asyncio.DatagramTransport | None = None
        self.pages: dict[asyncio.Queue, str | None] = {}
        self.say = say or (lambda level, text: None)
        self.bad_datagrams = 0
        self.error = ""
        self._acks: dict[int, asyncio.Event] = {}
        self._watch: asyncio.Task | None = None
        #: called with every HELLO's body (the view keeps off the loop's CPUs: :mod:`pneuservo.view.cpus`)
        self.on_hello: Callable[[dict[str, Any], int], None] | None = None

    # ------------------------------------------------------------------ listening
    async def start(self, sock: socket.socket | None) -> None:
        """Listen on ``sock`` (a bound UDP socket; None: no live feed, :attr:`error` says why)."""
        loop = asyncio.get_running_loop()
        if sock is not None:
            self.transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
        self._watch = loop.create_task(self._watchdog())

    async def close(self) -> None:
        if self._watch is not None:
            self._watch.cancel()
        if self.transport is not None:
            self.transport.close()

    def datagram(self, data: bytes, addr) -> None:
        try:
            kind, nonce, body = proto.unpack(data, self.key)
        except proto.FeedAuthError:
            self._unsigned(addr)
            return
        except ValueError as exc:
            self.bad_datagrams += 1
            if str(exc).startswith("feed version"):
                self._unsigned(addr, str(exc))
            return
        s = self.by_nonce.get(nonce)
        if kind == proto.HELLO:
            if self.on_hello is not None and isinstance(body, dict):
                self.on_hello(body, nonce)
            if s is None:
                s = self._new_session(nonce, body, addr)
            else:
                s.hello, s.addr = body, addr
                s.last_seen = time.monotonic()
                if s.state == "lost":
                    self._set_state(s, "live", f"feed of {s.hello.get('title', '?')} is back")
            return
        if s is None:
            return  # rows of a run whose description has not arrived yet (at most a second)
        s.last_seen = time.monotonic()
        s.datagrams += 1
        if kind == proto.ROWS:
            seq, rows, cols, payload = body
            if cols != len(s.columns):
                self.bad_datagrams += 1
                return
            block = np.frombuffer(payload, dtype="<f8").reshape(rows, cols).astype(float)
            s.add_rows(seq, block)
            if s.state == "lost":
                self._set_state(s, "live", f"feed of {s.hello.get('title', '?')} is back")
            self._to_subscribers(s, {"type": "rows", "session": s.id, "data": json_series(s.series(block)),
                                     "status": s.status()})
        elif kind == proto.END:
            if s.end is None:
                s.end = body
                s.ended_at = time.monotonic()
                if s.outcome is None:
                    self._set_state(s, "ended", "")
                if body.get("ending") not in (None, "completed"):
                    self.say("warning", f"{s.hello.get('title', '?')}: log writer finished: {body['ending']}")
                self._to_subscribers(s, {"type": "status", "session": s.id, "status": s.status()})
        elif kind == proto.OUTCOME:
            if s.outcome is None:
                s.outcome = body
                level = "info" if body.get("exit_code") == 0 else "warning"
                self.say(level, f"{s.hello.get('title', '?')} ended: {body.get('message', '')}")
                self._set_state(s, "ended", "")
        elif kind == proto.STOP_ACK:
            ev = self._acks.get(nonce)
            if ev is not None:
                ev.set()

    def _unsigned(self, addr, why: str = "") -> None:
        """A datagram this view does not trust: counted, said on the terminal now and then (never on the page)."""
        self.unsigned += 1
        now = time.monotonic()
        if now - self._unsigned_said >= UNSIGNED_WARN_EVERY:
            self._unsigned_said = now
            where = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else "?"
            self.say("warning", f"ignored a feed datagram from {where}: {why or 'not signed with this user' + chr(39) + 's feed key'} "
                     f"({self.unsigned} so far; a run of another user or another key file ({proto.feed_key_path()}), "
                     "or another program)")

    def _new_session(self, nonce: int, hello: dict[str, Any], addr) -> LiveSession:
        s = LiveSession(nonce, hello, addr)
        self.sessions[s.id] = s
        self.by_nonce[nonce] = s
        while len(self.sessions) > MAX_SESSIONS:
            old = next((x for x in self.sessions.values() if x.state != "live"), None) or next(iter(self.sessions.values()))
            del self.sessions[old.id]
            self.by_nonce.pop(old.nonce, None)
        self.say("info", f"live: {hello.get('title', '?')} ({hello.get('source', 'run')}, pid {hello.get('pid')})")
        self._to_all({"type": "sessions", "sessions": self.session_list(), "new": s.id})
        return s

    def _set_state(self, s: LiveSession, state: str, notice: str) -> None:
        s.state = state
        s.notice = notice
        self._to_all({"type": "sessions", "sessions": self.session_list()})
        self._to_subscribers(s, {"type": "status", "session": s.id, "status": s.status()})

    async def _watchdog(self) -> None:
        """Mark live sessions whose datagrams stopped as lost (the page and the terminal say so)."""
        while True:
            await asyncio.sleep(0.5)
            now = time.monotonic()
            for s in list(self.sessions.values()):
                if s.state == "live" and now - s.last_seen > LOST_AFTER:
                    self._set_state(s, "lost", self._lost_text(s, now - s.last_seen))
                    self.say("warning", s.notice)
                elif s.outcome is None and (s.state == "lost" or (s.state == "ended" and not s.is_plant)):
                    why = self._gone_text(s, now)
                    if why:
                        s.gone = why
                        self._set_state(s, "gone", why)
                        self.say("warning", why)

    def _lost_text(self, s: LiveSession, silent: float) -> str:
        h = s.hello
        title, pid, writer = h.get("title", "?"), h.get("pid"), h.get("writer_pid")
        text = f"feed lost: no data from {title} for {silent:.1f} s"
        if isinstance(pid, int) and h.get("host") in ("", socket.gethostname()):
            if not _process_alive(pid):
                return f"{text}; its process {pid} is gone (the log on disk holds what was written)"
            if isinstance(writer, int) and not _process_alive(writer):
                return (f"{text}; its log writer (process {writer}) is gone while the run (process {pid}) goes on: "
                        "Stop sends the run SIGINT (its Ctrl-C path), or press Ctrl-C in its terminal")
            return f"{text}; process {pid} still runs (a stalled machine, or the feed blocked)"
        return f"{text} (the run is on another machine: check it there)"

    def _gone_text(self, s: LiveSession, now: float) -> str:
        """Why a run without an outcome counts as gone ("" while it may still send one)."""
        title, pid = s.hello.get("title", "?"), s.hello.get("pid")
        if s.process_gone():
            return (f"{title}: its process {pid} is gone without telling how it ended (killed?): the valves' state is "
                    "unknown; check the rig (the log on disk holds what was written)")
        if not s.on_this_machine() and s.ended_at is not None and now - s.ended_at > OUTCOME_WAIT:
            return (f"{title}: no outcome {OUTCOME_WAIT:.0f} s after its log ended (a run on another machine): the "
                    "valves' state is unknown; check the rig")
        return ""

    # ------------------------------------------------------------------ pages
    def session_list(self) -> list[dict[str, Any]]:
        """The sessions for the page's list, newest first: enough to tell runs apart (start time, folder, pid)."""
        return [{"id": s.id, "title": s.hello.get("title", "?"), "state": s.state, "source": s.hello.get("source"),
                 "started": s.started, "out": s.out_folder, "pid": s.hello.get("pid"), "host": s.hello.get("host", ""),
                 "lamp": s.status()["lamp"]}
                for s in reversed(self.sessions.values())]

    def connect(self) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(QUEUE_LIMIT)
        self.pages[q] = None
        return q

    def disconnect(self, q: asyncio.Queue) -> None:
        self.pages.pop(q, None)

    def subscribe(self, q: asyncio.Queue, session_id: str | None, seconds: float) -> dict[str, Any]:
        """Send ``q`` the rows of ``session_id`` from now on; returns its history message."""
        s = self.sessions.get(session_id or "")
        self.pages[q] = s.id if s else None
        if s is None:
            return {"type": "history", "session": None}
        return {"type": "history", "session": s.id, "charts": s.charts(), "data": s.history(seconds),
                "status": s.status(), "hello": {k: v for k, v in s.hello.items() if k != "columns"}}

    def put(self, q: asyncio.Queue, msg: dict[str, Any]) -> None:
        try:
            q.put_nowait(msg)
        except asyncio.QueueFull:  # a page that does not keep up loses rows; nothing waits for it
            pass

    def _to_all(self, msg: dict[str, Any]) -> None:
        for q in list(self.pages):
            self.put(q, msg)

    def _to_subscribers(self, s: LiveSession, msg: dict[str, Any]) -> None:
        for q, sub in list(self.pages.items()):
            if sub == s.id:
                self.put(q, msg)

    # ------------------------------------------------------------------ stop
    async def stop(self, session_id: str, by: str) -> dict[str, Any]:
        """Ask a run for the safe state; returns ``{"ok", "via", "message"}`` for the page."""
        s = self.sessions.get(session_id)
        if s is None:
            return {"ok": False, "message": f"no run {session_id!r} in this view"}
        if s.state in ("ended", "gone"):
            return {"ok": False, "message": f"{s.hello.get('title', '?')} has already ended"}
        if self.transport is not None and s.state == "live":
            ev = self._acks.setdefault(s.nonce, asyncio.Event())
            ev.clear()
            packet = proto.pack_json(proto.STOP, s.nonce, {"by": by, "at": time.time()}, self.key)
            for _ in range(5):
                self.transport.sendto(packet, s.addr)
                try:
                    await asyncio.wait_for(ev.wait(), 0.3)
                except asyncio.TimeoutError:
                    continue
                s.stop = {"via": "feed", "by": by, "at": time.time()}
                self.say("warning", f"Stop pressed ({by}): {s.hello.get('title', '?')} asked for the safe state")
                self._to_subscribers(s, {"type": "status", "session": s.id, "status": s.status()})
                return {"ok": True, "via": "feed", "message": "stop sent: the run goes to the safe state "
                        "(both valves at 5 V)"}
        pid = s._signal_target()
        if pid is not None:
            try:
                os.kill(pid, signal.SIGINT)
            except OSError as exc:
                return {"ok": False, "message": f"the run's writer did not answer and SIGINT to process {pid} "
                        f"failed ({exc.strerror}): stop it from its terminal (Ctrl-C)"}
            s.stop = {"via": "SIGINT", "by": by, "at": time.time()}
            self.say("warning", f"Stop pressed ({by}): the feed did not answer; sent SIGINT to process {pid} "
                     f"({s.hello.get('title', '?')})")
            self._to_subscribers(s, {"type": "status", "session": s.id, "status": s.status()})
            return {"ok": True, "via": "SIGINT", "message": f"the feed did not answer: sent SIGINT to process {pid} "
                    "(the runtime's Ctrl-C path: both valves to 5 V)"}
        return {"ok": False, "message": f"{s.hello.get('title', '?')} does not answer and is not a process on this "
                "machine that can be signalled: stop it from its terminal (Ctrl-C) or with the emergency stop"}
