"""The numba cache directories (service/jit_cache.py): one per version of the kernels' source; those of other
versions unused for KEEP_DAYS are removed at start-up, nothing else is."""
import os
import time
from pathlib import Path

from actseg.service import jit_cache


def _dir(base, name, age_days, now):
    path = base / name
    path.mkdir()
    (path / "kernel.nbi").write_bytes(b"x")
    os.utime(path, (now - age_days * 86400, now - age_days * 86400))
    return path


def test_prune_removes_only_other_versions_unused_for_keep_days(tmp_path):
    now = time.time()
    current = _dir(tmp_path, "0123456789abcdef", 30, now)            # the running version, however old
    stale = _dir(tmp_path, "fedcba9876543210", 15, now)
    recent = _dir(tmp_path, "00000000000000aa", 13, now)             # another version, used lately
    other = _dir(tmp_path, "not-a-hash-dir", 400, now)                # not ours to remove
    (tmp_path / "1111111111111111").write_text("a file, not a directory")
    removed = jit_cache.prune(tmp_path, current.name, keep_days=14, now=now)
    assert removed == [stale]
    assert not stale.exists()
    assert current.exists() and recent.exists() and other.exists() and (tmp_path / "1111111111111111").exists()
    assert jit_cache.prune(tmp_path / "missing", current.name) == []  # no base directory: nothing, no error


def test_configure_marks_its_directory_used_and_prunes_the_rest(tmp_path, monkeypatch):
    import numba
    before = numba.config.CACHE_DIR
    now = time.time()
    stale = _dir(tmp_path, "fedcba9876543210", 40, now)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    try:
        jit_cache.configure()
        current = tmp_path / jit_cache.kernel_source_hash(Path(jit_cache.__file__).parent)
        assert numba.config.CACHE_DIR == str(current)
        assert current.is_dir() and current.stat().st_mtime > now - 60
        assert not stale.exists()
    finally:
        numba.config.CACHE_DIR = before
