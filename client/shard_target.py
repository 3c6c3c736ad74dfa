"""What a client was told to connect to: one daemon's endpoint, or a shard set (protocol/SPEC.md, "Shards").

Rigs, subscribers and control clients take either where they took an endpoint. A ShardSet is a shard set; so is
a string in the shard-set text form with more than one shard (a comma, an `INGEST|PUBLISH|CONTROL` triple or a
`{A..B}` range). A string that is one endpoint stays one daemon's endpoint, as before shards existed: for a rig
that is the same daemon a one-shard set names, and for a subscriber it is that daemon's publish endpoint (the
text form of a one-shard set names the ingest endpoint; pass ShardSet.parse(text) to mean that).
"""
from __future__ import annotations

from actseg.protocol.shards import ShardSet

_SET_MARKS = (",", "|", "{")


def is_shard_set_text(text: str) -> bool:
    """True for the text form of a shard set, false for one plain endpoint."""
    return any(mark in text for mark in _SET_MARKS)


def as_shard_set(shards) -> ShardSet:
    """A ShardSet, or its text form (SPEC "Shards") parsed (ShardSetError says what is wrong with it)."""
    if isinstance(shards, ShardSet):
        return shards
    if isinstance(shards, str):
        return ShardSet.parse(shards)
    raise TypeError(f"a shard set is a ShardSet or its text form, not {type(shards).__name__}")


def shard_set_or_none(target) -> ShardSet | None:
    """The shard set `target` names, or None when it is one plain endpoint."""
    if isinstance(target, str) and not is_shard_set_text(target):
        return None
    return as_shard_set(target)
