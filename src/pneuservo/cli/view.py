"""``view``: the browser view of running loops and finished logs (:mod:`pneuservo.view`)."""

from __future__ import annotations

import functools

from ..view import commands as view_commands
from . import app
from ._common import user_errors


@app.command("view")
@functools.wraps(view_commands.view)
def view(*args, **kwargs):
    """Watch running loops and replay finished logs in a browser (live charts, status, Stop)."""
    with user_errors():
        return view_commands.view(*args, **kwargs)
