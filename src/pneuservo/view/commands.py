"""``pneuservo view [--port P] [--bind ADDR] [--feed-port P] [--logs DIR] [--avoid-cpus auto|none|N,..] [LOG ...]``, as a Typer command function.

User errors raise :class:`~pneuservo.params.ParameterError` (the app prints one red line and
exits with 2): a port in use, an address that is not this machine's, a log named on the
command line that is not a pneuservo log, a logs folder that is not a folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import DEFAULT_FEED_PORT, DEFAULT_PORT

__all__ = ["view"]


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
) -> None:
    """Watch running loops and replay finished logs in a browser (live charts, status, Stop)."""
    from ..params import ParameterError

    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
        import websockets  # noqa: F401
    except ImportError as exc:
        raise ParameterError(f"pneuservo view needs {exc.name}: pip install 'pneuservo[view]'") from None
    from .cpus import parse_avoid
    from .server import ViewOptions, ViewServer, is_loopback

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
    server = ViewServer(ViewOptions(bind=bind, port=port, feed_port=feed_port, logs=root, preload=preload,
                                    avoid_cpus=avoid), _say)
    def ready(url: str) -> None:
        if not is_loopback(bind):
            _say("warning", f"serving on {bind}, not only on this machine: anyone who can reach it on the network can "
                 "watch the runs and press Stop (the page shows this warning too)")
        if server.hub.error:
            _say("warning", server.hub.error)
        feed = f"udp 127.0.0.1:{server.options.feed_port}" if not server.hub.error else "none"
        _say("info", f"pneuservo view on {url} (live feed: {feed}; logs: {root}); Ctrl-C ends it")

    server.run(ready)
