"""Rules of the package layout that import-linter's contracts do not express (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pneuservo

ROOT = Path(pneuservo.__file__).parent


def _imports(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in ``path``, at any depth (inside functions too)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def test_only_the_command_line_imports_typer():
    """Commands live in pneuservo.cli; every other package exposes plain functions (one entry point, one error
    mapping)."""
    found = [f"{p.relative_to(ROOT)}:{line}" for p in sorted(ROOT.rglob("*.py")) if p.relative_to(ROOT).parts[0] != "cli"
             for line, module in _imports(p) if module == "typer" or module.startswith(("typer.", "click"))]
    assert found == []


def test_the_rule_sees_an_import_inside_a_function(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f():\n    import typer\n    from click import echo\n")
    assert [m for _, m in _imports(source)] == ["typer", "click"]
