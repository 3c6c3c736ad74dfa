"""The typed List of a lane kernel's handles (lane.py), built and changed by compiled functions with an on-disk
cache.

numba.typed.List's own Python methods (append, item assignment, len) are compiled on first use for each item
type, in every process and never cached: for a lane handle (a tuple of some thirty arrays and numbers) that is a
compile at every daemon start, before READY. These three are compiled once and then loaded, like the kernels."""
from __future__ import annotations

from numba import njit
from numba.typed import List


@njit(cache=True)
def new_handles(first):
    """A typed List holding `first`: its type is the List's item type."""
    handles = List()
    handles.append(first)
    return handles


@njit(cache=True)
def append_handle(handles, item) -> None:
    handles.append(item)


@njit(cache=True)
def set_handle(handles, slot, item) -> None:
    handles[slot] = item
