"""``pneuservo view [--port P] [--bind ADDR] [--allow-host NAME] [--allow-other-users] [--feed-port P] [--logs DIR]
[--avoid-cpus auto|none|N,..] [--max-log-mb N] [--max-held-mb N] [LOG ...]``: the browser view of running loops and
finished logs (:mod:`pneuservo.view`).

User errors raise :class:`~pneuservo.params.ParameterError` (one red line, exit code 2): a port in use, an address that is not this machine's, a log named on the
command line that is not a pneuservo log, a logs folder that is not a folder, a feed key file
other users may read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..view import DEFAULT_FEED_PORT, DEFAULT_PORT
from . import app
from ._common import with_user_errors

#: defaults of --max-log-mb and --max-held-mb (pneuservo.view.server.MAX_LOG_MB, MAX_HELD_MB; not imported here:
#: the server imports Starlette)
MAX_LOG_MB, MAX_HELD_MB = 1024, 2048

__all__ = ["view", "MAX_LOG_MB", "MAX_HELD_MB"]


def _say(level: str, text: str) -> None:
    from rich.console import Console
    from rich.markup import escape

    style = {"error": "bold red", "warning": "yellow", "info": "green"}.get(level, "")
    label = {"error": "error", "warning": "warning", "info": "view"}.get(level, level)
    Console(stderr=level != "info", highlight=False, soft_wrap=True).print(
        f"[{style}]{label}:[/] {escape(' '.join(text.split()))}")


def view(
    logs_to_open: Annotated[Optional[list[Path]], typer.Argument(
        metavar="[LOG]...", help="Logs to open for replay when the page loads (.parquet results, .arrows streams); "
        "two are overlaid.")] = None,
    port: Annotated[int, typer.Option("--port", help="HTTP port of the page (0: any free port, printed).")] = DEFAULT_PORT,
    bind: Annotated[str, typer.Option("--bind", help="Address to serve the page on. Default: this machine only; "
                                      "another address (0.0.0.0: every network) only when asked, with a warning.")]
    = "127.0.0.1",
    feed_port: Annotated[int, typer.Option("--feed-port", help="UDP port the runs' live feed comes to "
                                           "([io.feed] port of the runs; 0: any free port, printed).")]
    = DEFAULT_FEED_PORT,
    logs: Annotated[Optional[Path], typer.Option("--logs", help="Folder whose logs the page lists for replay "
                                                 "(default: the current folder).")] = None,
    avoid_cpus: Annotated[str, typer.Option("--avoid-cpus", help="CPUs the view keeps off: auto (those a run's loop "
                                            "is pinned to by its io.timing cpu setting, learnt from its feed), none, or CPU "
                                            "numbers such as 1 or 2,3.")] = "auto",
    allow_host: Annotated[Optional[list[str]], typer.Option("--allow-host", help="Another name the page may be reached "
                                                            "by (this machine's name on the network; repeatable). The "
                                                            "bound address and localhost always are.")] = None,
    max_log_mb: Annotated[int, typer.Option("--max-log-mb", help="The most one replayed log may take once decoded, "
                                            "MiB (read from its metadata before it is decoded).")] = MAX_LOG_MB,
    max_held_mb: Annotated[int, typer.Option("--max-held-mb", help="The most all logs held for replay may take "
                                             "together, MiB (the oldest are let go first).")] = MAX_HELD_MB,
    allow_other_users: Annotated[bool, typer.Option("--allow-other-users", help="Served on this machine only, also "
                                                    "answer the processes (browsers) of other users of it; by default "
                                                    "only this user's.")] = False,
) -> None:
    """Watch running loops and replay finished logs in a browser (live charts, status, Stop)."""
    from ..params import ParameterError

    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
        import websockets  # noqa: F401
    except ImportError as exc:
        raise ParameterError(f"pneuservo view needs {exc.name}: pip install 'pneuservo[view]'") from None
    from ..view.cpus import parse_avoid
    from ..view.server import ViewOptions, ViewServer, is_loopback

    for name, value in (("--port", port), ("--feed-port", feed_port)):
        if not 0 <= value <= 65535:
            raise ParameterError(f"{name} {value}: allowed range is [0, 65535]")
    root = (logs or Path.cwd()).resolve()
    if not root.is_dir():
        raise ParameterError(f"--logs {logs}: not a folder")
    preload = tuple(logs_to_open or ())
    if len(preload) > 2:
        raise ParameterError(f"{len(preload)} logs given: a view overlays at most two")
    avoid = parse_avoid(avoid_cpus)
    for name, value in (("--max-log-mb", max_log_mb), ("--max-held-mb", max_held_mb)):
        if not 1 <= value <= 1 << 20:
            raise ParameterError(f"{name} {value}: allowed range is [1, {1 << 20}]")
    if max_log_mb > max_held_mb:
        raise ParameterError(f"--max-log-mb {max_log_mb}: larger than --max-held-mb {max_held_mb}")
    hosts = tuple(allow_host or ())
    for h in hosts:
        if not h or len(h) > 253 or any(c in h for c in "/ \t\0@"):
            raise ParameterError(f"--allow-host {h!r}: expected a host name or address (no port, no scheme)")
    server = ViewServer(ViewOptions(bind=bind, port=port, feed_port=feed_port, logs=root, preload=preload,
                                    avoid_cpus=avoid, allow_hosts=hosts, max_log_bytes=max_log_mb << 20,
                                    max_held_bytes=max_held_mb << 20, other_users=allow_other_users), _say)
    def ready(url: str) -> None:
        if not is_loopback(bind):
            _say("warning", f"serving on {bind}, not only on this machine: anyone who can reach it on the network can "
                 "watch the runs and press Stop (the page shows this warning too)")
        if server.hub.error:
            _say("warning", server.hub.error)
        from ..rt.feed import feed_key_path

        feed = f"udp 127.0.0.1:{server.options.feed_port}" if not server.hub.error else "none"
        _say("info", f"pneuservo view on {url} (live feed: {feed}; logs: {root}; feed key: {feed_key_path()}); "
             "Ctrl-C ends it")

    server.run(ready)


app.command("view")(with_user_errors(view))
