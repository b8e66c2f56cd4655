"""Run the ``pneuservo`` command in this process, as a user's shell would (``pneuservo.cli.main``)."""

import contextlib
import io
import os
from dataclasses import dataclass


@dataclass
class CliResult:
    exit_code: int
    stdout: str
    stderr: str

    @property
    def output(self) -> str:
        return self.stdout + self.stderr


def run_cli(args, cwd=None, env=None) -> CliResult:
    """``pneuservo ARGS`` through :func:`pneuservo.cli.main`: exit code and what it printed.

    Unlike Typer's test runner, this goes through ``main``, which turns usage errors into
    the one-line form a user sees.
    """
    from pneuservo.cli import main

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    saved = {k: os.environ.get(k) for k in (env or {})}
    code = 0
    try:
        os.environ.update(env or {})
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main([str(a) for a in args])
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        os.chdir(old)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return CliResult(code, out.getvalue(), err.getvalue())
