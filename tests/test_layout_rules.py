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




def _private_imports(root: Path) -> set[tuple[str, str, str]]:
    """``(file, module, name)`` of every ``from module import _name`` in the package at ``root`` (pneuservo's
    layout) whose module is in another package than the file's. A package is the first part below pneuservo
    (the root modules, such as params and _jit, are one more); a private module (``from .. import _jit``) is
    not a private name."""

    def package(module: list[str]) -> str:
        return module[1] if len(module) > 1 and (root / module[1]).is_dir() else ""

    found = set()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        here = ["pneuservo", *rel.with_suffix("").parts]
        home = here[:-1]  # the package a relative import starts from (an __init__'s too)
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                target = home[: len(home) - node.level + 1] + (node.module.split(".") if node.module else [])
            else:
                target = (node.module or "").split(".")
            if target[0] != "pneuservo" or package(target) == package(here):
                continue
            folder = root.joinpath(*target[1:])
            for alias in node.names:
                is_module = (folder / f"{alias.name}.py").exists() or (folder / alias.name).is_dir()
                if alias.name.startswith("_") and not alias.name.startswith("__") and not is_module:
                    found.add((rel.as_posix(), ".".join(target), alias.name))
    return found


def test_no_private_name_is_imported_across_packages():
    """A package uses another's public names only (the runtime's simulated rig takes sim.closed_loop's read_sensors
    and apply_command); the known exceptions are listed above, and no other may appear."""
    assert _private_imports(ROOT) == set()


def test_the_private_import_rule_finds_one(tmp_path):
    (tmp_path / "sim").mkdir()
    (tmp_path / "rt").mkdir()
    (tmp_path / "sim" / "loop.py").write_text("def _step():\n    pass\n")
    (tmp_path / "rt" / "plant.py").write_text("from ..sim.loop import _step, public\nfrom . import _own\n")
    (tmp_path / "sim" / "block.py").write_text("from .loop import _step\n")  # the same package: allowed
    (tmp_path / "params.py").write_text("from .sim.loop import _step\n")  # a root module: another package
    assert _private_imports(tmp_path) == {("rt/plant.py", "pneuservo.sim.loop", "_step"),
                                          ("params.py", "pneuservo.sim.loop", "_step")}
