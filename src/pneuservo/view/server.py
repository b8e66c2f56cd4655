"""The web server of ``pneuservo view``: the page, its WebSocket, the replay and Stop endpoints.

Starlette (routing, WebSocket, static files) on uvicorn, one process, one event loop, in
which the live feed's UDP socket is read too (:class:`~pneuservo.view.feed.FeedHub`); files
are read in worker threads so that a large log never holds up the feed. The page and its
chart library (uPlot, MIT licence, in ``static/vendor``) are served from the package: no
request leaves the machine.

Endpoints: ``/`` (the page), ``/static/…``, ``/ws`` (sessions, history and rows of the live
feed), ``/api/info``, ``/api/sessions``, ``/api/logs`` (the logs folder), ``/api/open``
(a log of the folder), ``/api/upload`` (a log from the browser, read in memory),
``/api/data/{id}`` (a log's series, float64), ``/api/file/{id}`` (the log file itself),
``/api/stop`` (Stop), ``/api/download/{session}`` (a live run's log).

Who may use them (:class:`~pneuservo.view.guard.RequestGuard`, every request and the WebSocket): the ``Host`` header must
name this view (its address, ``localhost``, ``127.0.0.1``, ``[::1]`` or ``--allow-host``, with
its port: a DNS-rebinding page is refused), an ``Origin`` header must be this view's, and a
browser's ``Sec-Fetch-Site`` must be ``same-origin`` (or ``none``, typed by the user) except
for the page itself. The state-changing endpoints (Stop, open, upload) and the WebSocket
also need the view's token, which only the page served by this view holds (in its HTML), in
the ``X-Pneuservo-Token`` header (the WebSocket: ``?token=``), and a JSON (upload: octet-stream)
content type: no form and no ``no-cors`` request of another page can send either.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import errno
import hashlib
import hmac
import json
import os
import secrets
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..params import ParameterError
from ..rt.feed import FeedKeyError, feed_key, feed_key_path, json_safe
from ..sim.logs import is_log
from . import DEFAULT_FEED_PORT, DEFAULT_PORT
from .cpus import CpuKeeper
from .feed import FeedHub
from .guard import RequestGuard, allowed_hosts, is_loopback, peer_uid, printable
from .replay import LogData, LogError, LogTooLarge, list_logs, load_log, load_log_bytes, resolve_in

__all__ = ["ViewOptions", "ViewServer", "bind_http", "bind_feed", "is_loopback", "allowed_hosts", "peer_uid", "STATIC",
           "DEFAULT_PORT", "DEFAULT_FEED_PORT", "MAX_UPLOAD", "MAX_LOG_MB", "MAX_HELD_MB", "TOKEN_HEADER"]

STATIC = Path(__file__).resolve().parent / "static"
#: largest file a browser may upload, bytes (it is held in memory while it is read)
MAX_UPLOAD = 256 * 1024 * 1024
#: defaults of ``--max-log-mb`` (one log, decoded) and ``--max-held-mb`` (all logs held for replay), MiB
MAX_LOG_MB, MAX_HELD_MB = 1024, 2048
#: largest JSON body or WebSocket message a page sends, bytes
MAX_JSON = 64 * 1024
#: the header the page sends its token in
TOKEN_HEADER = "x-pneuservo-token"
#: where the page's HTML takes the token
TOKEN_PLACEHOLDER = "__PNEUSERVO_TOKEN__"
#: seconds between two terminal lines about refused requests of one kind
REFUSED_SAY_EVERY = 10.0
#: logs kept read in memory
OPEN_LOGS = 8
#: the shortest time between two messages to a page, s (rows in between are sent together): a page redraws twice a
#: second; at five times a second a headless Chromium on the rig PC took twice the CPU (docs/view.md)
PAGE_INTERVAL = 0.5


def bind_http(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: any free one).

    Raises
    ------
    ParameterError
        The port is in use, or ``host`` is not an address of this machine (one line saying which).
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ParameterError(f"--bind {host}: not an address or host name this machine knows ({exc.strerror})") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a socket in TIME_WAIT; a listening one still refuses
    try:
        sock.bind(addr)
        sock.listen(64)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise ParameterError(f"--port {port}: port {port} on {host} is in use (another pneuservo view or another "
                                 "server); choose another with --port") from None
        if exc.errno == errno.EACCES:
            raise ParameterError(f"--port {port}: not allowed to listen on port {port} (ports below 1024 need "
                                 "root); choose another with --port") from None
        if exc.errno == errno.EADDRNOTAVAIL:
            raise ParameterError(f"--bind {host}: not an address of this machine") from None
        raise ParameterError(f"--bind {host} --port {port}: cannot listen ({exc.strerror})") from None
    sock.setblocking(False)
    return sock


def bind_feed(port: int) -> tuple[socket.socket | None, str]:
    """The live feed's UDP socket on 127.0.0.1:``port``, or ``(None, why not)``: the view then replays logs only."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # a burst of rows while the page is busy
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            return None, (f"live feed unavailable: UDP port {port} is in use (another pneuservo view?); replay works; "
                          "restart with --feed-port and set [io.feed] port of the runs to the same")
        return None, f"live feed unavailable: cannot listen on UDP port {port} ({exc.strerror}); replay works"
    sock.setblocking(False)
    return sock, ""


@dataclass
class ViewOptions:
    """What ``pneuservo view`` was asked for."""

    bind: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    feed_port: int = DEFAULT_FEED_PORT
    logs: Path = field(default_factory=Path.cwd)
    preload: tuple[Path, ...] = ()
    #: ``--avoid-cpus``: "auto" (off the CPUs the runs' loops are pinned to), "none", or those CPUs
    avoid_cpus: str | frozenset[int] = "auto"
    #: ``--allow-host``: more names the page may be reached by (a host name of this machine on the network)
    allow_hosts: tuple[str, ...] = ()
    #: ``--max-log-mb``: the most one log may take decoded, bytes (checked from its metadata before it is read)
    max_log_bytes: int = MAX_LOG_MB << 20
    #: ``--max-held-mb``: the most all logs held for replay may take together, bytes (the oldest are let go first)
    max_held_bytes: int = MAX_HELD_MB << 20
    #: ``--allow-other-users``: served on loopback, also answer processes of other users of this machine
    other_users: bool = False


def _log_id(key: str) -> str:
    return hashlib.sha1(key.encode()).hexdigest()[:16]


class _BadRequest(Exception):
    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


class ViewServer:
    """The application and its state (the feed hub, the open logs, the page's token).

    Parameters
    ----------
    options : ViewOptions
    say : callable
        ``say(level, text)``: a line on the terminal.

    Raises
    ------
    ParameterError
        The feed key file cannot be used (one line naming it).
    """

    def __init__(self, options: ViewOptions, say: Callable[[str, str], None]):
        self.options = options
        self.say = say
        try:
            key = feed_key()
        except FeedKeyError as exc:
            raise ParameterError(str(exc)) from None
        self.hub = FeedHub(say, key)
        self.cpus = CpuKeeper(options.avoid_cpus, say)
        self.hub.on_hello = self.cpus.hello
        self.logs: collections.OrderedDict[str, LogData] = collections.OrderedDict()
        self.preloaded: list[str] = []
        self.feed_sock: socket.socket | None = None
        self.warning = ""
        self.port = options.port
        #: the page's token: state-changing requests and the WebSocket need it; only the served page holds it
        self.token = secrets.token_urlsafe(32)
        self._hosts: tuple[int, frozenset[str]] | None = None
        self._said: dict[str, float] = {}
        if not is_loopback(options.bind):
            self.warning = (f"This view is served on {options.bind}, not only on this machine: anyone who can reach "
                            "it can watch the runs and press Stop.")

    def say_limited(self, kind: str, level: str, text: str) -> None:
        """``say``, at most once every :data:`REFUSED_SAY_EVERY` s per ``kind`` (a flood of refused requests must not
        flood the terminal)."""
        now = time.monotonic()
        if now - self._said.get(kind, -1e9) >= REFUSED_SAY_EVERY:
            self._said[kind] = now
            self.say(level, text)

    def allowed_hosts(self) -> frozenset[str]:
        if self._hosts is None or self._hosts[0] != self.port:
            self._hosts = (self.port, allowed_hosts(self.options.bind, self.port, self.options.allow_hosts))
        return self._hosts[1]

    # ------------------------------------------------------------------ logs
    @property
    def held_bytes(self) -> int:
        return sum(log.nbytes for log in self.logs.values())

    def _keep(self, key: str, data: LogData) -> str:
        """Hold ``data`` for the page; the oldest logs (never those of the command line) are let go to keep within
        ``--max-held-mb``, and a log that does not fit even then is a :class:`LogTooLarge`."""
        lid = _log_id(key)
        self.logs.pop(lid, None)
        limit = self.options.max_held_bytes
        for old in [k for k in self.logs if k not in self.preloaded]:
            if self.held_bytes + data.nbytes <= limit and len(self.logs) < OPEN_LOGS + len(self.preloaded):
                break
            del self.logs[old]
        if self.held_bytes + data.nbytes > limit:
            raise LogTooLarge(f"{data.name}: {data.nbytes / 2**20:,.0f} MB once read, and the logs named on the "
                              f"command line hold {self.held_bytes / 2**20:,.0f} MB: more than the "
                              f"{limit / 2**20:,.0f} MB this view holds (pneuservo view --max-held-mb)")
        self.logs[lid] = data
        return lid

    def preload(self) -> None:
        """Read the logs named on the command line (a bad one is the user's error: ParameterError)."""
        for p in self.options.preload:
            try:
                data = load_log(p, name=str(p), max_bytes=self.options.max_log_bytes)
                lid = self._keep(f"preload:{Path(p).resolve()}", data)
            except LogError as exc:
                raise ParameterError(str(exc)) from None
            self.preloaded.append(lid)

    def _open(self, relative: str) -> dict[str, Any]:
        root = self.options.logs
        path = resolve_in(root, relative)
        try:
            stat = path.stat() if path.exists() else None
        except OSError:
            stat = None
        key = f"file:{path}:{stat.st_mtime_ns if stat else 0}:{stat.st_size if stat else 0}"
        lid = _log_id(key)
        if lid not in self.logs:
            self._keep(key, load_log(path, name=relative, max_bytes=self.options.max_log_bytes))
        else:
            self.logs.move_to_end(lid)
        return {"id": lid, **self.logs[lid].describe()}

    def held(self) -> dict[str, Any]:
        return {"count": len(self.logs), "bytes": self.held_bytes, "max_bytes": self.options.max_held_bytes,
                "max_log_bytes": self.options.max_log_bytes, "max_upload": MAX_UPLOAD}

    # ------------------------------------------------------------------ the app
    def app(self):
        from starlette.applications import Starlette
        from starlette.responses import FileResponse, JSONResponse, Response
        from starlette.routing import Mount, Route, WebSocketRoute
        from starlette.staticfiles import StaticFiles
        from starlette.websockets import WebSocketDisconnect

        server = self
        page = (STATIC / "index.html").read_text()

        def error(message: str, status: int = 400) -> JSONResponse:
            if status in (403, 415):  # refusals: said now and then, not at every request of a flood
                server.say_limited(f"http {status}", "warning", message)
            else:
                server.say("error", message)
            return JSONResponse({"error": message}, status_code=status)

        def check_post(request, media: str) -> None:
            """The page's token in its header and the content type ``media`` (no form, no no-cors request has them)."""
            given = request.headers.get(TOKEN_HEADER, "")
            if not hmac.compare_digest(given.encode("utf-8", "replace"), server.token.encode()):
                raise _BadRequest("refused: this request does not come from this view's page (no or a wrong token)",
                                  403)
            kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
            if kind != media:
                raise _BadRequest(f"refused: content type {kind or 'none'!r}, expected {media}", 415)

        async def capped_body(request, limit: int) -> bytes | None:
            """The request's body, read as it streams in; None as soon as it passes ``limit`` bytes."""
            chunks, total = [], 0
            async for chunk in request.stream():
                total += len(chunk)
                if total > limit:
                    return None
                chunks.append(chunk)
            return b"".join(chunks)

        async def json_body(request, what: str) -> dict[str, Any]:
            raw = await capped_body(request, MAX_JSON)
            if raw is None:
                raise _BadRequest(f"{what}: a body of more than {MAX_JSON // 1024} kB", 413)
            try:
                body = json.loads(raw)
            except (ValueError, RecursionError) as exc:
                raise _BadRequest(f"{what}: the body is not JSON ({type(exc).__name__})") from None
            if not isinstance(body, dict):
                raise _BadRequest(f"{what}: expected a JSON object")
            return body

        def guarded(handler):
            async def wrapped(request):
                try:
                    return await handler(request)
                except _BadRequest as exc:
                    return error(str(exc), exc.status)
            return wrapped

        async def index(request):
            return Response(page.replace(TOKEN_PLACEHOLDER, server.token), media_type="text/html", headers={
                "Cache-Control": "no-store", "X-Frame-Options": "DENY", "Referrer-Policy": "no-referrer",
                "X-Content-Type-Options": "nosniff",
                "Content-Security-Policy": f"default-src 'self'; connect-src 'self' ws://{request.headers.get('host', '')}; "
                                           "img-src 'self' data:; frame-ancestors 'none'; form-action 'none'"})

        async def info(request):
            return JSONResponse(json_safe({
                "bind": server.options.bind, "port": server.port, "feed_port": server.options.feed_port,
                "feed_error": server.hub.error, "warning": server.warning, "logs_root": str(server.options.logs),
                "preload": [{"id": lid, **server.logs[lid].describe()} for lid in server.preloaded if lid in server.logs],
                "open_logs": server.held(), "feed_key": str(feed_key_path()), "trip_names": _trip_names(),
                "version": _version()}))

        async def sessions(request):
            return JSONResponse(json_safe({"sessions": server.hub.session_list(),
                                           "status": [s.status() for s in server.hub.sessions.values()]}))

        async def logs(request):
            try:
                found = await asyncio.to_thread(list_logs, server.options.logs)
            except OSError as exc:
                return error(f"logs folder {server.options.logs}: {exc.strerror}", 500)
            return JSONResponse({"root": str(server.options.logs), "logs": found})

        async def open_log(request):
            check_post(request, "application/json")
            body = await json_body(request, "open")
            if "path" not in body:
                raise _BadRequest("open: expected a JSON body {\"path\": \"<file in the logs folder>\"}")
            try:
                return JSONResponse(json_safe(await asyncio.to_thread(server._open, body["path"])))
            except LogTooLarge as exc:
                return error(str(exc), 413)
            except LogError as exc:
                return error(str(exc))

        async def upload(request):
            check_post(request, "application/octet-stream")
            name = printable(Path(request.query_params.get("name", "uploaded log").replace("\0", "")).name, 255)
            name = name or "uploaded log"
            size = request.headers.get("content-length")
            if size is not None and size.isdigit() and int(size) > MAX_UPLOAD:
                return error(f"{name}: {int(size) / 2**20:.0f} MB is larger than the {MAX_UPLOAD // 2**20} MB a view "
                             "reads from a browser; put it in the logs folder instead", 413)
            data = await capped_body(request, MAX_UPLOAD)
            if data is None:
                return error(f"{name}: larger than the {MAX_UPLOAD // 2**20} MB a view reads from a browser", 413)
            try:
                log = await asyncio.to_thread(load_log_bytes, data, name, server.options.max_log_bytes)
                lid = server._keep(f"upload:{hashlib.sha1(data).hexdigest()}", log)
            except LogTooLarge as exc:
                return error(str(exc), 413)
            except LogError as exc:
                return error(str(exc))
            return JSONResponse(json_safe({"id": lid, **log.describe()}))

        async def data(request):
            log = server.logs.get(request.path_params["lid"])
            if log is None:
                return error("that log is no longer open in this view: open it again", 404)
            payload = await asyncio.to_thread(log.payload)
            return Response(payload, media_type="application/octet-stream", headers={"Cache-Control": "no-store"})

        async def file(request):
            log = server.logs.get(request.path_params["lid"])
            if log is None or log.path.startswith("/proc/"):
                return error("no file to download for that log (an upload is the browser's own file)", 404)
            if not Path(log.path).is_file():
                return error(f"{Path(log.path).name} is no longer on the disk (moved or deleted since it was opened)",
                             404)
            return FileResponse(log.path, filename=Path(log.path).name)

        async def stop(request):
            check_post(request, "application/json")
            body = await json_body(request, "stop")
            sid = body.get("session")
            if not isinstance(sid, str) or len(sid) > 64:
                raise _BadRequest("stop: expected a JSON body {\"session\": \"<id>\"}")
            client = request.client
            agent = printable(request.headers.get("user-agent", "no user agent"))
            by = f"page at {client.host}:{client.port}, {agent}" if client else f"page, {agent}"
            result = await server.hub.stop(sid, by)
            if not result["ok"]:
                server.say("error", result["message"])
            return JSONResponse(result, status_code=200 if result["ok"] else 409)

        async def download(request):
            s = server.hub.sessions.get(request.path_params["sid"])
            if s is None:
                return error("no such run in this view", 404)
            path = await asyncio.to_thread(_live_log_file, s)
            if path is None:
                return error(f"{s.hello.get('title', '?')}: its log file is not readable here (yet)", 404)
            return FileResponse(path, filename=path.name)

        async def ws(websocket):
            given = websocket.query_params.get("token", "")
            if not hmac.compare_digest(given.encode("utf-8", "replace"), server.token.encode()):
                server.say_limited("ws token", "warning", "refused a WebSocket without this view's token (not this "
                                   "view's page)")
                await websocket.close(code=1008)
                return
            await websocket.accept()
            q = server.hub.connect()
            await websocket.send_text(json.dumps(json_safe({"type": "sessions", "sessions": server.hub.session_list()})))

            async def pump():
                # one message to the page per PAGE_INTERVAL at most: the browser wakes twice a second, not at every
                # datagram (on a rig PC each wake-up of another process can delay the loop's)
                while True:
                    batch = [await q.get()]
                    while not q.empty():
                        batch.append(q.get_nowait())
                    for msg in _coalesce(batch):
                        await websocket.send_text(json.dumps(json_safe(msg), allow_nan=False))
                    await asyncio.sleep(PAGE_INTERVAL)

            sender = asyncio.create_task(pump())
            try:
                while True:
                    frame = await websocket.receive()
                    if frame["type"] == "websocket.disconnect":
                        break
                    text = frame.get("text")
                    if text is None:  # a binary frame: the page sends none
                        await websocket.close(code=1003, reason="text frames only")
                        break
                    try:
                        msg = json.loads(text) if len(text) <= MAX_JSON else None
                    except (ValueError, RecursionError):
                        msg = None
                    if not isinstance(msg, dict):
                        await websocket.close(code=1007, reason="expected a JSON object")
                        break
                    if msg.get("type") == "subscribe":
                        seconds = msg.get("seconds", 30)
                        seconds = float(seconds) if isinstance(seconds, (int, float)) and 0 < seconds <= 600 else 30.0
                        session = msg.get("session")  # a page's own message: anything but an id is no session
                        server.hub.put(q, server.hub.subscribe(q, session if isinstance(session, str) else None,
                                                               seconds))
            except (WebSocketDisconnect, RuntimeError):
                pass
            finally:
                sender.cancel()
                server.hub.disconnect(q)

        @contextlib.asynccontextmanager
        async def lifespan(app):
            await server.hub.start(server.feed_sock)
            yield
            await server.hub.close()

        routes = [
            Route("/", index), Route("/api/info", info), Route("/api/sessions", sessions), Route("/api/logs", logs),
            Route("/api/open", guarded(open_log), methods=["POST"]), Route("/api/upload", guarded(upload), methods=["POST"]),
            Route("/api/data/{lid}", data), Route("/api/file/{lid}", file),
            Route("/api/stop", guarded(stop), methods=["POST"]),
            Route("/api/download/{sid}", download), WebSocketRoute("/ws", ws),
            Mount("/static", StaticFiles(directory=str(STATIC)), name="static"),
        ]
        return RequestGuard(Starlette(routes=routes, lifespan=lifespan), server)

    # ------------------------------------------------------------------ running
    def run(self, ready: Callable[[str], None] | None = None) -> None:
        """Bind, serve until SIGINT/SIGTERM. ``ready(url)`` is called once the page can be loaded."""
        import uvicorn

        self.preload()
        try:  # the view is never time-critical, a loop on the same machine is: let the scheduler prefer the loop
            os.nice(10)
        except OSError:  # pragma: no cover - lowering one's own priority is always allowed on Linux
            pass
        self.cpus.start()
        http = bind_http(self.options.bind, self.options.port)
        self.port = http.getsockname()[1]
        self.feed_sock, self.hub.error = bind_feed(self.options.feed_port)
        if self.feed_sock is not None:
            self.options.feed_port = self.feed_sock.getsockname()[1]
        config = uvicorn.Config(self.app(), log_level="warning", ws="websockets-sansio", lifespan="on",
                                timeout_graceful_shutdown=2, access_log=False, ws_max_size=MAX_JSON,
                                server_header=False)
        userver = uvicorn.Server(config)
        host = self.options.bind if ":" not in self.options.bind else f"[{self.options.bind}]"
        url = f"http://{host}:{self.port}/"

        async def main() -> None:
            task = asyncio.create_task(userver.serve(sockets=[http]))
            while not userver.started and not task.done():
                await asyncio.sleep(0.02)
            if userver.started and ready is not None:
                ready(url)
            await task

        try:
            asyncio.run(main())
        finally:
            http.close()
            if self.feed_sock is not None:
                self.feed_sock.close()


def _coalesce(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Consecutive ``rows`` messages of one session as one (their series joined, the last status kept)."""
    out: list[dict[str, Any]] = []
    for msg in batch:
        prev = out[-1] if out else None
        if (prev is not None and msg.get("type") == "rows" and prev.get("type") == "rows"
                and prev["session"] == msg["session"] and prev["data"].keys() == msg["data"].keys()):
            for key, values in msg["data"].items():
                prev["data"][key].extend(values)
            prev["status"] = msg["status"]
        else:
            out.append({**msg, "data": {k: list(v) for k, v in msg["data"].items()}} if msg.get("type") == "rows" else msg)
    return out


def _live_log_file(s) -> Path | None:
    """The file behind a live run's download link: its Parquet result once written, else its log stream (only a
    pneuservo log: a feed datagram names the file)."""
    for f in (s.outcome or {}).get("files", []):
        p = Path(f)
        if p.suffix == ".parquet" and p.is_file():
            return p if is_log(p) else None
    stream = s.hello.get("stream")
    if isinstance(stream, str) and stream.endswith(".arrows"):
        p = Path(stream)
        if p.is_file() and is_log(p):
            return p
    return None


def _trip_names() -> dict[str, str]:
    """The log's ``trip`` codes and their names (the charts' trip markers)."""
    from ..rt.safety import TripReason

    return {str(int(r)): r.name.lower() for r in TripReason if r is not TripReason.NONE}


def _version() -> str:
    from .. import __version__

    return __version__
