"""Shard sets: which daemon of several serves a stream (rendezvous hashing of the stream id).

A shard set is an ordered list of daemons, each with its ingest, publish and control endpoints. Shard i is known by
its position, not its address, so a pod that comes back on another IP keeps its streams, and every client (in any
language: the rule is in SPEC.md, "Shards") picks the same shard for a stream:

    >>> shards = ShardSet.parse("tcp://127.0.0.1:5555,tcp://127.0.0.1:5565,tcp://127.0.0.1:5575")
    >>> shards[shards.shard_for("rig-1")].ingest
    'tcp://127.0.0.1:5575'

Rendezvous (highest random weight) hashing: stream s goes to the shard with the largest weight(i, s). Growing the
set from n to n+1 shards moves only the streams whose new largest weight is shard n's (about 1/(n+1) of them), and
dropping the last shard moves only its own streams; nothing else changes place.

A set that grew while streams stayed open says so: `;grown_from=K` after the shards (K: the size it had when its
oldest open stream was opened). A stream stays on the shard it opened on, so until those streams have closed a
stream may be open on its hashed shard of any size from K up (`candidates`), and a rig that cannot ask one of
those shards must not open it elsewhere (SPEC.md, "Which shard a rig sends a stream to"):

    >>> ShardSet.parse("tcp://h:5555,tcp://h:5565,tcp://h:5575;grown_from=2").candidates("rig-1")
    [0, 2]
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass

MAX_SHARDS = 1024
# `tcp://actseg-{0..2}.actseg.lab.svc:5555` names the pods of a StatefulSet of three.
_RANGE = re.compile(r"\{(\d+)\.\.(\d+)\}")


class ShardSetError(ValueError):
    """A shard set that cannot be used: says which entry and why."""


def weight(index: int, stream: str) -> int:
    """The rendezvous weight of shard `index` for `stream`: BLAKE2b with an 8-byte digest of the UTF-8 bytes of
    "<index>:<stream>", read as a big-endian unsigned integer."""
    digest = hashlib.blake2b(f"{index}:{stream}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def shard_for(stream: str, count: int) -> int:
    """The shard (0..count-1) that serves `stream` in a set of `count`; ties go to the lower index."""
    if not 1 <= count <= MAX_SHARDS:
        raise ShardSetError(f"a shard set has 1 to {MAX_SHARDS} shards, not {count}")
    best, best_w = 0, -1
    for i in range(count):
        w = weight(i, stream)
        if w > best_w:
            best, best_w = i, w
    return best


def candidate_shards(stream: str, count: int, grown_from: int | None = None) -> list[int]:
    """The shards of a set of `count` that may hold `stream` open: its hash in the set, and in every size from
    `grown_from` up when the set grew under open streams (a stream keeps the shard it opened on)."""
    first = count if grown_from is None else grown_from
    return sorted({shard_for(stream, k) for k in range(first, count + 1)})


@dataclass(frozen=True)
class Shard:
    ingest: str
    publish: str
    control: str


def _tcp_port(endpoint: str) -> tuple[str, int]:
    head, sep, port = endpoint.rpartition(":")
    if not sep or not head.startswith("tcp://") or not port.isdigit() or not 0 < int(port) <= 65533:
        raise ShardSetError(f"{endpoint!r}: a shard given by one endpoint is tcp://HOST:PORT with PORT ≤ 65533 "
                            "(publish and control are PORT+1 and PORT+2); give INGEST|PUBLISH|CONTROL otherwise")
    return head, int(port)


def _shard(entry: str) -> Shard:
    parts = [p.strip() for p in entry.split("|")]
    if len(parts) == 3:
        for p in parts:
            if not p.startswith(("tcp://", "ipc://")):
                raise ShardSetError(f"{p!r}: a shard's endpoints are tcp:// or ipc://")
        return Shard(*parts)
    if len(parts) != 1:
        raise ShardSetError(f"{entry!r}: a shard is one tcp:// endpoint or INGEST|PUBLISH|CONTROL")
    head, port = _tcp_port(parts[0])
    return Shard(f"{head}:{port}", f"{head}:{port + 1}", f"{head}:{port + 2}")


def _expand(entry: str) -> list[str]:
    found = _RANGE.findall(entry)
    if not found:
        return [entry]
    if len(found) > 1:
        raise ShardSetError(f"{entry!r}: at most one {{A..B}} range per entry")
    lo, hi = int(found[0][0]), int(found[0][1])
    if hi < lo or hi - lo + 1 > MAX_SHARDS:
        raise ShardSetError(f"{entry!r}: the range {{{lo}..{hi}}} must count up, at most {MAX_SHARDS} shards")
    return [_RANGE.sub(str(i), entry) for i in range(lo, hi + 1)]


@dataclass(frozen=True)
class ShardSet:
    """An ordered list of shards; `shard_for(stream)` is the index of the one that serves it. `grown_from`: the
    size the set had when its oldest open stream opened (None: the set as it is, it did not grow under them)."""
    shards: tuple[Shard, ...]
    grown_from: int | None = None

    def __post_init__(self):
        if not 1 <= len(self.shards) <= MAX_SHARDS:
            raise ShardSetError(f"a shard set has 1 to {MAX_SHARDS} shards, not {len(self.shards)}")
        if self.grown_from is not None and (type(self.grown_from) is not int
                                            or not 1 <= self.grown_from <= len(self.shards)):
            raise ShardSetError(f"grown_from={self.grown_from!r}: the size the set grew from is 1 to "
                                f"{len(self.shards)} (its size now)")
        seen = set()
        for s in self.shards:
            for ep in (s.ingest, s.publish, s.control):
                if ep in seen:
                    raise ShardSetError(f"{ep} appears twice in the shard set")
                seen.add(ep)

    @classmethod
    def parse(cls, spec: str) -> "ShardSet":
        """From the text form: comma-separated shards, each `tcp://HOST:PORT` (publish PORT+1, control PORT+2)
        or `INGEST|PUBLISH|CONTROL`; an entry may hold one `{A..B}` range, expanded in order; then optionally
        `;grown_from=K`."""
        shards_text, sep, option = spec.partition(";")
        grown_from = None
        if sep:
            name, eq, value = (t.strip() for t in option.partition("="))
            if name != "grown_from" or not eq or not value.isdigit():
                raise ShardSetError(f"{option.strip()!r}: the only option of a shard set is grown_from=K "
                                    "(the size it grew from)")
            grown_from = int(value)
        entries = [e.strip() for e in shards_text.split(",")]
        if not shards_text.strip() or any(not e for e in entries):
            raise ShardSetError(f"{spec!r}: an empty shard entry")
        return cls(tuple(_shard(e) for entry in entries for e in _expand(entry)), grown_from)

    @classmethod
    def on_one_host(cls, count: int, host: str = "127.0.0.1", base_port: int = 5555,
                    stride: int = 10) -> "ShardSet":
        """The layout of `actseg serve --shards N`: shard i listens on base_port + stride·i (+1, +2)."""
        if stride < 3:
            raise ShardSetError(f"stride {stride}: each shard needs three ports")
        return cls(tuple(_shard(f"tcp://{host}:{base_port + stride * i}") for i in range(count)))

    def __len__(self) -> int:
        return len(self.shards)

    def __getitem__(self, i: int) -> Shard:
        return self.shards[i]

    def __iter__(self):
        return iter(self.shards)

    def shard_for(self, stream: str) -> int:
        return shard_for(stream, len(self.shards))

    def candidates(self, stream: str) -> list[int]:
        """The shards that may hold `stream` open: its hashed shard in this set, and while the set has grown
        (grown_from) its hashed shard at every size from grown_from up."""
        return candidate_shards(stream, len(self.shards), self.grown_from)

    def to_text(self) -> str:
        """The text form `parse` reads back (implied ports where they hold)."""
        out = []
        for s in self.shards:
            try:
                head, port = _tcp_port(s.ingest)
                implied = (s.publish, s.control) == (f"{head}:{port + 1}", f"{head}:{port + 2}")
            except ShardSetError:
                implied = False
            out.append(s.ingest if implied else f"{s.ingest}|{s.publish}|{s.control}")
        text = ",".join(out)
        return text if self.grown_from is None else f"{text};grown_from={self.grown_from}"
