"""Griffe extension of the documentation site: docstrings written with Sphinx roles, read as Markdown.

The package's docstrings use numpy-style sections and Sphinx cross-reference roles
(``:func:`~pneuservo.sim.plan.prepare```, ``:class:`RigParams```) and reStructuredText
literals (````x````, a paragraph ending in ``::`` before an indented block). mkdocstrings renders
Markdown, where a role would show as its raw text; this extension rewrites each role as inline
code with the name the role displays (the last component after ``~``, the whole path otherwise),
and ``text::`` as ``text:``, before the docstrings are parsed.
"""

from __future__ import annotations

import re

import griffe

#: ``:role:`target``` or ``:domain:role:`target```, e.g. :func:, :class:, :mod:, :py:meth:
_ROLE = re.compile(r":(?:[a-z]+:)?[a-z]+:`(~?)([^`<]+?)(?:\s*<([^`>]+)>)?`")
_LITERAL_BLOCK = re.compile(r"(\S)::[ \t]*$", re.M)


def _role(match: re.Match) -> str:
    tilde, text, target = match.groups()
    if target:  # :func:`shown text <pneuservo.x.y>`
        return f"`{text.strip()}`"
    name = text.strip()
    return f"`{name.rsplit('.', 1)[-1] if tilde else name}`"


def markdown_docstring(text: str) -> str:
    """``text`` with its Sphinx roles as inline code and its ``::`` literal-block markers as ``:``."""
    return _LITERAL_BLOCK.sub(r"\1:", _ROLE.sub(_role, text))


class SphinxRoles(griffe.Extension):
    """Rewrites every docstring of the loaded objects with :func:`markdown_docstring`."""

    def _rewrite(self, obj) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_docstring(obj.docstring.value)

    def on_instance(self, *, obj, **kwargs) -> None:  # griffe ≥ 1.0: every object loaded
        self._rewrite(obj)
