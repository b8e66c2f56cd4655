"""``hil serve`` and ``hil check``: pneuservo's simulated rig behind UDP, and a check of any plant server against the
HIL protocol (:mod:`pneuservo.rt.hil`, :mod:`pneuservo.rt.hil_check`, docs/protocol.md).

* :func:`hil_serve` — ``pneuservo hil serve [--rig rig.toml] [--port P] [--mode lockstep|free]``;
* :func:`hil_check` — ``pneuservo hil check HOST:PORT [--rig rig.toml] [--mode M]``: the server against the
  protocol, rule by rule (exit 0 all passed, 1 one failed).
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import console, with_user_errors

__all__ = ["hil_app", "hil_serve", "hil_check"]


def hil_serve(
    rig: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file the plant starts from (default: "
                                                "the paper's rig).")] = None,
    port: Annotated[int, typer.Option("--port", help="UDP port (0: any free port, printed).")] = 47800,
    host: Annotated[str, typer.Option("--host", help="Address to listen on.")] = "127.0.0.1",
    mode: Annotated[str, typer.Option("--mode", help="lockstep (one period per command: deterministic) or "
                                      "free (the plant runs on its own clock).")] = "lockstep",
    watchdog: Annotated[Optional[int], typer.Option("--watchdog", help="Silent periods before the plant goes to "
                                                    "5 V (default 5 free-running, 200 lockstep; 1-100000).")] = None,
    fault: Annotated[Optional[list[str]], typer.Option("--fault", help="Fault rule kind@start[:count[:value]] "
                                                       "for every session (repeatable).")] = None,
    test_hooks: Annotated[bool, typer.Option("--test-hooks", help="Accept fault rules from clients (tests only).")] = False,
    once: Annotated[bool, typer.Option("--once", help="Exit after one session.")] = False,
    log_dir: Annotated[Optional[Path], typer.Option("--log-dir", help="Write a JSON summary of each session "
                                                    "there.")] = None,
    realtime: Annotated[bool, typer.Option("--rt", help="Free-running mode: apply the real-time settings.")] = False,
    feed: Annotated[bool, typer.Option("--feed/--no-feed", help="Send each session's plant side to pneuservo view "
                                       "(UDP on this machine, never waited for).")] = True,
    feed_port: Annotated[int, typer.Option("--feed-port", help="UDP port of pneuservo view's live feed.")] = 47801,
) -> None:
    """Serve pneuservo's simulated rig over UDP: the plant side of hardware-in-the-loop runs."""
    from ..params import ParameterError
    from ..plant import load_rig
    from ..rt.config import TimingConfig
    from ..rt.hil import MAX_WATCHDOG_PERIODS, HilServer

    if not 0 <= port <= 65535:
        raise ParameterError(f"--port {port}: allowed range is [0, 65535]")
    if not host.strip():
        raise ParameterError(f"--host {host!r}: expected an address to listen on (127.0.0.1: this machine only; "
                             "0.0.0.0: every interface)")
    if watchdog is not None and not 1 <= watchdog <= MAX_WATCHDOG_PERIODS:
        raise ParameterError(f"--watchdog {watchdog}: allowed range is [1, {MAX_WATCHDOG_PERIODS}] periods")
    if not 1 <= feed_port <= 65535:
        raise ParameterError(f"--feed-port {feed_port}: allowed range is [1, 65535]")
    if realtime and mode == "lockstep":
        raise ParameterError("--rt: applies to --mode free (a lockstep plant advances one period per command, "
                             "with no clock to pace)")
    rig_base = load_rig(rig) if rig is not None else None
    if log_dir is not None:  # now, not when the first session ends
        from ..files import check_folder_writable

        check_folder_writable(log_dir, "--log-dir")
    timing = TimingConfig(realtime=realtime) if realtime else None
    server = HilServer(rig_base, host, port, mode, watchdog, fault or (), test_hooks, log_dir=log_dir, timing=timing,
                       feed=("127.0.0.1", feed_port, 100.0) if feed else None)

    def stop(signum, frame) -> None:
        server.stop_requested = True

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.warm_up()
        print(f"pneuservo HIL plant server listening on udp://{server.host}:{server.port} "
              f"({server.mode}, watchdog {server.watchdog_periods} periods)", flush=True)
        sessions = server.serve(max_sessions=1 if once else None)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        server.close()
    for s in sessions:
        print(f"session {s['session']}: {s['scenario']}, {s['samples']} samples, ended: {s['end']}", flush=True)


def hil_check(
    address: Annotated[str, typer.Argument(help="The plant server to check, HOST:PORT (e.g. 127.0.0.1:47800).")],
    rig: Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file whose control_period the server must "
                                                "report (default: the paper's rig, 1 ms).")] = None,
    mode: Annotated[Optional[str], typer.Option("--mode", help="Require this mode: lockstep or free (default: the "
                                                "one the server's ACK names).")] = None,
    timeout: Annotated[float, typer.Option("--timeout", help="How long to wait for each answer, s (0.01-10).")] = 0.5,
    connect_timeout: Annotated[float, typer.Option("--connect-timeout", help="How long to wait for the first ACK, "
                                                   "s (0.1-600; a server may build its plant first).")] = 30.0,
) -> None:
    """Check a HIL plant server against the protocol (docs/protocol.md): one line per rule, passed or failed.
    Exit code 0 if every rule passed, 1 if one failed."""
    from rich.markup import escape
    from rich.table import Table

    from ..params import ParameterError
    from ..plant import default_rig, load_rig
    from ..rt.hil_check import NOT_REACHED, RULES, check_server, parse_address

    if mode is not None and mode not in ("lockstep", "free"):
        raise ParameterError(f"--mode {mode!r}: allowed values are 'lockstep', 'free'")
    if not 0.01 <= timeout <= 10.0:
        raise ParameterError(f"--timeout {timeout:g}: allowed range is [0.01, 10] s")
    if not 0.1 <= connect_timeout <= 600.0:
        raise ParameterError(f"--connect-timeout {connect_timeout:g}: allowed range is [0.1, 600] s")
    host, port = parse_address(address)
    period = (load_rig(rig) if rig is not None else default_rig()).control_period
    out = console()
    out.print(f"checking the HIL plant server at {escape(address)} against docs/protocol.md (version 1; control "
              f"period {period * 1e3:g} ms)")
    results = check_server(host, port, period, mode, timeout, connect_timeout)
    table = Table("rule", "result", "what was seen", title=None, show_lines=False)
    for r in results:
        verdict = ("[green]pass[/]" if r.passed else "[bold red]FAIL[/]" if r.passed is False else
                   "[dim]–[/]" if r.detail == NOT_REACHED else "[dim]n/a[/]")
        table.add_row(r.rule, verdict, escape(r.detail))
    out.print(table)
    failed = [r.rule for r in results if r.passed is False]
    passed = sum(1 for r in results if r.passed)
    if failed:
        console(stderr=True).print(f"[bold red]{len(failed)} of {len(RULES)} rules failed:[/] {', '.join(failed)}")
        raise typer.Exit(1)
    out.print(f"every rule passed ({passed} passed, {len(results) - passed} not applicable to this mode)")


hil_app = typer.Typer(help="Hardware in the loop: pneuservo's simulated rig behind UDP.", no_args_is_help=True)
hil_app.command("serve")(with_user_errors(hil_serve))
hil_app.command("check")(with_user_errors(hil_check))
app.add_typer(hil_app, name="hil")
