"""``pneuservo bench``: the speed, start-up and memory benchmarks against their targets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import user_errors


@app.command("bench")
def bench(
    out: Annotated[Path, typer.Option("--out", help="JSON file for the measurements.")] = Path("out/bench.json"),
    quick: Annotated[bool, typer.Option("--quick", help="Tiny sizes: a smoke run in seconds (no cold start); not figures to quote.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing JSON file.")] = False,
    tuning: Annotated[bool, typer.Option("--tuning", help="Also measure what tuning buys: 400-trial studies on the "
                                         "paper's rig and on sampled rigs, robust mode, other rig sizes "
                                         "(about 10 minutes more).")] = False,
) -> None:
    """Measure speed, start-up time and memory against the project's targets (table + JSON)."""
    with user_errors():
        from rich.console import Console

        from ..bench import run_benchmarks
        from ..files import check_writable

        check_writable(out, force)
        console = Console(width=max(Console().width, 120))
        # plain progress lines, no spinner: a spinner's refresh thread would make the batch
        # benchmark spawn (not fork) its workers and time their start-up instead
        report = run_benchmarks(quick=quick, tuning=tuning, progress=lambda name: console.print(f"[dim]… {name}[/]"))
        console.print(report.table())
        for note in report.machine.get("notes", []):
            console.print(f"[yellow]note:[/] {note}", highlight=False, soft_wrap=True)
        typer.echo(f"wrote {report.save_json(out, overwrite=force)}")
