"""Where numba keeps compiled kernels, keyed by the kernels' own source.

numba's on-disk cache checks only the source file of the function it compiles: a kernel that calls a function
from another module (gw_filter_block -> kernels.recursion.lag_step) keeps its old machine code after that other
module changes. Keying the cache directory by a hash of every module that defines compiled code makes any
edit or upgrade start from a clean cache. An explicit NUMBA_CACHE_DIR (deploy/ sets one) is kept as the root.

Every version leaves a directory of a few megabytes, so they would pile up (one per upgrade, one per edit for a
developer): starting marks the current one as used (its mtime), and directories of other versions that no
process has used for KEEP_DAYS are removed.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import time
from pathlib import Path

KEEP_DAYS = 14.0
_HASH_NAME = re.compile(r"[0-9a-f]{16}")      # what kernel_source_hash names a directory


def kernel_source_hash(root: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            digest.update(str(path.relative_to(root)).encode())
            digest.update(text)
    return digest.hexdigest()[:16]


def prune(base: Path, current: str, keep_days: float = KEEP_DAYS, now: float | None = None) -> list[Path]:
    """Remove the cache directories in `base` of other versions than `current` that were last used more than
    `keep_days` ago; returns them. Only directories named as kernel_source_hash names them are touched, and a
    failure (a read-only or vanished directory, another process pruning too) is ignored: a cache is best effort."""
    cutoff = (time.time() if now is None else now) - keep_days * 86400.0
    removed = []
    try:
        entries = list(os.scandir(base))
    except OSError:
        return removed
    for entry in entries:
        try:
            if entry.name == current or not _HASH_NAME.fullmatch(entry.name) or not entry.is_dir(follow_symlinks=False):
                continue
            if entry.stat(follow_symlinks=False).st_mtime < cutoff:
                shutil.rmtree(entry.path, ignore_errors=True)
                removed.append(Path(entry.path))
        except OSError:
            continue
    return removed


def configure() -> None:
    import numba

    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "actseg", "numba")
    current = kernel_source_hash(Path(__file__).parent)
    numba.config.CACHE_DIR = os.path.join(base, current)
    try:
        os.makedirs(numba.config.CACHE_DIR, exist_ok=True)
        os.utime(numba.config.CACHE_DIR)        # used now (what prune goes by)
    except OSError:
        return                                  # e.g. a read-only root: numba then compiles without a cache
    prune(Path(base), current)
