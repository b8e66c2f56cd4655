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
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import errno
import hashlib
import ipaddress
import json
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..params import ParameterError
from ..rt.feed import json_safe
from . import DEFAULT_FEED_PORT, DEFAULT_PORT
from .cpus import CpuKeeper
from .feed import FeedHub
from .replay import LogData, LogError, list_logs, load_log, load_log_bytes, resolve_in

__all__ = ["ViewOptions", "ViewServer", "bind_http", "bind_feed", "is_loopback", "STATIC", "DEFAULT_PORT",
           "DEFAULT_FEED_PORT", "MAX_UPLOAD"]

STATIC = Path(__file__).resolve().parent / "static"
#: largest log a browser may upload, bytes (it is held in memory)
MAX_UPLOAD = 512 * 1024 * 1024
#: logs kept read in memory
OPEN_LOGS = 8
#: the shortest time between two messages to a page, s (rows in between are sent together): a page redraws twice a
#: second; at five times a second a headless Chromium on the rig PC took twice the CPU (docs/view.md)
PAGE_INTERVAL = 0.5


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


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


def _log_id(key: str) -> str:
    return hashlib.sha1(key.encode()).hexdigest()[:16]


class ViewServer:
    """The application and its state (the feed hub, the open logs).

    Parameters
    ----------
    options : ViewOptions
    say : callable
        ``say(level, text)``: a line on the terminal.
    """

    def __init__(self, options: ViewOptions, say: Callable[[str, str], None]):
        self.options = options
        self.say = say
        self.hub = FeedHub(say)
        self.cpus = CpuKeeper(options.avoid_cpus, say)
        self.hub.on_hello = self.cpus.hello
        self.logs: collections.OrderedDict[str, LogData] = collections.OrderedDict()
        self.preloaded: list[str] = []
        self.feed_sock: socket.socket | None = None
        self.warning = ""
        self.port = options.port
        if not is_loopback(options.bind):
            self.warning = (f"This view is served on {options.bind}, not only on this machine: anyone who can reach "
                            "it can watch the runs and press Stop.")

    # ------------------------------------------------------------------ logs
    def _keep(self, key: str, data: LogData) -> str:
        lid = _log_id(key)
        self.logs[lid] = data
        self.logs.move_to_end(lid)
        while len(self.logs) > OPEN_LOGS + len(self.preloaded):
            self.logs.popitem(last=False)
        return lid

    def preload(self) -> None:
        """Read the logs named on the command line (a bad one is the user's error: ParameterError)."""
        for p in self.options.preload:
            try:
                data = load_log(p, name=str(p))
            except LogError as exc:
                raise ParameterError(str(exc)) from None
            lid = self._keep(f"preload:{Path(p).resolve()}", data)
            self.preloaded.append(lid)

    def _open(self, relative: str) -> dict[str, Any]:
        root = self.options.logs
        path = resolve_in(root, relative)
        stat = path.stat() if path.exists() else None
        key = f"file:{path}:{stat.st_mtime_ns if stat else 0}:{stat.st_size if stat else 0}"
        lid = _log_id(key)
        if lid not in self.logs:
            self._keep(key, load_log(path, name=relative))
        return {"id": lid, **self.logs[lid].describe()}

    # ------------------------------------------------------------------ the app
    def app(self):
        from starlette.applications import Starlette
        from starlette.responses import FileResponse, JSONResponse, Response
        from starlette.routing import Mount, Route, WebSocketRoute
        from starlette.staticfiles import StaticFiles
        from starlette.websockets import WebSocketDisconnect

        server = self

        def error(message: str, status: int = 400) -> JSONResponse:
            server.say("error", message)
            return JSONResponse({"error": message}, status_code=status)

        async def index(request):
            return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

        async def info(request):
            return JSONResponse(json_safe({
                "bind": server.options.bind, "port": server.port, "feed_port": server.options.feed_port,
                "feed_error": server.hub.error, "warning": server.warning, "logs_root": str(server.options.logs),
                "preload": [{"id": lid, **server.logs[lid].describe()} for lid in server.preloaded if lid in server.logs],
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
            try:
                body = await request.json()
                relative = str(body["path"])
            except (ValueError, KeyError, TypeError):
                return error("open: expected a JSON body {\"path\": \"<file in the logs folder>\"}")
            try:
                return JSONResponse(json_safe(await asyncio.to_thread(server._open, relative)))
            except LogError as exc:
                return error(str(exc))

        async def upload(request):
            name = Path(request.query_params.get("name", "uploaded log")).name or "uploaded log"
            size = request.headers.get("content-length")
            if size is not None and size.isdigit() and int(size) > MAX_UPLOAD:
                return error(f"{name}: {int(size) / 2**20:.0f} MB is larger than the {MAX_UPLOAD // 2**20} MB a view "
                             "reads from a browser; put it in the logs folder instead", 413)
            chunks, total = [], 0
            async for chunk in request.stream():
                total += len(chunk)
                if total > MAX_UPLOAD:
                    return error(f"{name}: larger than the {MAX_UPLOAD // 2**20} MB a view reads from a browser", 413)
                chunks.append(chunk)
            data = b"".join(chunks)
            try:
                log = await asyncio.to_thread(load_log_bytes, data, name)
            except LogError as exc:
                return error(str(exc))
            lid = server._keep(f"upload:{hashlib.sha1(data).hexdigest()}", log)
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
            try:
                body = await request.json()
                sid = str(body["session"])
            except (ValueError, KeyError, TypeError):
                return error("stop: expected a JSON body {\"session\": \"<id>\"}")
            client = request.client
            result = await server.hub.stop(sid, f"page at {client.host}" if client else "page")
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
                    msg = await websocket.receive_json()
                    if isinstance(msg, dict) and msg.get("type") == "subscribe":
                        seconds = msg.get("seconds", 30)
                        seconds = float(seconds) if isinstance(seconds, (int, float)) and 0 < seconds <= 600 else 30.0
                        session = msg.get("session")  # a page's own message: anything but an id is no session
                        server.hub.put(q, server.hub.subscribe(q, session if isinstance(session, str) else None,
                                                               seconds))
            except (WebSocketDisconnect, RuntimeError, ValueError):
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
            Route("/api/open", open_log, methods=["POST"]), Route("/api/upload", upload, methods=["POST"]),
            Route("/api/data/{lid}", data), Route("/api/file/{lid}", file), Route("/api/stop", stop, methods=["POST"]),
            Route("/api/download/{sid}", download), WebSocketRoute("/ws", ws),
            Mount("/static", StaticFiles(directory=str(STATIC)), name="static"),
        ]
        return Starlette(routes=routes, lifespan=lifespan)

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
                                timeout_graceful_shutdown=2, access_log=False)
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
    """The file behind a live run's download link: its Parquet result once written, else its log stream."""
    for f in (s.outcome or {}).get("files", []):
        p = Path(f)
        if p.suffix == ".parquet" and p.is_file():
            return p if _is_pneuservo_file(p) else None
    stream = s.hello.get("stream")
    if isinstance(stream, str) and stream.endswith(".arrows"):
        p = Path(stream)
        if p.is_file() and _is_pneuservo_file(p):
            return p
    return None


def _is_pneuservo_file(p: Path) -> bool:
    """The file is a pneuservo log (a feed datagram names the file: only such files are served)."""
    try:
        import pyarrow as pa
        import pyarrow.ipc as ipc
        import pyarrow.parquet as pq

        from ..rt.drain import META_KEY

        if p.suffix == ".parquet":
            return b"pneuservo" in (pq.read_schema(p).metadata or {})
        with open(p, "rb") as fh:
            return META_KEY in (ipc.open_stream(fh).schema.metadata or {})
    except (OSError, pa.ArrowInvalid, ValueError):
        return False


def _version() -> str:
    from .. import __version__

    return __version__
