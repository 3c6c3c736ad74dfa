"""Admission: how much engine memory the daemon's streams may hold, and how much of it (and of the streams) one
peer may hold.

Engine memory is accounted, not measured: a stream holds `engine_bytes(settings)` (service/stream/session.py,
what its engine allocates) from its open to its close. The daemon-wide budget is `[limits] max_engine_bytes`;
0 (the default) takes half of the memory this process may use: the cgroup's memory limit when it has one
(a container's), else the machine's physical memory. The other half is for the interpreter and its libraries,
checkpoint copies, message buffers and the calibration workers. Both `open` and the restore at start-up are
admitted against the budget, so a daemon never holds more engine memory than the budget, however many
checkpoints its state directory holds.

A peer is who a connection proves to be: with Curve the client's public key (the ZAP handler's User-Id); without
it the connection's source address (TCP: the IP address, any port; ipc: the user id of the connecting process).
A ZeroMQ routing id is chosen by the peer and says nothing. Clients behind one address (a NAT, one host) share
one quota; give them Curve keys to tell them apart. One peer may hold at most `[limits] peer_share` of
max_streams and of the budget; streams restored from checkpoints belong to the peer that resumes them. Peers on
loopback or ipc:// without Curve are one host, which would be one peer: they share the whole daemon unless
`[limits] quota_local_peers` is set.
"""
from __future__ import annotations

import os
from pathlib import Path

from actseg.protocol import ErrorCode

BUDGET_FRACTION = 0.5
_CGROUP_LIMITS = ("/sys/fs/cgroup/memory.max",                      # cgroup v2
                  "/sys/fs/cgroup/memory/memory.limit_in_bytes")    # cgroup v1


def memory_limit() -> int | None:
    """Bytes this process may use: the smaller of its cgroup's memory limit and physical memory (None if
    neither is known)."""
    known = []
    for path in _CGROUP_LIMITS:
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:      # "max" (v2) or a huge number (v1): no limit
            known.append(int(text))
    try:
        known.append(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        pass
    return min(known) if known else None


def engine_budget(configured: int) -> int:
    """The daemon-wide engine-memory budget: `configured` if set, else BUDGET_FRACTION of memory_limit()."""
    if configured:
        return configured
    limit = memory_limit()
    return int(BUDGET_FRACTION * limit) if limit else 2**40


def peer_of(frame, curve: bool, ipc: bool = False) -> str:
    """A received message part's peer (module docstring): 'key:<z85>', 'ip:<address>', 'uid:<n>' (`ipc`: the
    socket is bound to an ipc:// endpoint) or 'local'."""
    try:
        if curve:
            return "key:" + frame.get("User-Id")
        address = frame.get("Peer-Address")
    except Exception:          # no such property (inproc, or a libzmq without it)
        return "local"
    if not address:
        return "local"
    if ipc:                                   # "<host>:uid:gid:pid" (SO_PEERCRED)
        parts = address.rsplit(":", 3)
        return "uid:" + parts[1] if len(parts) == 4 else "local"
    return "ip:" + address


def is_local(peer: str) -> bool:
    """A peer on this host without a key: loopback TCP, ipc://, inproc."""
    return peer == "local" or peer.startswith("uid:") or peer in ("ip:::1", "ip:::ffff:127.0.0.1") or \
        peer.startswith("ip:127.")


class AdmissionError(Exception):
    def __init__(self, code: ErrorCode, reason: str, message: str):
        super().__init__(message)
        self.code, self.reason, self.message = code, reason, message


def _mib(n: int) -> str:
    return f"{n / 2**20:.0f} MiB"


class Admission:
    """The engine memory and streams each open stream holds, by peer."""

    def __init__(self, limits, budget: int):
        self.budget = budget
        self.quota_local = limits.quota_local_peers
        self.max_streams = limits.max_streams
        self.peer_streams = max(1, int(limits.peer_share * limits.max_streams))
        self.peer_bytes = max(1, int(limits.peer_share * budget))
        self.used = 0
        self._held: dict[str, tuple[str | None, int]] = {}        # stream -> (peer, bytes)
        self._by_peer: dict[str, list[int]] = {}                   # peer -> [streams, bytes]

    def check(self, peer: str | None, need: int, stream: str = "") -> None:
        """Raise AdmissionError if a stream needing `need` bytes, opened by `peer`, does not fit now."""
        if self.used + need > self.budget:
            raise AdmissionError(
                ErrorCode.MEMORY_BUDGET, "memory_budget",
                f"stream {stream} needs {_mib(need)} of engine memory and this daemon has "
                f"{_mib(max(0, self.budget - self.used))} of its {_mib(self.budget)} left ([limits] "
                "max_engine_bytes): fewer max_hypotheses, lag or dims, or wait for streams to close")
        if peer is None or (not self.quota_local and is_local(peer)):
            return
        streams, held = self._by_peer.get(peer, (0, 0))
        if streams + 1 > self.peer_streams:
            raise AdmissionError(
                ErrorCode.PEER_QUOTA, "peer_streams",
                f"this peer ({peer}) holds {streams} streams, its share of this daemon ([limits] peer_share)")
        if held + need > self.peer_bytes:
            raise AdmissionError(
                ErrorCode.PEER_QUOTA, "peer_memory",
                f"stream {stream} needs {_mib(need)}; this peer ({peer}) holds {_mib(held)} of engine memory, and "
                f"its share is {_mib(self.peer_bytes)} ([limits] peer_share)")

    def charge(self, stream: str, peer: str | None, need: int) -> None:
        self.release(stream)
        self._held[stream] = (peer, need)
        self.used += need
        if peer is not None:
            entry = self._by_peer.setdefault(peer, [0, 0])
            entry[0] += 1
            entry[1] += need

    def release(self, stream: str) -> None:
        peer, need = self._held.pop(stream, (None, 0))
        self.used -= need
        if peer is not None:
            entry = self._by_peer[peer]
            entry[0] -= 1
            entry[1] -= need
            if entry[0] <= 0:
                del self._by_peer[peer]

    def owner(self, stream: str) -> str | None:
        return self._held.get(stream, (None, 0))[0]

    def claim(self, stream: str, peer: str | None) -> None:
        """A stream without an owner (restored from its checkpoint) belongs to the peer that resumes it."""
        held = self._held.get(stream)
        if held is not None and held[0] is None and peer is not None:
            self.charge(stream, peer, held[1])


class TokenBucket:
    """`rate` requests per second per key, in bursts of up to `rate`; a bounded number of keys is kept."""
    MAX_KEYS = 4096

    def __init__(self, rate: float):
        self.rate = rate
        self._buckets: dict[str, list[float]] = {}      # key -> [tokens, last refill (monotonic)]

    def take(self, key: str, now: float) -> bool:
        if not self.rate:
            return True
        bucket = self._buckets.get(key)
        if bucket is None:
            if len(self._buckets) >= self.MAX_KEYS:
                self._buckets.clear()                   # many peers: start them all afresh
            bucket = self._buckets[key] = [self.rate, now]
        tokens = min(self.rate, bucket[0] + (now - bucket[1]) * self.rate)
        bucket[1] = now
        if tokens < 1.0:
            bucket[0] = tokens
            return False
        bucket[0] = tokens - 1.0
        return True
