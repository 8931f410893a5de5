"""The kernel cache is dropped when a kernel it compiled in changed, wherever numba keeps it."""

import os
from pathlib import Path

from numba.core import config

from evtau.tracking import packet
from evtau.tracking._numba_cache import cache_dirs, drop_stale_cache


def _module_pair(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    caller, callee = pkg / "caller.py", pkg / "callee.py"
    caller.write_text("x = 1\n")
    callee.write_text("y = 1\n")
    return caller, callee


def _entries(d, stem, mtime):
    d.mkdir(parents=True, exist_ok=True)
    out = [d / f"{stem}.f-10.py312.nbi", d / f"{stem}.f-10.py312.1.nbc"]
    for e in out:
        e.write_bytes(b"")
        os.utime(e, (mtime, mtime))
    return out


def test_stale_entries_are_dropped_in_tree_and_in_numba_cache_dir(tmp_path, monkeypatch):
    caller, callee = _module_pair(tmp_path)
    user_dir = tmp_path / "numba_cache"
    monkeypatch.setattr(config, "CACHE_DIR", str(user_dir))
    dirs = cache_dirs(caller)
    assert dirs[0] == caller.parent / "__pycache__"
    assert dirs[1].parent == user_dir and dirs[1].name.startswith("pkg_")
    old = caller.stat().st_mtime - 100.0
    stale = _entries(dirs[0], "caller", old) + _entries(dirs[1], "caller", old)
    other = _entries(dirs[1], "callee", old)  # another module's cache is not touched
    os.utime(callee, (old + 50.0, old + 50.0))
    assert drop_stale_cache(str(caller), str(callee)) == 4
    assert not any(e.exists() for e in stale)
    assert all(e.exists() for e in other)


def test_fresh_entries_are_kept(tmp_path, monkeypatch):
    caller, callee = _module_pair(tmp_path)
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "numba_cache"))
    new = max(caller.stat().st_mtime, callee.stat().st_mtime) + 10.0
    kept = _entries(cache_dirs(caller)[1], "caller", new)
    assert drop_stale_cache(str(caller), str(callee)) == 0
    assert all(e.exists() for e in kept)


def test_the_packet_kernel_is_looked_up_where_numba_caches_it(tmp_path, monkeypatch):
    from numba.core.caching import UserProvidedCacheLocator, UserWideCacheLocator

    f = packet.process_packet.py_func
    src = packet.__file__
    assert Path(packet.process_packet._cache._cache_path) in cache_dirs(src)  # where it is now
    assert Path(UserWideCacheLocator(f, src).get_cache_path()) in cache_dirs(src)
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path))
    assert Path(UserProvidedCacheLocator(f, src).get_cache_path()) in cache_dirs(src)
