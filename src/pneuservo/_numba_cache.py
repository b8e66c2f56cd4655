"""Keep Numba's on-disk cache of pneuservo's kernels in step with their source.

``numba.njit(cache=True)`` invalidates a cached function only when *its own* source file
changes, not when a kernel it calls (in another module) does: after an edit of the plant,
the cached closed-loop kernel would keep the old physics. :func:`remove_stale` therefore
keeps, beside each folder's cache files, a stamp with a hash of all of pneuservo's kernel
sources; when the hash changes it deletes that folder's ``*.nbi`` / ``*.nbc`` files of
pneuservo's own modules, and nothing else. Where the cache lives is Numba's decision
(``__pycache__`` beside each module, or ``NUMBA_CACHE_DIR``, or the user cache folder);
this module asks Numba's own locators, and never changes Numba's configuration.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["remove_stale", "cache_folders", "source_hash", "is_cached", "KERNEL_FREE", "STAMP_NAME"]

#: modules (paths relative to the package) that define no kernel and no constant a kernel
#: reads: editing them must not recompile everything (tests/test_numba_cache.py checks that
#: none of them imports numba or pneuservo._jit)
KERNEL_FREE = ("__init__.py", "_numba_cache.py", "cli/", "bench/", "files.py", "sim/batch.py", "sim/caches.py",
               "sim/guards.py", "sim/scenario.py", "sim/memo.py", "sim/metrics.py", "sim/signal_metrics.py",
               "sim/result.py", "sim/logs.py", "sim/plan.py", "sim/instance.py", "sim/execute.py", "sim/learning.py",
               "runs.py", "experiments/", "tuning/")
#: name of the stamp file written into each cache folder
STAMP_NAME = "pneuservo-source.sha256"

_ROOT = Path(__file__).resolve().parent


def _kernel_free(rel: str) -> bool:
    return any(rel == k or (k.endswith("/") and rel.startswith(k)) for k in KERNEL_FREE)


def _kernel_sources() -> list[Path]:
    return [p for p in sorted(_ROOT.rglob("*.py")) if not _kernel_free(p.relative_to(_ROOT).as_posix())]


def source_hash() -> str:
    """SHA-256 (16 hex digits) of every kernel source file of the package, in path order."""
    h = hashlib.sha256()
    for path in _kernel_sources():
        h.update(str(path.relative_to(_ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_folders() -> dict[Path, list[str]]:
    """The folders Numba caches pneuservo's kernels in → the module stems cached there.

    Found with Numba's own cache locators (``numba.core.caching``), in Numba's order, for
    each kernel source file; a folder that cannot be used is skipped, as Numba skips it.
    """
    from numba.core import caching

    class _Func:  # the locators read only the first line number of a function
        __code__ = (lambda: None).__code__

    folders: dict[Path, list[str]] = {}
    for path in _kernel_sources():
        for locator_cls in caching.CacheImpl._locator_classes:
            try:
                locator = locator_cls.from_function(_Func, str(path))
            except Exception:  # noqa: BLE001 - a locator that does not apply
                locator = None
            if locator is not None:
                folders.setdefault(Path(locator.get_cache_path()), []).append(path.stem)
                break
    return folders


def remove_stale() -> list[Path]:
    """Delete pneuservo's cached kernels that an edit of its sources made stale; return what was deleted.

    Called at import. Cheap when nothing changed: one hash of the sources and one stamp
    read per cache folder. Errors (a read-only folder) are ignored: Numba then compiles
    into memory, which is always correct.
    """
    removed: list[Path] = []
    try:
        digest = source_hash()
        folders = cache_folders()
    except Exception:  # noqa: BLE001 - caching is an optimisation; never fail an import over it
        return removed
    for folder, stems in folders.items():
        stamp = folder / STAMP_NAME
        try:
            if stamp.read_text().strip() == digest:
                continue
        except OSError:
            pass
        try:
            for f in folder.iterdir():
                if f.suffix in (".nbi", ".nbc") and f.name.split(".", 1)[0] in stems:
                    f.unlink()
                    removed.append(f)
            tmp = stamp.with_name(f".{STAMP_NAME}.{os.getpid()}")
            tmp.write_text(digest + "\n")
            os.replace(tmp, stamp)
        except OSError:
            pass
    return removed


def is_cached(dispatcher) -> bool:
    """Whether the compiled kernel ``dispatcher`` (a ``numba.njit(cache=True)`` function) is
    ready without compiling: compiled in this process, or with an index file in its cache
    folder (Numba's own record of what it cached there). False on a first run on a machine,
    and after an edit of pneuservo's sources (:func:`remove_stale` deleted the stale files).
    """
    if dispatcher.signatures:
        return True
    try:
        index = dispatcher._cache._cache_file._index_path
    except AttributeError:  # a Numba without this cache layout: cannot tell, assume it is
        return True
    return os.path.exists(index)
