"""Where numba keeps compiled kernels, keyed by the kernels' own source.

numba's on-disk cache checks only the source file of the function it compiles: a kernel that calls a function
from another module (gw_filter_block -> online.recursion.lag_step) keeps its old machine code after that other
module changes. Keying the cache directory by a hash of every module that defines compiled code makes any
edit or upgrade start from a clean cache. An explicit NUMBA_CACHE_DIR (deploy/ sets one) is kept as the root.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path


def kernel_source_hash(root: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            digest.update(str(path.relative_to(root)).encode())
            digest.update(text)
    return digest.hexdigest()[:16]


def configure() -> None:
    import numba

    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "actseg", "numba")
    numba.config.CACHE_DIR = os.path.join(base, kernel_source_hash(Path(__file__).parent))
