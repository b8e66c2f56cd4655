"""MkDocs hook of the documentation site (mkdocs.yml ``hooks``).

The guide pages in docs/ are also read on the repository's web view, so they link the repository's
files relatively (``../examples/own_loop.py``, ``../src/pneuservo/...``). Those files are not pages of
the site; this hook turns each such link into a link to the file in the repository (``repo_url``),
so that MkDocs' link validation (``validation.links.not_found: warn``, an error under ``--strict``)
is left to judge the links between pages only.
"""

from __future__ import annotations

import posixpath
import re

#: a Markdown inline link or image: ``[text](target)`` / ``![alt](target)``, target without spaces
_LINK = re.compile(r"(!?\[[^\]\n]*\]\()([^)\s]+)(\))")
_SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def _repository_target(target: str, page_path: str, repo_url: str, branch: str) -> str | None:
    """The repository URL of a relative link that leaves docs/, or None for a link that stays inside it."""
    if not target or target.startswith(("#", "/")) or _SCHEME.match(target):
        return None
    path, sep, fragment = target.partition("#")
    # page_path is relative to docs/; the repository path of the target, relative to the repository's root
    in_repo = posixpath.normpath(posixpath.join("docs", posixpath.dirname(page_path), path))
    if in_repo == "docs" or in_repo.startswith("docs/") or in_repo.startswith(".."):
        return None
    folder = path.endswith("/")
    kind, slash = ("tree", "/") if folder else ("blob", "")
    return f"{repo_url.rstrip('/')}/{kind}/{branch}/{in_repo}{slash}{sep}{fragment}"


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs' hook signature)
    repo_url = config.get("repo_url")
    if not repo_url:
        return markdown
    branch = config.get("extra", {}).get("repo_branch", "main")

    def replace(match: re.Match) -> str:
        url = _repository_target(match.group(2), page.file.src_uri, repo_url, branch)
        return match.group(0) if url is None else f"{match.group(1)}{url}{match.group(3)}"

    # fenced code is left alone: a link-like text in a code sample is not a link
    parts = re.split(r"(^```.*?^```[ \t]*$)", markdown, flags=re.M | re.S)
    return "".join(part if part.startswith("```") else _LINK.sub(replace, part) for part in parts)
