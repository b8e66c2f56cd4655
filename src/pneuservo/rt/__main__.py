"""``python -m pneuservo.rt``: the runtime's commands before (or besides) the ``pneuservo`` app wires them.

The same :mod:`pneuservo.rt.commands` functions, with the app's conventions: a user error is
one red line and exit code 2.
"""

from __future__ import annotations

import sys

import typer

from . import commands

app = typer.Typer(name="python -m pneuservo.rt", help="pneuservo's real-time runtime.", no_args_is_help=True,
                  pretty_exceptions_enable=False, add_completion=False)
app.command("run")(commands.run)
app.command("calibrate")(commands.calibrate)
app.add_typer(commands.hil_app, name="hil")


def main(argv: list[str] | None = None) -> int:
    from ..files import OutputExistsError
    from ..params import ParameterError

    try:
        return app(args=argv, standalone_mode=False) or 0
    except (ParameterError, OutputExistsError) as exc:
        from rich.console import Console
        from rich.markup import escape

        Console(stderr=True, highlight=False, soft_wrap=True).print(f"[bold red]error:[/] {escape(' '.join(str(exc).split()))}")
        return 2
    except typer.Exit as exc:
        return exc.exit_code
    except Exception as exc:  # click's usage errors
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):
            print(f"error: {exc.format_message()}", file=sys.stderr)
            return int(exc.exit_code)
        raise


if __name__ == "__main__":
    sys.exit(main())
