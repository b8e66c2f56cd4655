"""``pneuservo bench``: the speed, start-up and memory benchmarks against their targets; ``--only NAME``: one group
alone (real-time runtime, view, identification, tuning); ``--transfer DIR``: the documented chain on plants that are
not pneuservo's (:mod:`pneuservo.bench.transfer`); ``--readme FILE``: the README's speed table (the
``<!-- bench:speed:begin/end -->`` block of FILE) from this run, or with ``--from-json BENCH.json`` from a saved one."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import user_errors


@app.command("bench")
def bench(
    out: Annotated[Optional[Path], typer.Option("--out", help="JSON file for the measurements (default "
                                                "out/bench.json).")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="Tiny sizes: a smoke run in seconds (no cold start); not figures to quote.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing JSON file (and with --transfer-out the plants' folders there).")] = False,
    tuning: Annotated[bool, typer.Option("--tuning", help="Also measure what tuning buys: 400-trial studies on the "
                                         "paper's rig and on sampled rigs, robust mode, other rig sizes "
                                         "(about 10 minutes more).")] = False,
    only: Annotated[Optional[list[str]], typer.Option("--only", help="Only this group of figures (repeatable): "
                                                      "realtime, view, identify, tuning (with --tuning: what "
                                                      "tuning buys too) or fmi.")] = None,
    transfer: Annotated[Optional[Path], typer.Option("--transfer", help="Only the transfer benchmark: the documented "
                                                     "chain on each plant of this folder (chain.py and rig_*.py, e.g. "
                                                     "tests/transfer of a source checkout), full length (--quick: one "
                                                     "plant, short).")] = None,
    transfer_out: Annotated[Optional[Path], typer.Option("--transfer-out", help="With --transfer: keep each plant's "
                                                         "files in this folder (rig_<x>/; default: a temporary "
                                                         "folder, removed).")] = None,
    transfer_trials: Annotated[Optional[int], typer.Option("--transfer-trials", help="With --transfer: tune --trials "
                                                           "(default 400, tune's own; 16 with --quick).")] = None,
    readme: Annotated[Optional[Path], typer.Option("--readme", help="Also replace the <!-- bench:speed:begin/end --> "
                                                   "block of this Markdown file (the README's speed table) with "
                                                   "this run's headline figures (a full run: not with --quick, "
                                                   "--only or --transfer).")] = None,
    from_json: Annotated[Optional[Path], typer.Option("--from-json", help="Run nothing: read the measurements of "
                                                      "a saved full run (a --out file) and print them; with "
                                                      "--readme, write its speed table.")] = None,
) -> None:
    """Measure speed, start-up time and memory against the project's targets (table + JSON); with --transfer DIR,
    only the documented chain on the independent plants of DIR; --readme FILE: the README's speed table from this run
    (or, with --from-json, from a saved one) (docs/performance.md)."""
    with user_errors():
        from rich.console import Console
        from rich.markup import escape

        from ..bench import GROUPS, run_benchmarks, run_group_benchmarks, run_transfer_benchmarks
        from ..bench.report import README_TAG, SPEED_BLOCK, load_bench_json, render_speed_block
        from ..files import check_folder_writable, check_marked_blocks, check_writable, write_marked_blocks
        from ..params import ParameterError
        from ._common import whole_number

        if from_json is not None:
            for name, value in (("--out", out), ("--quick", quick), ("--tuning", tuning), ("--only", only),
                                ("--transfer", transfer), ("--transfer-out", transfer_out),
                                ("--transfer-trials", transfer_trials)):
                if value:
                    raise ParameterError(f"{name}: not with --from-json (which runs nothing)")
        if readme is not None:
            for name, value in (("--quick", quick), ("--only", only), ("--transfer", transfer)):
                if value:
                    raise ParameterError(f"--readme: the speed table needs a full run's figures; not with {name}")
            check_marked_blocks(readme, README_TAG, [SPEED_BLOCK])  # refuse before the run, not after
        if from_json is not None:
            report = load_bench_json(from_json)
            if readme is not None and report.quick:
                raise ParameterError(f"--from-json {from_json}: a --quick run; the speed table needs a full run's "
                                     "figures")
            Console(width=max(Console().width, 120)).print(report.table())
            if readme is not None:
                write_marked_blocks(readme, README_TAG, {SPEED_BLOCK: render_speed_block(report)})
                typer.echo(f"updated the bench:speed block of {readme}")
            return
        out = Path("out/bench.json") if out is None else out
        check_writable(out, force)
        check_folder_writable(out.parent)  # before minutes of benchmarks, not when the report is written
        for name in only or ():
            if name not in GROUPS:
                raise ParameterError(f"--only {name!r}: allowed values are {', '.join(map(repr, GROUPS))}")
        if only and tuning and "tuning" not in only:
            raise ParameterError("--tuning: with --only, it needs --only tuning (what tuning buys is a tuning figure)")
        if only and transfer is not None:
            raise ParameterError("--only: not with --transfer (which runs the transfer benchmark alone)")
        if transfer is None:
            for name, value in (("--transfer-out", transfer_out), ("--transfer-trials", transfer_trials)):
                if value is not None:
                    raise ParameterError(f"{name}: only with --transfer DIR")
        else:
            from ..bench.transfer import check_transfer_dir

            _, rigs = check_transfer_dir(transfer)
            if tuning:
                raise ParameterError("--tuning: not with --transfer (which runs the transfer benchmark alone)")
            if transfer_trials is not None:
                from .tune import MAX_TRIALS

                whole_number("--transfer-trials", transfer_trials, 1, MAX_TRIALS)  # tune --trials' own bound
            if transfer_out is not None:
                check_folder_writable(transfer_out, "--transfer-out")
                taken = [transfer_out / r.stem for r in rigs[: 1 if quick else None] if (transfer_out / r.stem).exists()]
                if taken and not force:
                    raise ParameterError(f"--transfer-out {transfer_out}: {taken[0]} already exists; pass --force to "
                                         "replace its files")
        console = Console(width=max(Console().width, 120))
        # plain progress lines, no spinner: a spinner's refresh thread would make the batch
        # benchmark spawn (not fork) its workers and time their start-up instead
        def say(name: str) -> None:
            console.print(f"[dim]… {escape(name)}[/]", highlight=False, soft_wrap=True)

        if transfer is not None:
            report = run_transfer_benchmarks(transfer, quick, say, transfer_out, transfer_trials)
        elif only:
            report = run_group_benchmarks(tuple(only), quick=quick, progress=say, tuning=tuning)
        else:
            report = run_benchmarks(quick=quick, tuning=tuning, progress=say)
        console.print(report.table())
        for note in report.machine.get("notes", []):
            console.print(f"[yellow]note:[/] {note}", highlight=False, soft_wrap=True)
        typer.echo(f"wrote {report.save_json(out, overwrite=force)}")
        if readme is not None:
            # only the block changes (the file was checked for it before the run); written whole or not at all
            write_marked_blocks(readme, README_TAG, {SPEED_BLOCK: render_speed_block(report)})
            typer.echo(f"updated the bench:speed block of {readme}")
