"""What the commands share: one-line user errors, checked numbers, progress bars, the rig option, the learned
calibration's files."""

from __future__ import annotations

import contextlib
import errno
import functools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

__all__ = ["EXIT_USER_ERROR", "EXIT_FAILURE", "print_error", "console", "user_errors", "with_user_errors", "number",
           "whole_number", "progress", "load_rig_option", "RigOption", "ForceOption", "GainsOption", "load_gains_option",
           "starting_label", "COMPILING", "write_learned_calibration", "record_written",
           "keep_written_records"]

#: Exit code of a user error (bad input), as opposed to 1 for a failure.
EXIT_USER_ERROR = 2
#: Exit code of a failure of the machine (a full disk) reported in one line.
EXIT_FAILURE = 1
#: the errors of a disk that cannot take a file: no space, over quota, read-only, I/O error
_DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO)

RigOption = Annotated[Optional[Path], typer.Option("--rig", help="Rig TOML file (partial files override the default rig). Default: the paper's rig.")]
ForceOption = Annotated[bool, typer.Option("--force", help="Replace existing output files.")]
GainsOption = Annotated[Optional[Path], typer.Option("--gains", help="Gains file from `pneuservo tune` (gains.toml): the runs of its controller use those gains.")]


def print_error(message: str) -> None:
    """``error: <message>`` in red on stderr, on one line (the message's own newlines are joined)."""
    from rich.console import Console
    from rich.markup import escape

    one_line = " ".join(str(message).split())
    Console(stderr=True, highlight=False, soft_wrap=True).print(f"[bold red]error:[/] {escape(one_line)}", markup=True)


def console(stderr: bool = False):
    """A Rich console on stdout (or stderr) that neither highlights nor wraps."""
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True)


def check_calibration_read(calibration: Any, scenario: Any) -> None:
    """Refuse ``--calibration`` for a scenario whose controller reads none: the baselines learn no deadband
    (``pid_deadband`` inverts the overlaps of its own gains), so the file would be ignored."""
    from ..params import ParameterError
    from ..sim.scenario import ControllerKind

    if calibration is not None and scenario.controller is not ControllerKind.APC:
        raise ParameterError(f"--calibration {calibration}: the {scenario.controller.value} controller reads no "
                             "deadband calibration (the paper's controller, apc, does); leave --calibration out")


_NAME_MAX, _PATH_MAX = 255, 4096  # Linux's NAME_MAX and PATH_MAX, bytes


def _shortened(path: Any, keep: int = 60) -> str:
    """``path`` as text, its middle elided when it is longer than ``keep`` characters (a message stays readable)."""
    text = str(path)
    return text if len(text) <= keep else f"{text[:keep // 2]}…{text[-keep // 2:]} ({len(text)} characters)"


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Turn the user's mistakes into one red line and exit code 2 (no traceback).

    Parameter and file errors (:class:`~pneuservo.params.ParameterError`, which includes a
    run whose simulated state became non-finite, :class:`~pneuservo.files.OutputExistsError`,
    a missing or unreadable file) are the user's to fix.
    """
    from ..files import REPLACE_HINT, OutputExistsError
    from ..params import ParameterError

    try:
        yield
    except (ParameterError, OutputExistsError) as exc:
        _discard_records_of_refused_command()
        print_error(str(exc).replace(REPLACE_HINT, "give --force to replace it"))  # the library's words, the CLI's option
        raise typer.Exit(EXIT_USER_ERROR) from None
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        _discard_records_of_refused_command()
        print_error(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc))
        raise typer.Exit(EXIT_USER_ERROR) from None
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:  # a path the user gave: a name longer than the file system allows
            _discard_records_of_refused_command()
            print_error(f"{_shortened(exc.filename)}: {exc.strerror} (the file system allows names of at most "
                        f"{_NAME_MAX} bytes, paths of at most {_PATH_MAX})")
            raise typer.Exit(EXIT_USER_ERROR) from None
        if exc.errno not in _DISK_ERRORS:
            raise
        # a full or read-only disk: not the user's input, but one line, not a traceback
        print_error(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc))
        raise typer.Exit(EXIT_FAILURE) from None
    finally:
        keep_written_records()


#: files a command wrote only to record its own options (``--plant``'s ``OUT/plant_io.toml``), with the
#: folders made for them, deepest first: removed again if the command is refused (exit 2), so a refused
#: command leaves nothing behind
_RECORDS_OF_THIS_COMMAND: list[tuple[Path, list[Path]]] = []


def record_written(path: Path, made_folders: list[Path]) -> None:
    """``path`` (and the ``made_folders`` it needed, deepest first) was written by this command to record its
    options: :func:`user_errors` removes them if the command is then refused."""
    _RECORDS_OF_THIS_COMMAND.append((Path(path), list(made_folders)))


def keep_written_records() -> None:
    """The records written so far stay whatever happens next (the plant they name has been driven)."""
    _RECORDS_OF_THIS_COMMAND.clear()


def _discard_records_of_refused_command() -> None:
    """Remove the records of :func:`record_written` (a folder only if it is empty)."""
    from ..files import remove_empty_folders

    for path, folders in reversed(_RECORDS_OF_THIS_COMMAND):
        path.unlink(missing_ok=True)
        remove_empty_folders(folders)
    _RECORDS_OF_THIS_COMMAND.clear()


def with_user_errors(fn):
    """``fn`` (a command function) with :func:`user_errors` around its body."""

    @functools.wraps(fn)
    def command(*args, **kwargs):
        with user_errors():
            return fn(*args, **kwargs)

    return command


def number(option: str, value: float, lo: float, hi: float, unit: str, *, lo_open: bool = False) -> float:
    """``value`` if it is a finite number in [lo, hi] (``(lo, hi]`` with ``lo_open``), else a ParameterError.

    Typer's own range checks would print a usage box and say nothing of NaN.
    """
    from ..params import ParameterError

    left = "(" if lo_open else "["
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        raise ParameterError(f"{option} = {value!r} {unit}: must be a finite number in {left}{lo:g}, {hi:g}]")
    return float(value)


def whole_number(option: str, value: int, lo: int, hi: int | None = None) -> int:
    """``value`` if ``lo <= value <= hi``, else a ParameterError naming the option and the range."""
    from ..params import ParameterError

    if value < lo or (hi is not None and value > hi):
        upper = "" if hi is None else f", at most {hi}"
        raise ParameterError(f"{option} = {value!r}: must be a whole number of at least {lo}{upper}")
    return int(value)


#: what a progress bar's label says while a first run compiles the kernels
COMPILING = "compiling kernels (first run only)"


def starting_label(label: str, controllers: Any = None, batch: bool = False) -> str:
    """``label`` for a progress bar that has not moved yet: when the kernels of ``controllers``
    (controller names; None: all) must compile first, it says so (several seconds before the
    bar moves; ``batch``: the vectorised batch kernels, which a first batch compiles even after
    single runs)."""
    from ..sim.run import kernel_kind

    if batch:
        from ..sim.block import kernels_compiled
    else:
        from ..sim.closed_loop import kernels_compiled
    kinds = None if controllers is None else {kernel_kind(c) for c in controllers}
    return label if kernels_compiled(kinds) else f"{label} · {COMPILING}"


@contextlib.contextmanager
def progress(total: int, label: str, controllers: Any = None) -> Iterator[Any]:
    """A Rich progress bar over control samples; yields ``advance(label, n)``. Until the first
    advance the label says whether the kernels of ``controllers`` (names; None: all) compile
    first (:func:`starting_label`)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), transient=False) as bar:
        task = bar.add_task(starting_label(label, controllers), total=total)

        def advance(what: str, n: int) -> None:
            bar.update(task, advance=n, description=what)

        yield advance


def load_rig_option(file: Optional[Path]):
    """The rig of a ``--rig FILE`` option (the default rig without one)."""
    from ..plant.rig_params import default_rig, load_rig

    return default_rig() if file is None else load_rig(file)


def load_gains_option(file: Optional[Path]):
    """The :class:`~pneuservo.control.gains_file.GainsFile` of a ``--gains FILE`` option (None without one)."""
    from ..control.gains_file import load_gains

    return None if file is None else load_gains(file)


def write_learned_calibration(cal, problems: list[str], out: Path, force: bool, accept_unconverged: bool) -> None:
    """Write a learned calibration (:func:`pneuservo.rt.calibration_files.save_learned_calibration`) and say so; one
    that did not converge ends the command with a red line and exit code 4 (its values went to STEM.rejected.toml)."""
    from rich.markup import escape

    from ..rt.calibration_files import CalibrationRejected, save_learned_calibration

    try:
        saved = save_learned_calibration(cal, problems, out, force, accept_unconverged)
    except CalibrationRejected as exc:
        console().print(f"wrote {escape(str(exc.rejected))} (the learned values, not for use)")
        console(stderr=True).print(f"[bold red]error:[/] {escape(str(exc))}")
        raise typer.Exit(exc.exit_code) from None
    console().print(f"wrote {escape(str(saved.path))}")
    if saved.warning:
        console(stderr=True).print(f"[bold yellow]warning:[/] {escape(saved.warning)}")
