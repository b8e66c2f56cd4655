"""The ``pneuservo`` command: a thin Typer app, one library call per command.

Heavy modules (NumPy, Numba kernels, Matplotlib) are imported inside the commands so
that ``pneuservo --help`` and ``--version`` start fast. Every user error — a bad option,
a bad parameter, a bad file, an existing output — prints one red line naming the field
and the allowed range and exits with code 2 (:func:`main`); a failure exits with 1.

Commands live in one module per group: :mod:`~pneuservo.cli.plant` (``rig show``,
``openloop``), :mod:`~pneuservo.cli.experiments` (``scenarios``, ``simulate``,
``calibrate``, ``reproduce``, ``robustness``), :mod:`~pneuservo.cli.bench` (``bench``),
:mod:`~pneuservo.cli.rt` (``run``, ``calibrate --io``: the real-time runtime),
:mod:`~pneuservo.cli.hil` (``hil serve``, ``hil check``), :mod:`~pneuservo.cli.tune`
(``tune``: gains for the user's rig), :mod:`~pneuservo.cli.view` (``view``: the live browser view), :mod:`~pneuservo.cli.identify` (``identify``,
``excitation``: a rig model fitted to the user's logs).
"""

from __future__ import annotations

import sys
from typing import Annotated, Sequence

import typer

from .. import __version__
from ._common import EXIT_USER_ERROR, print_error

app = typer.Typer(
    name="pneuservo",
    help="Adaptive control of pneumatic servo actuators: rig physics, controller, experiments.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
rig_app = typer.Typer(help="Rig parameters (the simulated hardware).", no_args_is_help=True)
app.add_typer(rig_app, name="rig")

__all__ = ["app", "main", "EXIT_USER_ERROR"]


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"pneuservo {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version_callback, is_eager=True, help="Show the version and exit.")
    ] = False,
) -> None:
    """Adaptive control of pneumatic servo actuators."""


from . import bench as _bench  # noqa: E402,F401 - registers its commands on app
from . import experiments as _experiments  # noqa: E402,F401
from . import fmu as _fmu  # noqa: E402,F401
from . import hil as _hil  # noqa: E402,F401
from . import identify as _identify  # noqa: E402,F401
from . import plant as _plant  # noqa: E402,F401
from . import rt as _rt  # noqa: E402,F401
from . import tune as _tune  # noqa: E402,F401
from . import view as _view  # noqa: E402,F401


def _click_exception_types() -> tuple[type, type, type]:
    """Click's ClickException, UsageError and Abort as Typer uses them (Typer vendors its own Click)."""
    mro = typer.BadParameter.__mro__
    click_exc = next(c for c in mro if c.__name__ == "ClickException")
    usage = next(c for c in mro if c.__name__ == "UsageError")
    return click_exc, usage, typer.Abort


def _takes_a_path(param) -> bool:
    """Whether a command's option or argument takes a path (``Path``, ``Optional[Path]``, ``list[Path]``)."""
    import pathlib
    import typing

    descriptor = getattr(param, "type_descriptor", None)
    if descriptor is None:  # a Typer without type descriptors: Click's own Path type
        return type(getattr(param, "type", None)).__name__ == "Path"
    annotation = descriptor.annotation
    return annotation is pathlib.Path or pathlib.Path in typing.get_args(annotation)


def _empty_path_option(args: list[str]) -> str | None:
    """The first path option of the command ``args`` call that is given an empty value (``--out ''``,
    ``--out=``), or None. An empty path would be read as ``.``: a script whose variable is unset would
    write into the current folder, so it is refused. Only looked for when an argument is empty."""
    if not any(a == "" or (a.startswith("--") and a.endswith("=")) for a in args):
        return None
    node, i = typer.main.get_command(app), 0
    while i < len(args) and args[i] in getattr(node, "commands", {}):
        node, i = node.commands[args[i]], i + 1
    paths = {name for p in getattr(node, "params", ())
             if getattr(p, "param_type_name", "option") == "option" and _takes_a_path(p) for name in p.opts}
    for j in range(i, len(args)):
        if args[j] == "--":  # what follows is positional
            break
        name, eq, value = args[j].partition("=")
        if eq and name in paths and value == "":
            return name
        if not eq and args[j] in paths and j + 1 < len(args) and args[j + 1] == "":
            return args[j]
    return None


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: run the app; usage errors become one line and exit code 2.

    Click would print a usage box for a bad option (``--u1 abc``, an unknown option);
    here every user error looks the same: ``error: <what>``, exit code 2.
    """
    click_exc, usage_error, abort = _click_exception_types()
    args = list(sys.argv[1:] if argv is None else argv)
    empty = _empty_path_option(args)
    if empty is not None:
        print_error(f"{empty}: an empty path (it would be read as the current folder): give a file or folder name")
        raise SystemExit(EXIT_USER_ERROR)
    try:
        code = app(args=args, prog_name="pneuservo", standalone_mode=False)
    except usage_error as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # `pneuservo` or `pneuservo rig` alone: help was shown
            raise SystemExit(EXIT_USER_ERROR) from None
        hint = f" (see `pneuservo {exc.ctx.command_path.split(' ', 1)[1]} --help`)" if exc.ctx and " " in exc.ctx.command_path else ""
        print_error(exc.format_message() + hint)
        raise SystemExit(EXIT_USER_ERROR) from None
    except click_exc as exc:
        print_error(exc.format_message())
        raise SystemExit(exc.exit_code) from None
    except (abort, KeyboardInterrupt):
        print_error("interrupted")
        raise SystemExit(130) from None
    raise SystemExit(code or 0)


if __name__ == "__main__":  # pragma: no cover
    main()
