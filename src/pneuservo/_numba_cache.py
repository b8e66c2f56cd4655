"""Keep Numba's on-disk cache in step with the kernels' source.

``numba.njit(cache=True)`` invalidates a cached function only when *its own* source
file changes, not when a kernel it calls (in another module) does: after editing the
plant, the cached closed-loop kernel would keep the old physics. pneuservo therefore
keys its cache folder by a hash of all of its own source files, so any change to any
kernel starts a fresh cache. The folder is ``$NUMBA_CACHE_DIR/pneuservo-<hash>`` when
the user set ``NUMBA_CACHE_DIR``, else ``~/.cache/pneuservo/numba-<hash>``.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


#: modules (paths relative to the package) that define no kernel and no constant a kernel
#: reads: editing them must not recompile everything (tests/test_numba_cache.py checks
#: that none of them imports numba)
KERNEL_FREE = ("cli.py", "bench.py", "sim/batch.py", "experiments/")


def _kernel_free(rel: str) -> bool:
    return any(rel == k or (k.endswith("/") and rel.startswith(k)) for k in KERNEL_FREE)


def _source_hash(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if _kernel_free(path.relative_to(root).as_posix()):
            continue
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _prune(base: Path, keep: int) -> None:
    """Remove all but the ``keep`` most recently used cache folders of older sources."""
    import shutil

    try:
        folders = sorted((p for p in base.glob("numba-*") if p.is_dir()), key=lambda p: p.stat().st_mtime)
    except OSError:
        return
    for old in folders[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def configure() -> str:
    """Point Numba's cache at a folder keyed by the package's source hash; return it."""
    root = Path(__file__).resolve().parent
    digest = _source_hash(root)
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user and Path(user).name in (f"pneuservo-{digest}", f"numba-{digest}"):
        # already configured: a child process (worker pool, subprocess) inherited our setting
        user = str(Path(user).parent) if Path(user).name.startswith("pneuservo-") else None
    base = Path(user) if user else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "pneuservo"
    folder = str(base / (f"pneuservo-{digest}" if user else f"numba-{digest}"))
    os.environ["NUMBA_CACHE_DIR"] = folder
    if not user:
        _prune(base, keep=4)
    try:  # numba already imported: its config was read at import time
        import sys

        if "numba" in sys.modules:
            sys.modules["numba"].config.CACHE_DIR = folder
    except Exception:  # pragma: no cover - best effort only
        pass
    return folder
