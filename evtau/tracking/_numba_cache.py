"""Keep numba's on-disk cache honest for kernels that inline kernels of other modules.

numba's ``cache=True`` checks only the source file of the cached function (numba issue #1833):
``packet.process_packet`` compiles in the kernels of ``frame_tracker``, ``event_tracker`` and
``ekf``, so after an edit to one of those its cached machine code would silently run the old
callees. :func:`drop_stale_cache` removes a module's cache entries that are older than any of the
modules it depends on, before numba looks at them.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["drop_stale_cache"]


def drop_stale_cache(module_file: str, *dependency_files: str) -> int:
    """Delete ``__pycache__/<module>.*.nbi|nbc`` older than a dependency; returns how many."""
    src = Path(module_file)
    newest = max(Path(f).stat().st_mtime for f in (module_file, *dependency_files))
    removed = 0
    for entry in (src.parent / "__pycache__").glob(f"{src.stem}.*.nb[ic]"):
        try:
            if entry.stat().st_mtime < newest:
                entry.unlink()
                removed += 1
        except OSError:  # another process got there first, or a read-only install
            pass
    return removed
