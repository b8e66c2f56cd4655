"""The live feed: a decimated copy of a run's log rows, sent over UDP to ``pneuservo view``; its Stop request.

The control loop never sends anything here. The log writer's process
(:mod:`pneuservo.rt.drain`) already holds every row the loop copied into the shared-memory
ring; each time it drains the ring it also sends every ``decimation``-th row (the sample
indices ``k`` that are multiples of it: 100 Hz of a 1 kHz loop by default) to
``host:port`` as one datagram, never waiting: a full socket buffer or nobody listening
drops the datagram, and a view that starts late still gets the run's description, which
is sent again every second. A view asks for a stop with a STOP datagram carrying the
session's nonce; the writer answers STOP_ACK and sets the ring header's ``STOP`` word, which
the loop reads once per period and turns into the latched safe state through its own path
(:class:`~pneuservo.rt.safety.TripReason` ``OPERATOR_STOP``).

Every datagram, both ways, ends with an HMAC-SHA256 tag (:data:`TAG_SIZE` bytes) over all
that precedes it, keyed with the user's feed key (:func:`feed_key`: a file of mode 0600,
created on first use, :data:`KEY_FILE_ENV` names another). A view accepts only the runs of
its own user (or of whoever was given the same key file), and a run obeys only such a
view's STOP: another user's process on the same machine, or a page that sends datagrams,
can neither register a run with a view nor stop one.

Datagrams: a 16-byte header (:data:`HEADER`: magic ``PSVF``, version, kind, the session
nonce), then for ROWS a ``(seq, n_rows, n_cols)`` word and ``n_rows × n_cols`` float64 in
row order (the log's column order, which HELLO names), for the other kinds one UTF-8 JSON
object, then the tag. This module imports only the standard library and NumPy (the writer
process imports it).
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import math
import os
import secrets
import socket
import stat
import struct
import sys
import time
from pathlib import Path
from typing import Any

from .protocol import ipv4_address

__all__ = ["MAGIC", "VERSION", "HEADER", "ROWS_HEAD", "HELLO", "ROWS", "END", "OUTCOME", "STOP", "STOP_ACK",
           "MAX_PAYLOAD", "TAG_SIZE", "KEY_FILE_ENV", "FeedKeyError", "FeedAuthError", "feed_key_path", "feed_key",
           "sign", "new_nonce", "loop_cpus", "json_safe", "pack_json", "pack_rows", "unpack", "decimation_for",
           "FeedPublisher", "send_outcome", "PlantFeed", "PLANT_COLUMNS"]

MAGIC = b"PSVF"
#: 2: every datagram carries an HMAC-SHA256 tag (a view or run of version 1 is refused with a message naming it)
VERSION = 2
#: bytes of the HMAC-SHA256 tag at the end of every datagram
TAG_SIZE = 32
#: environment variable naming the feed key file (tests, or a run and a view of different users given one key)
KEY_FILE_ENV = "PNEUSERVO_FEED_KEY_FILE"
#: magic, version, kind, reserved, nonce
HEADER = struct.Struct("<4sBBHQ")
#: sequence number, rows, columns (ROWS only)
ROWS_HEAD = struct.Struct("<IHH")
HELLO, ROWS, END, OUTCOME, STOP, STOP_ACK = 1, 2, 3, 4, 5, 6
#: largest datagram payload sent (a loopback datagram may be 64 KiB; this leaves room)
MAX_PAYLOAD = 60_000
#: how often the run's description is sent again, s (a view started mid-run learns of the run within it)
HELLO_INTERVAL = 1.0


def loop_cpus(pid: Any) -> list[int] | None:
    """The CPUs process ``pid`` (the loop's) may run on now, or None (not this machine's, no such call).

    Read again at every HELLO: the loop pins itself (``[io.timing] cpu``) after its log writer
    started; a view on this machine keeps off those CPUs (docs/view.md).
    """
    if not isinstance(pid, int) or not hasattr(os, "sched_getaffinity"):
        return None
    try:
        return sorted(os.sched_getaffinity(pid))
    except OSError:
        return None


class FeedKeyError(OSError):
    """The feed key file cannot be used (unreadable, damaged, or readable by other users): the message says which."""


class FeedAuthError(ValueError):
    """A datagram not signed with this user's feed key (another user's run or view, or another program)."""


def feed_key_path() -> Path:
    """Where the feed key is kept: ``$PNEUSERVO_FEED_KEY_FILE``, else ``$XDG_CONFIG_HOME/pneuservo/feed.key``
    (``~/.config/pneuservo/feed.key``)."""
    named = os.environ.get(KEY_FILE_ENV, "")
    if named:
        return Path(named).expanduser()
    config = os.environ.get("XDG_CONFIG_HOME", "") or str(Path.home() / ".config")
    return Path(config) / "pneuservo" / "feed.key"


_KEYS: dict[str, bytes] = {}


def feed_key(path: str | os.PathLike | None = None) -> bytes:
    """The user's 32-byte feed key, read from :func:`feed_key_path` (created with mode 0600 on first use).

    Raises
    ------
    FeedKeyError
        The file is readable or writable by other users, not the user's own, or not 64 hex digits
        (one line naming the file and the remedy).
    """
    p = Path(path) if path is not None else feed_key_path()
    cached = _KEYS.get(str(p))
    if cached is not None:
        return cached
    if not p.exists():
        _create_key_file(p)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd) as fh:
            info = os.fstat(fh.fileno())
            text = fh.read(200).strip()
    except OSError as exc:
        raise FeedKeyError(f"feed key file {p}: cannot read it ({exc.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise FeedKeyError(f"feed key file {p}: not a regular file")
    if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
        raise FeedKeyError(f"feed key file {p}: belongs to another user (uid {info.st_uid}); set {KEY_FILE_ENV} "
                           "to a file of your own")
    if info.st_mode & 0o077:
        raise FeedKeyError(f"feed key file {p}: other users may read it (mode {stat.S_IMODE(info.st_mode):04o}); "
                           f"chmod 600 {p}")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) < 16:
        raise FeedKeyError(f"feed key file {p}: not a key (expected 64 hex digits); delete it and a new one is made")
    _KEYS[str(p)] = key
    return key


def _create_key_file(p: Path) -> None:
    """A new key file, whole or not at all: written under another name, then linked in place (a run and a view
    started together never read a half-written key; the one that comes second keeps the first one's)."""
    import tempfile

    try:
        p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".feed-key-", dir=p.parent)  # mode 0600
    except OSError as exc:
        raise FeedKeyError(f"feed key file {p}: cannot create it ({exc.strerror}); set {KEY_FILE_ENV} to a file "
                           "of your own") from None
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(secrets.token_hex(32) + "\n")
        os.link(tmp, p)
    except FileExistsError:
        pass
    except OSError as exc:
        raise FeedKeyError(f"feed key file {p}: cannot create it ({exc.strerror})") from None
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def sign(key: bytes, packet: bytes) -> bytes:
    """``packet`` with its HMAC-SHA256 tag appended."""
    return packet + hmac.new(key, packet, hashlib.sha256).digest()


def new_nonce() -> int:
    """A random 63-bit session nonce (a stop request must quote it)."""
    return secrets.randbits(63)


def pack_json(kind: int, nonce: int, body: dict[str, Any], key: bytes | None = None) -> bytes:
    """A signed JSON datagram of ``kind`` (non-finite numbers become null: JSON has none); ``key``: :func:`feed_key`."""
    packet = HEADER.pack(MAGIC, VERSION, kind, 0, nonce) + json.dumps(json_safe(body), allow_nan=False).encode()
    return sign(feed_key() if key is None else key, packet)


def pack_rows(seq: int, block, nonce: int, key: bytes | None = None) -> bytes:
    """A signed ROWS datagram of ``block`` (``[n_rows, n_cols]`` float64)."""
    head = HEADER.pack(MAGIC, VERSION, ROWS, 0, nonce) + ROWS_HEAD.pack(seq & 0xFFFFFFFF, block.shape[0], block.shape[1])
    return sign(feed_key() if key is None else key, head + block.astype("<f8", copy=False).tobytes())


def unpack(data: bytes, key: bytes | None = None) -> tuple[int, int, Any]:
    """``(kind, nonce, body)`` of a datagram: body is a dict (JSON kinds) or ``(seq, rows, cols, payload)`` (ROWS).

    The tag is checked first (``key``: :func:`feed_key`); nothing of an unsigned datagram is read.

    Raises
    ------
    FeedAuthError
        Not signed with ``key``.
    ValueError
        Not a feed datagram of this version (short, wrong magic or version, bad JSON or sizes).
    """
    if len(data) < HEADER.size + TAG_SIZE:
        raise ValueError(f"datagram of {len(data)} bytes: shorter than the feed header and tag")
    magic, version, kind, _, nonce = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ValueError("not a pneuservo feed datagram (wrong magic)")
    if version != VERSION:
        raise ValueError(f"feed version {version}, this program reads version {VERSION} (update pneuservo on both "
                         "sides)")
    body_end = len(data) - TAG_SIZE
    expected = hmac.new(feed_key() if key is None else key, memoryview(data)[:body_end], hashlib.sha256).digest()
    if not hmac.compare_digest(expected, bytes(data[body_end:])):
        raise FeedAuthError("feed datagram not signed with this user's feed key")
    if kind == ROWS:
        if body_end < HEADER.size + ROWS_HEAD.size:
            raise ValueError("ROWS datagram without its row header")
        seq, rows, cols = ROWS_HEAD.unpack_from(data, HEADER.size)
        payload = memoryview(data)[HEADER.size + ROWS_HEAD.size:body_end]
        if len(payload) != rows * cols * 8:
            raise ValueError(f"ROWS datagram of {len(payload)} bytes for {rows} x {cols} values")
        return kind, nonce, (seq, rows, cols, payload)
    if kind not in (HELLO, END, OUTCOME, STOP, STOP_ACK):
        raise ValueError(f"unknown feed datagram kind {kind}")
    try:
        body = json.loads(bytes(data[HEADER.size:body_end]).decode())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"feed datagram with a bad JSON body ({type(exc).__name__})") from None
    if not isinstance(body, dict):
        raise ValueError("feed datagram body is not a JSON object")
    return kind, nonce, body


def decimation_for(rate: float, period: float) -> int:
    """Every how many samples a row is sent for ``rate`` rows per second at a loop ``period`` (s); at least 1."""
    return max(1, int(round(1.0 / (rate * period))))


def json_safe(obj: Any) -> Any:
    """``obj`` with NumPy values as Python ones, enums as their values and NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "tolist"):
        return json_safe(obj.tolist())
    if hasattr(obj, "value"):
        return json_safe(obj.value)
    return str(obj)


def _local_bind_address(host: str) -> str:
    """Bind the sending socket to loopback when the view is local: stop requests then come only from this machine."""
    try:
        return "127.0.0.1" if ipaddress.ip_address(host).is_loopback else "0.0.0.0"
    except ValueError:
        return "127.0.0.1" if host == "localhost" else "0.0.0.0"


class FeedPublisher:
    """The sending side (the log writer's process; the HIL server for its plant).

    Parameters
    ----------
    host, port : str, int
        Where the view listens.
    nonce : int
        The session nonce (:func:`new_nonce`).
    hello : dict
        The run's description (JSON): title, mode, period, column names and units, … ;
        ``pid`` (the process a stop could also be sent to as SIGINT) and ``decimation`` are
        filled in here when missing.
    columns : list of str
        Log column names, in row order (the first must be the sample index ``k``).
    decimation : int
        Every how many samples a row is sent.
    key : bytes, optional
        The feed key (default: the user's, :func:`feed_key`).

    Raises
    ------
    FeedKeyError
        (an OSError) no usable feed key: the run goes on without its feed, the reason on stderr.
    """

    def __init__(self, host: str, port: int, nonce: int, hello: dict[str, Any], columns: list[str],
                 decimation: int, key: bytes | None = None):
        try:
            self.key = feed_key() if key is None else key
        except FeedKeyError as exc:
            print(f"warning: live feed off: {exc}", file=sys.stderr, flush=True)
            raise
        try:
            self.target = (ipv4_address(host), int(port))  # resolved once, not by every send
        except OSError as exc:
            print(f"warning: live feed off: io.feed.host = {host!r}: {exc}", file=sys.stderr, flush=True)
            raise
        self.nonce = int(nonce)
        self.columns = list(columns)
        self.decimation = max(1, int(decimation))
        self.hello_body = {"columns": self.columns, "decimation": self.decimation, "pid": os.getpid(),
                           "host": socket.gethostname(), "started": time.time(), **hello}
        stream = self.hello_body.get("stream")
        if isinstance(stream, str) and "out" not in self.hello_body:
            self.hello_body["out"] = os.path.dirname(stream)  # the run's output folder, to tell runs apart
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind((_local_bind_address(self.target[0]), 0))
        self.rows_per_datagram = max(1, min(0xFFFF, MAX_PAYLOAD // (8 * len(self.columns))))
        self.seq = 0
        self.sent = 0
        self.dropped = 0
        self.last_row: list[float] | None = None
        self._hello_due = 0.0
        self.stop_requests: list[dict[str, Any]] = []

    def fileno(self) -> int:
        return self.sock.fileno()

    def _send(self, packet: bytes) -> None:
        try:
            self.sock.sendto(packet, self.target)
            self.sent += 1
        except OSError:  # nobody listening, a full buffer, no route: the feed is best effort, the log is not
            self.dropped += 1

    def hello(self, force: bool = False) -> None:
        """Send the run's description if it is due (every :data:`HELLO_INTERVAL` s) or ``force``."""
        now = time.monotonic()
        if force or now >= self._hello_due:
            self._hello_due = now + HELLO_INTERVAL
            cpus = loop_cpus(self.hello_body.get("pid"))
            if cpus is not None:
                self.hello_body["loop_cpus"] = cpus
            self._send(pack_json(HELLO, self.nonce, self.hello_body, self.key))

    def rows(self, cols, final: bool = False) -> None:
        """Send the rows of ``cols`` (``[n_columns, n]``, the log's columns) whose ``k`` is a multiple of the decimation.

        ``final``: the run's last rows; the very last one is sent too (the view shows the state the run ended in).
        """
        import numpy as np

        if cols.shape[1] == 0:
            return
        self.last_row = cols[:, -1].tolist()
        keep = np.fmod(cols[0], self.decimation) == 0
        if final:
            keep[-1] = True
        picked = cols[:, keep]
        n = picked.shape[1]
        step = self.rows_per_datagram
        for start in range(0, n, step):
            block = np.ascontiguousarray(picked[:, start:start + step].T)
            packet = pack_rows(self.seq, block, self.nonce, self.key)
            self.seq += 1
            self._send(packet)

    def poll_stop(self) -> dict[str, Any] | None:
        """A stop request received since the last call (answered with STOP_ACK), or None. Never waits.

        Only a STOP signed with the feed key and quoting this run's nonce counts; who asked for it
        (the view's page: its address and browser, as the view saw them) is said on this process's
        stderr (the run's terminal) and kept in :attr:`stop_requests` (END carries them).
        """
        got = None
        for _ in range(64):  # bounded: a flood of datagrams must not keep the writer from its work
            try:
                data, peer = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error of an earlier send surfacing here: nothing to read
                continue
            try:
                kind, nonce, body = unpack(data, self.key)
            except ValueError:  # unsigned (another user's view, another program), damaged: ignored
                continue
            if kind != STOP or nonce != self.nonce:
                continue
            by = body.get("by")
            got = {"from": f"{peer[0]}:{peer[1]}", "by": str(by)[:400] if by is not None else "?",
                   "at": body.get("at") if isinstance(body.get("at"), (int, float)) else time.time()}
            if not self.stop_requests:
                print(f"stop requested from pneuservo view ({got['by']}, view at {got['from']})", file=sys.stderr,
                      flush=True)
            self.stop_requests.append(got)
            try:
                self.sock.sendto(pack_json(STOP_ACK, self.nonce, {"ok": True}, self.key), peer)
            except OSError:
                pass
        return got

    def end(self, info: dict[str, Any]) -> None:
        """The feed's last datagram: rows written, rows lost, the last row (sent twice: a lost END looks like a lost feed)."""
        body = {**info, "last": self.last_row}
        packet = pack_json(END, self.nonce, body, self.key)
        self._send(packet)
        self._send(packet)

    def close(self) -> None:
        self.sock.close()


def send_outcome(host: str, port: int, nonce: int, outcome: dict[str, Any]) -> None:
    """Tell the view how the run ended (from the run's process, after the loop: the message, the exit code, the files)."""
    try:
        packet = pack_json(OUTCOME, nonce, outcome)
    except FeedKeyError:  # said when the feed started (the writer's warning); the run's files are written
        return
    except (TypeError, ValueError):  # pragma: no cover - the outcome is plain data; the run's files are written
        return
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setblocking(False)
        for _ in range(2):
            try:
                sock.sendto(packet, (host, int(port)))
            except OSError:
                return


#: the columns of the HIL plant server's feed: the sample index, the plant's true state, what it applied, its flags
PLANT_COLUMNS = ("k", "true_x", "true_v", "true_p1", "true_p2", "true_z1", "true_z2", "true_f_ext", "true_p_supply",
                 "u1", "u2", "safe", "io_status")


class PlantFeed:
    """The HIL plant server's side of one session (:mod:`pneuservo.rt.hil`): its true state, sent to the view.

    Called after each plant sample; keeps every ``decimation``-th row in a preallocated block
    and sends the block every ``rows`` rows (100 ms of a 100 Hz feed: a few µs of the
    server's loop every 100 ms), when it also answers a stop request.

    Parameters
    ----------
    host, port : str, int
        Where the view listens.
    rate : float
        Rows per second.
    period : float
        The plant's control period, s.
    hello : dict
        The session's description (title, mode, areas, …).
    rows : int
        Rows per datagram.
    """

    def __init__(self, host: str, port: int, rate: float, period: float, hello: dict[str, Any], rows: int = 10):
        import numpy as np

        self.decimation = decimation_for(rate, period)
        self.publisher = FeedPublisher(host, port, new_nonce(), hello, list(PLANT_COLUMNS), self.decimation)
        self.block = np.full((rows, len(PLANT_COLUMNS)), np.nan)
        self.count = 0
        self.publisher.hello(force=True)

    def tick(self, k: int, truth, last_inputs, safe: bool, status: int) -> bool:
        """Sample ``k`` was taken; True when a stop request arrived (checked when a block is sent)."""
        if k % self.decimation:
            return False
        row = self.block[self.count]
        row[0] = k
        row[1:9] = truth
        row[9] = last_inputs[0]
        row[10] = last_inputs[1]
        row[11] = 1.0 if safe else 0.0
        row[12] = status
        self.count += 1
        return self.flush() if self.count == len(self.block) else False

    def flush(self) -> bool:
        """Send the rows kept so far (and the description when due); True when a stop request arrived."""
        if self.count:
            self.publisher.rows(self.block[: self.count].T)
            self.count = 0
        self.publisher.hello()
        return self.publisher.poll_stop() is not None

    def end(self, info: dict[str, Any]) -> None:
        self.flush()
        self.publisher.end({**info, "stop_requests": self.publisher.stop_requests})
        self.publisher.close()
