"""The documentation site (mkdocs.yml) builds under --strict, and a broken link between pages fails it."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    any(importlib.util.find_spec(name) is None for name in ("mkdocs", "mkdocstrings", "mkdocstrings_handlers")),
    reason="mkdocs and mkdocstrings-python are not installed (extras `docs` and `test` of pyproject.toml)")


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config),
                           "--site-dir", str(site)], cwd=ROOT, capture_output=True, text=True, timeout=300)


def _hooks():
    spec = importlib.util.spec_from_file_location("docs_site_hooks", ROOT / "docs" / "_mkdocs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_site_builds_strictly_with_the_api_reference(tmp_path):
    site = tmp_path / "site"
    proc = _build(ROOT / "mkdocs.yml", site)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-3000:]
    # the API pages are generated from the docstrings: a documented public name of each package is there
    # (the run API on the reference's first page: "" is api/index.html)
    for page, name in (("", "runs.run"), ("", "sim.plan.prepare"), ("", "sim.plan.RunPlan"),
                       ("", "sim.execute.FinalState"), ("", "sim.instance.instantiate"),
                       ("control", "control.AdaptiveController"), ("control", "control.load_calibration"),
                       ("sim", "sim.logs.open_log"), ("sim", "sim.batch.BatchResult"), ("rt", "rt.session.RunReport"),
                       ("tuning", "tuning.study.run_study"), ("identify", "identify.read_log")):
        html = (site / "api" / page / "index.html").read_text(encoding="utf-8")
        assert f'id="pneuservo.{name}"' in html, name
        assert ":func:`" not in html and ":class:`" not in html, page  # Sphinx roles rewritten
    examples = re.sub(r"<[^>]+>", "", (site / "examples" / "index.html").read_text(encoding="utf-8"))
    assert examples.count("def main(") >= 2  # the scripts' code is included
    assert not (ROOT / "site").exists() or (ROOT / "site").resolve() != site.resolve()


def test_a_broken_link_between_pages_fails_the_strict_build(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "page.md").write_text("# Page\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text(f"INHERIT: {ROOT / 'mkdocs.yml'}\ndocs_dir: {docs}\nhooks: [{ROOT / 'docs/_mkdocs/hooks.py'}]\n"
                      "exclude_docs: ''\nnav: [index.md, page.md]\n")
    # a link to a repository file outside docs/ is not a page: it becomes a repository URL and passes
    (docs / "index.md").write_text("# Home\n\n[a page](page.md), [a script](../examples/own_loop.py)\n")
    ok = _build(config, tmp_path / "ok")
    assert ok.returncode == 0, ok.stderr[-3000:]
    html = (tmp_path / "ok" / "index.html").read_text(encoding="utf-8")
    assert "https://github.com/pneuservo/pneuservo/blob/main/examples/own_loop.py" in html
    (docs / "index.md").write_text("# Home\n\n[a page](page.md), [a page that is not there](missing.md)\n")
    broken = _build(config, tmp_path / "broken")
    assert broken.returncode != 0
    assert "missing.md" in broken.stderr


@pytest.mark.parametrize("page, target, expected", [
    ("tuning.md", "../examples/own_loop.py", "https://r/blob/main/examples/own_loop.py"),
    ("tuning.md", "../src/pneuservo/sim/run.py#L10", "https://r/blob/main/src/pneuservo/sim/run.py#L10"),
    ("api/sim.md", "../../tests/transfer/", "https://r/tree/main/tests/transfer/"),
    ("tuning.md", "identify.md#transport-delay", None),
    ("tuning.md", "images/view_live.png", None),
    ("api/sim.md", "../plant.md", None),
    ("tuning.md", "#a-heading", None),
    ("tuning.md", "https://example.org/x", None),
])
def test_links_that_leave_the_docs_folder_point_at_the_repository(page, target, expected):
    assert _hooks()._repository_target(target, page, "https://r/", "main") == expected


def test_sphinx_roles_read_as_inline_code():
    spec = importlib.util.spec_from_file_location("docs_site_roles", ROOT / "docs" / "_mkdocs" / "sphinx_roles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text = "See :func:`~pneuservo.sim.plan.prepare` and :class:`pneuservo.plant.RigParams`.\nQuick use::"
    assert module.markdown_docstring(text) == "See `prepare` and `pneuservo.plant.RigParams`.\nQuick use:"
    assert module.markdown_docstring(":py:meth:`shown <pneuservo.x.y>`") == "`shown`"
