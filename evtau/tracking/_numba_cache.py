"""Keep numba's on-disk cache honest for kernels that inline kernels of other modules.

numba's ``cache=True`` checks only the source file of the cached function (numba issue #1833):
``packet.process_packet`` compiles in the kernels of ``frame_tracker``, ``event_tracker`` and
``ekf``, so after an edit to one of those its cached machine code would silently run the old
callees. :func:`drop_stale_cache` removes a module's cache entries that are older than any of the
modules it depends on, before numba looks at them, wherever numba keeps them: the module's
``__pycache__``, ``NUMBA_CACHE_DIR`` when set, and the user-wide cache numba falls back to when the
package directory is read-only.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dirs", "drop_stale_cache"]


def cache_dirs(module_file: str | Path) -> list[Path]:
    """The directories numba may cache the kernels of ``module_file`` in (numba's own locators)."""
    src = Path(os.path.abspath(module_file))  # as numba names it (no symlink resolution)
    dirs = [src.parent / "__pycache__"]
    try:  # numba's locator helpers are not public API: without them, the in-tree cache only
        from numba.core import config
        from numba.core.caching import _CacheLocator
        from numba.misc.appdirs import AppDirs
    except ImportError:  # pragma: no cover - depends on the numba version
        return dirs
    sub = _CacheLocator.get_suitable_cache_subpath(str(src))
    if config.CACHE_DIR:
        dirs.append(Path(config.CACHE_DIR) / sub)
    dirs.append(Path(AppDirs(appname="numba", appauthor=False).user_cache_dir) / sub)
    return dirs


def drop_stale_cache(module_file: str, *dependency_files: str) -> int:
    """Delete ``<module>.*.nbi|nbc`` older than a dependency from every cache dir; returns how many."""
    src = Path(module_file)
    newest = max(Path(f).stat().st_mtime for f in (module_file, *dependency_files))
    removed = 0
    for d in cache_dirs(src):
        for entry in d.glob(f"{src.stem}.*.nb[ic]"):
            try:
                if entry.stat().st_mtime < newest:
                    entry.unlink()
                    removed += 1
            except OSError:  # another process got there first, or a read-only install
                pass
    return removed
