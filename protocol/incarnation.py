"""Stream incarnations: which opening of a stream id a published message belongs to (protocol/SPEC.md).

An incarnation is an integer in [1, 2^53 - 1] chosen by the daemon when it opens a stream: the open time in
milliseconds since the Unix epoch times 2^11, plus 11 random bits. A stream restored from its checkpoint keeps its
incarnation; a stream closed and opened again gets a new one. So incarnations of one stream id order by the
time they were opened (strictly, within one daemon process), differ across daemons and daemon restarts (a
restart takes more than a millisecond; two daemons opening the same id in the same millisecond draw the same
random bits with probability 1/2048), and stay below 2^53, which JSON readers that hold numbers as float64 keep
exactly.
"""
from __future__ import annotations

import secrets
import threading
import time
import zlib

RANDOM_BITS = 11
MAX_INCARNATION = 2**53 - 1

_lock = threading.Lock()
_last = 0


def new_incarnation(now_ms: int | None = None) -> int:
    """A new incarnation: greater than every one this process issued before, time-ordered across processes."""
    global _last
    ms = time.time_ns() // 1_000_000 if now_ms is None else int(now_ms)
    candidate = (ms << RANDOM_BITS) | secrets.randbits(RANDOM_BITS)
    with _lock:
        _last = min(MAX_INCARNATION, max(candidate, _last + 1))
        return _last


def legacy_incarnation(stream: str, settings_text: str) -> int:
    """The incarnation of a stream checkpointed before checkpoints carried one: open time 0 (older than every
    incarnation issued since), its random bits a hash of the stream id and settings, so every restart restores
    the same one."""
    return 1 + zlib.crc32(f"{stream}\n{settings_text}".encode()) % ((1 << RANDOM_BITS) - 1)


def opened_at(incarnation: int) -> float:
    """The open time an incarnation records, in seconds since the Unix epoch (0 for a legacy checkpoint's)."""
    return (int(incarnation) >> RANDOM_BITS) / 1000.0
