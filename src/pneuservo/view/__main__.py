"""``python -m pneuservo.view``: the view's command before (or besides) the ``pneuservo`` app wires it.

The same :func:`pneuservo.view.commands.view`, with the app's conventions: a user error is one
red line and exit code 2.
"""

from __future__ import annotations

import sys

import typer

from .commands import view


def main(argv: list[str] | None = None) -> int:
    from ..params import ParameterError

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command()(view)
    try:
        return app(args=argv, prog_name="python -m pneuservo.view", standalone_mode=False) or 0
    except ParameterError as exc:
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
