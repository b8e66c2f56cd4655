"""``run``, ``hil serve`` and ``hil check``: the controller on a rig, or on the simulated rig behind UDP (:mod:`pneuservo.rt`)."""

from __future__ import annotations

import functools

import typer

from ..rt import commands as rt
from . import app
from ._common import user_errors


def _with_user_errors(fn):
    """The runtime's command with the CLI's one-line user errors (exit code 2)."""

    @functools.wraps(fn)
    def command(*args, **kwargs):
        with user_errors():
            return fn(*args, **kwargs)

    return command


app.command("run")(_with_user_errors(rt.run))
hil_app = typer.Typer(help="Hardware in the loop: pneuservo's simulated rig behind UDP.", no_args_is_help=True)
hil_app.command("serve")(_with_user_errors(rt.hil_serve))
hil_app.command("check")(_with_user_errors(rt.hil_check))
app.add_typer(hil_app, name="hil")
