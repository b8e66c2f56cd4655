"""The Numba cache: stale kernels of pneuservo's own are removed, and nothing process-wide changes."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pneuservo
from pneuservo import _numba_cache

ROOT = Path(pneuservo.__file__).parent


def test_kernel_free_modules_define_no_cached_kernel():
    # editing these must not invalidate the cache, so none of them may define a cached kernel
    # (bench.py compiles its drivers uncached, on purpose)
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if not _numba_cache._kernel_free(rel) or rel == "_numba_cache.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level > 0:
                assert node.module != "_jit" and not (node.module or "").endswith("._jit"), rel
            if isinstance(node, ast.keyword) and node.arg == "cache":
                assert not (isinstance(node.value, ast.Constant) and node.value.value is True), rel


def _python(code: str, env: dict) -> str:
    full = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    full.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=full).stdout


def test_import_changes_no_numba_setting():
    code = ("import os, numba; before = numba.config.CACHE_DIR; import pneuservo.sim.run; "
            "print(os.environ.get('NUMBA_CACHE_DIR', '<unset>'), repr(before), repr(numba.config.CACHE_DIR))")
    out = _python(code, {}).split()
    assert out[0] == "<unset>" and out[1] == out[2]


def test_stale_kernels_of_pneuservo_are_removed_and_nothing_else(tmp_path):
    cache = str(tmp_path / "cache")
    run = ("import numpy as np\nfrom pneuservo.plant import Rig, default_rig, rig_step\n"
           "rig = Rig(default_rig()); x = rig.initial_state(); rig.step(x, rig.inputs(6.0, 4.0))\n")
    _python(run, {"NUMBA_CACHE_DIR": cache})
    folders = [p for p in Path(cache).iterdir() if p.is_dir()]
    cached = sorted(str(f) for d in folders for f in d.glob("*.nbi"))
    assert cached, "the kernels were not cached"
    stamps = [d / _numba_cache.STAMP_NAME for d in folders]
    assert all(s.read_text().strip() == _numba_cache.source_hash() for s in stamps if s.exists())
    foreign = folders[0] / "someone_else.kernel-12.py311.nbi"
    foreign.write_text("not ours")
    for s in stamps:  # as if the sources had changed since these files were cached
        s.write_text("0000000000000000\n")
    _python("import pneuservo.plant", {"NUMBA_CACHE_DIR": cache})
    assert not [f for d in folders for f in d.glob("*.nbi") if f != foreign], "stale kernels were kept"
    assert foreign.exists(), "a file that is not pneuservo's was removed"
    assert all(s.read_text().strip() == _numba_cache.source_hash() for s in stamps)


def test_is_cached_tells_a_first_run_from_a_cached_one(tmp_path):
    # a kernel of a throw-away module: not cached before its first call in a fresh cache
    # folder, compiled in the calling process after it, cached for the next process, and
    # not cached again once its cache files are gone
    (tmp_path / "toy_kernel.py").write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}
    first = ("from pneuservo._numba_cache import is_cached\nimport toy_kernel\n"
             "print(is_cached(toy_kernel.f)); toy_kernel.f(1.0); print(is_cached(toy_kernel.f))\n")
    assert _python(first, env).split() == ["False", "True"]
    again = "from pneuservo._numba_cache import is_cached\nimport toy_kernel\nprint(is_cached(toy_kernel.f))\n"
    assert _python(again, env).split() == ["True"]
    for f in (tmp_path / "cache").rglob("toy_kernel*"):
        f.unlink()
    assert _python(again, env).split() == ["False"]
