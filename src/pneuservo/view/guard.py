"""Who may reach ``pneuservo view``: the ASGI guard in front of every route and the WebSocket.

The ``Host`` header must name this view (:func:`allowed_hosts`: a DNS-rebinding page is
refused), an ``Origin`` header must be this view's, a browser's ``Sec-Fetch-Site`` must be
``same-origin`` (or ``none``) except for a navigation to the page, and, served on loopback, the
process at the other end must be this user's (:func:`peer_uid`). The token and content-type
rules of the state-changing endpoints are :mod:`pneuservo.view.server`'s.
"""

from __future__ import annotations

import ipaddress
import json
import os
import socket
from typing import Any

__all__ = ["RequestGuard", "is_loopback", "allowed_hosts", "peer_uid", "header", "printable"]


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def allowed_hosts(bind: str, port: int, extra: tuple[str, ...] = ()) -> frozenset[str]:
    """The ``Host`` header values this view answers (lower case): ``name:port`` for its address, ``localhost``,
    ``127.0.0.1``, ``[::1]``, and ``extra`` (``--allow-host``); bound to every address (``0.0.0.0``, ``::``), the
    machine's name and addresses too. Port 80 also without the port (browsers leave it out)."""
    names = {"localhost", "127.0.0.1", "::1", bind, *extra}
    if bind in ("0.0.0.0", "::", ""):
        names.discard(bind)
        host = socket.gethostname()
        names.update({host, socket.getfqdn()})
        try:
            names.update(info[4][0] for info in socket.getaddrinfo(host, None))
        except OSError:
            pass
    out = set()
    for n in names:
        n = n.strip().lower().strip("[]")
        if not n:
            continue
        h = f"[{n}]" if ":" in n else n
        out.add(f"{h}:{port}")
        if port == 80:
            out.add(h)
    return frozenset(out)


def header(scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k == name:
            return v.decode("latin-1")
    return None


def printable(text: str, limit: int = 200) -> str:
    """``text`` without control characters, at most ``limit`` characters (it goes to a terminal and a datagram)."""
    return "".join(c if c.isprintable() else "?" for c in text[:limit])


def peer_uid(client: tuple[str, int], server_port: int) -> int | None:
    """The user id of the local process at the other end of a loopback TCP connection from ``client`` to this view's
    ``server_port``, from the kernel's socket table (``/proc/net/tcp``, ``tcp6``); None when not found (not Linux,
    not loopback)."""
    want_local, want_remote = f":{client[1]:04X}", f":{server_port:04X}"
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as fh:
                next(fh, None)
                for line in fh:
                    f = line.split()
                    if len(f) > 7 and f[1].endswith(want_local) and f[2].endswith(want_remote) and f[3] == "01":
                        return int(f[7])
        except (OSError, ValueError):
            continue
    return None


class RequestGuard:
    """ASGI middleware in front of every route: Host, Origin and Sec-Fetch-Site checks; no traceback ever.

    Served on loopback, a connection from a process of another user of this machine is refused
    too (the kernel's socket table names the user at the other end: :func:`peer_uid`).

    A refused request is a 403 with one JSON line (a refused WebSocket is closed before it is
    accepted: the browser sees a failed handshake), said on the terminal at most every
    :data:`~pneuservo.view.server.REFUSED_SAY_EVERY` s per kind. An error inside a handler is one line on the terminal
    and a 500, never a traceback beside a running loop.
    """

    def __init__(self, app, server: Any):
        self.app = app
        self.server = server

    def refusal(self, scope) -> str:
        """Why this request is refused ("" when it is not)."""
        client, here = scope.get("client"), scope.get("server")
        if (client and here and not self.server.options.other_users and is_loopback(str(client[0]))
                and is_loopback(self.server.options.bind)):
            uid = peer_uid((str(client[0]), int(client[1])), int(here[1]))
            if uid is not None and hasattr(os, "geteuid") and uid != os.geteuid():
                return f"a process of another user (uid {uid}) of this machine"
        hosts = self.server.allowed_hosts()
        host = (header(scope, b"host") or "").strip().lower()
        if host not in hosts:
            return f"Host {host!r} is not this view's (DNS rebinding?)"
        origin = header(scope, b"origin")
        if origin is not None and origin.strip().lower().removeprefix("http://") not in hosts:
            return f"Origin {origin!r} is not this view's page"
        site = (header(scope, b"sec-fetch-site") or "").lower()
        if scope["type"] == "http" and site not in ("", "same-origin", "none"):
            navigation = (header(scope, b"sec-fetch-mode") or "") == "navigate" and scope["path"] == "/"
            if not (navigation and scope.get("method") == "GET"):
                return f"a request of another site (Sec-Fetch-Site {site})"
        return ""

    def say_once(self, kind: str, text: str) -> None:
        self.server.say_limited(kind, "warning", text)

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        why = self.refusal(scope)
        client = scope.get("client") or ("?", 0)
        if why:
            self.say_once(why.split(" ")[0], f"refused {scope.get('method', 'WebSocket')} {scope['path'][:100]} from "
                          f"{client[0]}: {why}")
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            body = json.dumps({"error": f"refused: {why}"}).encode()
            await send({"type": "http.response.start", "status": 403,
                        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
            await send({"type": "http.response.body", "body": body})
            return
        started = False

        async def tracked(message):
            nonlocal started
            if message["type"] in ("http.response.start", "websocket.accept", "websocket.close"):
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracked)
        except Exception as exc:  # one line, never a traceback beside a running loop
            self.server.say("error", f"{scope['path'][:100]}: internal error ({type(exc).__name__}: "
                            f"{printable(str(exc))})")
            if not started and scope["type"] == "http":
                body = json.dumps({"error": f"internal error ({type(exc).__name__})"}).encode()
                await send({"type": "http.response.start", "status": 500,
                            "headers": [(b"content-type", b"application/json")]})
                await send({"type": "http.response.body", "body": body})
