"""All benchmarks: a Rich table and a JSON file (same as ``pneuservo bench``).

Run: ``/tmp/venv/bin/python bench/bench_all.py [--quick] [--out bench/results.json]``.
Run the figures you quote on a quiet machine: the table records the load average.
"""

from __future__ import annotations

import argparse

from rich.console import Console

from pneuservo.bench import run_benchmarks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke run, no cold start)")
    ap.add_argument("--out", default="bench/results.json", help="JSON output file")
    ap.add_argument("--force", action="store_true", help="replace an existing JSON file")
    args = ap.parse_args()
    console = Console()
    report = run_benchmarks(quick=args.quick, progress=lambda name: console.print(f"[dim]… {name}[/]"))
    console.print(report.table())
    path = report.save_json(args.out, overwrite=args.force)
    console.print(f"wrote {path}")


if __name__ == "__main__":
    main()
