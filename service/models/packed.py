"""Packed lower-triangular storage shared by the compiled kernels.

A lower-triangular L x L matrix is stored column by column: column k holds rows k..L-1, so the diagonal of
column k sits at ``diag_offset(k, L) = k*L - k*(k-1)/2`` and entry (i, k), i >= k, at ``diag_offset(k) + i - k``.
Walking a column is then a contiguous run, the order a rank-one Cholesky update needs.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def diag_offset(k: int, size: int) -> int:
    return k * size - (k * (k - 1)) // 2


def packed_size(size: int) -> int:
    return size * (size + 1) // 2


def pack_lower(M: np.ndarray) -> np.ndarray:
    """Column-major packing of the lower triangle of a square matrix."""
    size = M.shape[0]
    return np.concatenate([M[k:, k] for k in range(size)])


def unpack_lower(p: np.ndarray, size: int) -> np.ndarray:
    M = np.zeros((size, size) + p.shape[1:])
    pos = 0
    for k in range(size):
        M[k:, k] = p[pos:pos + size - k]
        pos += size - k
    return M
